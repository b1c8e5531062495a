"""The onset-records file of the drum's event analysis (``DIR/records.h5``, format
``granchaos-onset-records/1``) and its in-memory type :class:`OnsetRecords`.

Layout: attrs format, config (canonical JSON, SI), ensemble_seed, kind = "onset", bin_width [s],
failed (JSON {index: reason}), provenance (package_version, git_commit, created); datasets t
(nbins,) [s], V (runs, nbins) [m/s] and lambda (runs, nbins) [1/s], run_index (runs,),
settle_time and seconds (runs,) [s], each with attrs unit and description and a checksum.
Written atomically (a temporary sibling, then os.replace).  Computing the records is
:mod:`granchaos.drum_events_records`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ..errors import GranchaosError
from ..integrity import create_checked, read_dataset
from .run_file import atomic_path, provenance

RECORDS_FORMAT = "granchaos-onset-records/1"
"""Format tag of ``records.h5``: per-run bin averages of onset records."""


RECORD_QUANTITIES = ("V", "lambda")
"""Observables kept per run: name in the records file -> unit (see granchaos.observables)."""


@dataclass
class OnsetRecords:
    """Per-run bin averages of onset records.

    t: (nbins,) bin times [s] since the start of the onset record; series: {"V": (runs, nbins)
    [m/s], "lambda": (runs, nbins) [1/s]}; run_index: (runs,) ensemble run indices (ascending);
    config: canonical config JSON; ensemble_seed; bin_s: bin width [s]; settle_time: (runs,) [s];
    seconds: (runs,) compute time of each run on its worker [s].
    """

    t: np.ndarray
    series: dict[str, np.ndarray]
    run_index: np.ndarray
    config: str
    ensemble_seed: int
    bin_s: float
    settle_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seconds: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def runs(self) -> int:
        return int(self.run_index.size)


def write_records(path, rec: OnsetRecords, failed: dict[int, str] | None = None) -> None:
    """Write `rec` to `path` atomically (temporary sibling, then os.replace).

    Layout: attrs format, config (canonical JSON), ensemble_seed, kind = "onset", bin_width [s],
    failed (JSON {index: reason}), provenance (package_version, git_commit, created);
    datasets t (nbins,) [s], V and lambda (runs, nbins), run_index (runs,), settle_time and
    seconds (runs,) [s], each with its unit in attrs["unit"]."""
    from ..observables import BY_NAME

    path = Path(path)
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs.update(format=RECORDS_FORMAT, config=rec.config, ensemble_seed=rec.ensemble_seed,
                       kind="onset", bin_width=rec.bin_s, failed=json.dumps(failed or {}),
                       **provenance())
        f.attrs["bin_width_unit"] = "s"
        labelled_dataset(f, "t", rec.t, "s", "bin time since the start of the onset record")
        for q in RECORD_QUANTITIES:
            ob = BY_NAME[q]
            labelled_dataset(f, q, rec.series[q], ob.unit, f"per-run bin average of {ob.doc}")
        labelled_dataset(f, "run_index", rec.run_index, "1", "ensemble run index of each row")
        labelled_dataset(f, "settle_time", rec.settle_time, "s", "settling time before the rotation")
        labelled_dataset(f, "seconds", rec.seconds, "s", "compute time of the run on its worker")
    os.replace(tmp, path)


def labelled_dataset(f, name, data, unit: str, doc: str):
    """f.create_dataset(name, data) with a Fletcher-32 checksum (gzip above 1000 values) and
    attrs unit and description."""
    data = np.asarray(data)
    d = create_checked(f, name, data=data, **({"compression": "gzip", "shuffle": True}
                                              if data.size > 1000 else {}))
    d.attrs["unit"] = unit
    d.attrs["description"] = doc
    return d


def read_records(path) -> tuple[OnsetRecords, dict[int, str]]:
    """Read a records file; GranchaosError naming the file and the field if it is not one."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != RECORDS_FORMAT:
                raise GranchaosError(f"{path}: field format = {f.attrs.get('format')!r}, "
                                     f"expected {RECORDS_FORMAT!r}")
            rec = OnsetRecords(t=read_dataset(f["t"]),
                               series={q: read_dataset(f[q]) for q in RECORD_QUANTITIES},
                               run_index=read_dataset(f["run_index"]).astype(np.int64),
                               config=str(f.attrs["config"]),
                               ensemble_seed=int(f.attrs["ensemble_seed"]),
                               bin_s=float(f.attrs["bin_width"]),
                               settle_time=read_dataset(f["settle_time"]),
                               seconds=read_dataset(f["seconds"]))
            failed = {int(k): v for k, v in json.loads(f.attrs.get("failed", "{}")).items()}
    except (OSError, KeyError) as exc:
        raise GranchaosError(f"{path}: not a readable onset-records file "
                             f"({' '.join(str(exc).split())})") from None
    return rec, failed
