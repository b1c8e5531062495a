"""The per-run onset records of the drum's event analysis (step 1 of `granchaos.drum_events`):
computing them and keeping them in ``DIR/records.h5``.

Owns `OnsetRecords` (bin times t (nbins,) [s], per-run bin averages of V [m/s] and lambda [1/s]
(runs, nbins), run indices, config, seed, bin width [s]), one run reduced to its bin averages
(`onset_record`, the Dask task), the records file (`RECORDS_FORMAT`, `write_records`,
`read_records`: atomic writes, units in attributes, a resumable file checked against the
requested ensemble) and `compute_records` (the runs not yet in the file, serial or on Dask,
the file rewritten after every finished run).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .config import Config
from .errors import GranchaosError
from .formats.onset_records import (RECORD_QUANTITIES, RECORDS_FORMAT, OnsetRecords,  # noqa: F401
                                     read_records, write_records)


DEFAULT_BIN_S = 0.01
"""Bin width of the per-run onset records [s]."""


def onset_record(config: Config, ensemble_seed: int, index: int, bin_s: float) -> dict:
    """Run `index` of the onset ensemble of `ensemble_seed`, reduced to bin averages.

    Returns {"index", "t" (nbins,) [s], "V" [m/s], "lambda" [1/s] (nbins,) bin means of the
    finite samples of each bin (a trailing partial bin dropped), "settle_time" [s], "seconds"
    (compute time [s])}.  Runs on a Dask worker; imports stay inside so that the task pickles
    small."""
    from .ensemble import run_single
    from .ensemble_file import bin_times, run_series, steps_per_bin

    t_start = time.perf_counter()
    steps = steps_per_bin(bin_s, config.model.dt)
    result = run_single("onset", config, ensemble_seed, index)
    rec = result.records["onset"]
    out = run_series(rec, RECORD_QUANTITIES, steps)
    n_bins = out["V"].size
    out["t"] = bin_times(float(rec.t[0]), config.model.dt, steps, n_bins)
    out.update(index=int(index), settle_time=float(result.settle_time),
               seconds=time.perf_counter() - t_start)
    return out


# ------------------------------------------------------------------------ the records file

def _empty_records(config: Config, ensemble_seed: int, bin_s: float) -> OnsetRecords:
    return OnsetRecords(t=np.zeros(0), series={q: np.zeros((0, 0)) for q in RECORD_QUANTITIES},
                        run_index=np.zeros(0, np.int64), config=config.to_json(),
                        ensemble_seed=int(ensemble_seed), bin_s=float(bin_s))


def _add_run(rec: OnsetRecords, row: dict) -> OnsetRecords:
    """rec with the run `row` (from :func:`onset_record`) added, rows kept in run order."""
    if rec.runs == 0:
        rec.t = np.asarray(row["t"])
        rec.series = {q: np.zeros((0, rec.t.size)) for q in RECORD_QUANTITIES}
    elif row["t"].size != rec.t.size:
        raise GranchaosError(f"run {row['index']}: {row['t'].size} bins, the others {rec.t.size}")
    index = np.append(rec.run_index, row["index"])
    order = np.argsort(index, kind="stable")
    rec.run_index = index[order]
    for q in RECORD_QUANTITIES:
        rec.series[q] = np.vstack([rec.series[q], row[q][None, :]])[order]
    rec.settle_time = np.append(rec.settle_time, row["settle_time"])[order]
    rec.seconds = np.append(rec.seconds, row["seconds"])[order]
    return rec


def _resumable(path: Path, config: Config, ensemble_seed: int, bin_s: float):
    """The records already in `path` if it is the same ensemble and bins, else a GranchaosError;
    empty records if `path` does not exist."""
    if not path.exists():
        return _empty_records(config, ensemble_seed, bin_s), {}
    rec, failed = read_records(path)
    if rec.config != config.to_json():
        raise GranchaosError(f"{path}: field config differs from the requested config; "
                             "use another --out directory")
    if rec.ensemble_seed != ensemble_seed:
        raise GranchaosError(f"{path}: field ensemble_seed = {rec.ensemble_seed}, requested "
                             f"{ensemble_seed}; use another --out directory")
    if abs(rec.bin_s - bin_s) > 1e-12 * bin_s:
        raise GranchaosError(f"{path}: field bin_width = {rec.bin_s:g} s, requested {bin_s:g} s")
    return rec, failed


# ------------------------------------------------------------------------ records on Dask

def compute_records(config: Config, ensemble_seed: int, runs: int, path, *,
                    bin_s: float = DEFAULT_BIN_S, first: int = 0, scheduler: str | None = None,
                    n_workers: int | None = 1, progress: bool = True) -> OnsetRecords:
    """Per-run onset records of runs first..first+runs-1, kept in `path` (resumed if present).

    One Dask task per run (:func:`onset_record`), on a LocalCluster of `n_workers`
    single-threaded worker processes (scheduler None), an existing scheduler (its address),
    or in this process (scheduler "serial").  After every finished run the file is rewritten
    atomically, so Ctrl-C or a crash loses at most the runs in flight.  A run that raises a
    GranchaosError (e.g. a pile that does not settle) is listed in the file's `failed`."""
    from .ensemble_file import steps_per_bin

    steps_per_bin(bin_s, config.model.dt)  # a bad --bin is refused before any work
    path = Path(path)
    rec, failed = _resumable(path, config, ensemble_seed, bin_s)
    todo = [i for i in range(first, first + runs)
            if i not in set(rec.run_index.tolist()) and i not in failed]
    if not todo:
        return rec
    from tqdm.auto import tqdm

    bar = tqdm(total=len(todo), desc="onset records", unit="run", disable=not progress)

    def keep(row=None, index=None, error=None):
        nonlocal rec
        if error is not None:
            failed[index] = " ".join(str(error).split())
        else:
            rec = _add_run(rec, row)
        write_records(path, rec, failed)
        bar.update(1)

    try:
        if scheduler == "serial":
            for i in todo:
                try:
                    keep(onset_record(config, ensemble_seed, i, bin_s))
                except GranchaosError as exc:
                    keep(index=i, error=exc)
        else:
            _records_on_dask(config, ensemble_seed, todo, bin_s, scheduler, n_workers, keep)
    finally:
        bar.close()
    return rec


def _records_on_dask(config, ensemble_seed, todo, bin_s, scheduler, n_workers, keep) -> None:
    """Submit one :func:`onset_record` task per run and hand each result to keep() as it ends."""
    from distributed import Client, LocalCluster, as_completed

    from .ensemble import warm_numba_cache

    warm_numba_cache()  # compile once here; the workers then load Numba's cache
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=n_workers or 1, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout="30s")
    try:
        futures = {client.submit(onset_record, config, ensemble_seed, i, bin_s, pure=False,
                                 key=f"granchaos-onset-record-{ensemble_seed}-{i}"): i
                   for i in todo}
        for fut in as_completed(futures):
            i = futures[fut]
            if fut.status == "error" and isinstance(fut.exception(), GranchaosError):
                keep(index=i, error=fut.exception())
            else:
                keep(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
