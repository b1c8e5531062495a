"""The ensemble file format ``granchaos-ensemble/1`` (docs/ensemble-format.md): one owner.

An ensemble file holds, per record (``onset/``, ``decay/``), the statistics over runs of each
per-step observable -- either at every time step (a *per-step* file) or of each run's *bin
averages* over bins of ``steps_per_bin`` consecutive steps (a *binned* file) -- plus every run's
block averages (``blocks/``, for bootstrap errors over runs) and the Fig. 2 snapshots of its
lowest run.  Statistics are count, mean and Chan's M2 per sample (float64), so files of disjoint
runs merge exactly (:func:`granchaos.stats.RunningStats.merge`).

This package owns everything about that layout (no other module knows the HDF5 names), one
module per task, their public names re-exported here:

* :mod:`.schema`: the declared observables (:data:`OBSERVABLES`), the records of a protocol kind,
  names and units, and what a run contributes to a record (:func:`run_series`: its per-step
  series, or its bin averages);
* :mod:`.records`: the in-memory form of a record (:class:`RecordPart`) and of a whole file
  (:class:`Accumulated`);
* :mod:`.writer`: :func:`checkpoint` (atomic: temporary sibling + ``os.replace``);
* :mod:`.reader`: the one opener of an ensemble file (:func:`open_ensemble`: one-line
  :class:`EnsembleFileError`), :func:`read_ensemble` (for the analysis, every name, shape and
  unit checked; each record's per-run blocks in one mapping, ``Record.blocks``), and the cheap
  readers of root attributes (:func:`read_identity`, :func:`read_attributes`,
  :func:`describe_file`, :func:`session_cost`);
* :mod:`.resume`: :func:`load` (for ``--resume``);
* :mod:`.merge`: :func:`read_stored` / :func:`write_stored` (whole files), merging
  (:func:`merge_files`, :func:`fold_into`), binning a per-step file (:func:`bin_file`), and the
  comparison of recomputed runs with stored ones (:func:`stored_block_rows`,
  :func:`first_difference`; the recomputation itself is :func:`granchaos.ensemble.verify_runs`).
"""
from __future__ import annotations

from .schema import (  # noqa: F401
    ATTRIBUTE_UNITS,
    BIN_OBSERVABLES,
    BIN_TOLERANCE,
    BLOCK_QUANTITIES,
    FORMAT,
    MISSING_ALLOWED,
    OBSERVABLES,
    OPTIONAL_BLOCK_QUANTITIES,
    RECORDS_OF_KIND,
    STEP_OBSERVABLES,
    UNAVAILABLE_ATTR,
    _BLOCK_CHUNK_ROWS,
    _INDEX_CHUNK,
    _LIBVER,
    _Names,
    _Observables,
    _RecordsOfKind,
    _one_line,
    as_str,
    bin_edges,
    bin_times,
    block_rows,
    canonical_config,
    count_name,
    decoded_attrs,
    file_records,
    file_sampling,
    fixed,
    held_observables,
    record_times,
    run_series,
    seed_attr,
    steps_per_bin,
)
from .records import (  # noqa: F401
    Accumulated,
    Meta,
    RecordPart,
)
from .writer import (  # noqa: F401
    _copy_last_checkpoint,
    _counts_of,
    _ensure_statistics,
    _hold_open,
    _update_record,
    _write_record,
    checkpoint,
    checkpoint_failed,
    fsync,
    new_file,
    remove_stale_temps,
    tmp_path,
    write_bookkeeping,
    write_identity,
    write_snapshots,
)
from .reader import (  # noqa: F401
    BLOCK_UNITS,
    EnsembleFile,
    EnsembleFileError,
    OPTIONAL_RECORD_DATASETS,
    RECORD_UNITS,
    Record,
    SNAPSHOT_UNITS,
    Snapshot,
    _Reader,
    _UNIT_ALIASES,
    _ranges,
    _unit_ok,
    describe_file,
    open_ensemble,
    read_attributes,
    read_ensemble,
    read_identity,
    session_cost,
)
from .resume import (  # noqa: F401
    _refuse_damaged,
    _sampling_text,
    config_diff,
    load,
    read_record_part,
)
from .merge import (  # noqa: F401
    StoredEnsemble,
    _bin_exact_mean,
    _bins_text,
    _fail,
    _identity,
    _input_entry,
    _refuse_output,
    _refuse_repeated_runs,
    _same_file,
    _sort_blocks,
    bin_file,
    check_mergeable,
    file_digest,
    first_difference,
    fold_into,
    merge_files,
    read_stored,
    stored_block_rows,
    write_stored,
)
