"""Ensembles of onset, decay or pair runs on Dask, with streaming statistics and checkpoints.

One ensemble is (kind, resolved config, ensemble seed S, number of runs M).  Run i draws
everything from child i of ``numpy.random.SeedSequence(S)`` (:func:`run_seed`), so any run can be
recomputed alone, bit for bit (:func:`run_single`).

Work is cut into *batches* of consecutive run indices.  A worker runs its batch one run at a time
and returns only what the ensemble keeps (:class:`BatchResult`): per step (or, with ``bin_s``, per
bin of each run's bin averages) the count, mean and M2 of the observables over its runs (float64,
:class:`~granchaos.stats.RunningStats`),
the per-run block averages (``protocol.block`` seconds) and the Fig. 2 snapshots of its lowest run
index.  The client merges batches with Chan's algorithm as they finish (never holding all runs'
series), keeps a bounded number of batches in flight, and after finished batches checkpoints
everything into the HDF5 file atomically (copy, update, ``os.replace``).  The file layout
(docs/ensemble-format.md, format ``granchaos-ensemble/1``) is owned by
:mod:`granchaos.ensemble_file`: writer, reader, resume, merge and bin.  Runs first .. first+M-1
(``first``) make chunks of one ensemble; :func:`verify_runs` recomputes runs of a file.

Engines: the default is a :class:`distributed.LocalCluster` started in process, one
single-threaded worker process per core; ``scheduler="ADDRESS"`` uses an existing cluster (e.g.
dask-jobqueue on Slurm, see docs/ensemble.md); ``scheduler="serial"`` runs the batches in this
process without Dask (debugging, tests).

Python API::

    from granchaos import Config
    from granchaos.ensemble import run_ensemble, run_single
    summary = run_ensemble("pair", Config(), seed=7, runs=100, out="pairs.h5")
    again = run_single("pair", Config(), ensemble_seed=7, index=42)   # RunResult of run 42
"""
from __future__ import annotations

import json
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .config import Config
from .errors import GranchaosError
from .filelock import holding_output_lock
from .protocols import Protocol, RunResult, get_protocol, run_protocol
from .seeds import child_seed
from .ensemble_file import (BLOCK_QUANTITIES, FORMAT, OBSERVABLES, RECORDS_OF_KIND,
                            STEP_OBSERVABLES, Meta, RecordPart, checkpoint,
                            record_times as _record_times, steps_per_bin)
from .stats import block_means, steps_per_block
# The engines, the checkpoints and the progress of run_ensemble live in their own modules;
# their names stay importable from here.
from .ensemble_checkpoints import (CHECKPOINT_OVERHEAD, _Checkpointer, _open_output,  # noqa: F401
                                   _provenance, _session_entry, _stored_runs, _update_session)
from .ensemble_engines import (BATCHES_PER_THREAD, MAX_BATCH, MAX_HELD_RESULTS,  # noqa: F401
                               _DaskEngine, _InOrder, _resubmit_or_raise, _retries_exhausted,
                               _SerialEngine, _submit_up_to, _worker_lost, default_batch_size)
from .ensemble_progress import (EnsembleProgress, _hms, _merge_result, _progress_bar,  # noqa: F401
                                _StopFlag)

__all__ = ["FORMAT", "RECORDS_OF_KIND", "step_quantities", "BLOCK_QUANTITIES", "run_seed", "run_single",
           "run_blocks", "run_batch", "run_ensemble", "record_times", "warm_numba_cache",
           "default_batch_size", "BatchResult", "EnsembleProgress"]

def step_quantities() -> dict[str, tuple[str, str, str]]:
    """Per-step statistics of a per-step file, as declared now (observables registered after
    import included): name -> (Recording attribute, unit, unit of variance)."""
    return {q: (OBSERVABLES[q].attr, OBSERVABLES[q].unit, OBSERVABLES[q].var_unit)
            for q in STEP_OBSERVABLES}


# ------------------------------------------------------------------------------ single runs

def run_seed(ensemble_seed: int, index: int) -> np.random.SeedSequence:
    """The SeedSequence of run `index` of the ensemble seeded `ensemble_seed` (child `index` of
    SeedSequence(ensemble_seed), computed without spawning)."""
    ensemble_seed, index = _check_seed(ensemble_seed), int(index)
    if index < 0:
        raise GranchaosError(f"run index {index} must be >= 0")
    return child_seed(np.random.SeedSequence(ensemble_seed), index)


def run_single(kind: str | Protocol, config: Config, ensemble_seed: int, index: int,
               progress: bool = False) -> RunResult:
    """Recompute run `index` of an ensemble alone: the same RunResult, bit for bit, as its
    contribution inside the ensemble (see :func:`run_blocks` for its stored block averages).
    kind: a registered protocol's name, or the Protocol itself (what a Dask task carries, so
    that a worker runs a protocol registered only in the client)."""
    protocol = kind if isinstance(kind, Protocol) else get_protocol(kind)
    return run_protocol(protocol, config, run_seed(ensemble_seed, index), progress=progress)


def run_blocks(result: RunResult, config: Config) -> dict[str, dict[str, np.ndarray]]:
    """The per-run block averages an ensemble stores for a run: {record: {quantity: (B,)}}, with
    quantity "t" (block centre times [s]), "lambda" [1/s], "V" [m/s]."""
    steps = steps_per_block(config.protocol.block, config.model.dt)
    out = {}
    for name, rec in result.records.items():
        out[name] = {"t": block_means(record_times(rec, config), steps)}
        for q in BLOCK_QUANTITIES:
            out[name][q] = block_means(getattr(rec, OBSERVABLES[q].attr), steps)
    return out


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise GranchaosError(f"ensemble seed {seed!r} must be a non-negative integer")
    return int(seed)


# ------------------------------------------------------------------------ batch (on a worker)

@dataclass
class BatchResult:
    """Merged contribution of a batch of runs (what a worker sends back; no per-step series).

    indices: runs that finished (ascending); failed: {index: one-line reason} of runs that raised
    a GranchaosError (e.g. a pile that did not settle), left out of the statistics; records:
    {name: RecordPart}; snapshot_index/snapshots: the Fig. 2 snapshots of the lowest finished run;
    seconds: compute time of the batch on its worker [s]; worker ("host:pid"), started and
    finished (Unix times) place it on the timeline.
    """

    indices: list[int]
    failed: dict[int, str]
    records: dict[str, RecordPart]
    snapshot_index: int | None
    snapshots: dict[str, dict]
    seconds: float
    worker: str = ""
    started: float = 0.0
    finished: float = 0.0


def record_times(rec, config: Config) -> np.ndarray:
    """The stored time axis of a per-step record: t0 + dt * arange(K) [s] with t0 = rec.t[0]
    (the end of its first step) and dt = model.dt; equal to rec.t up to rounding."""
    return _record_times(rec, config.model.dt)


def _single_numba_thread() -> None:
    """Run this worker's kernels on one Numba thread.

    Numba rereads NUMBA_NUM_THREADS from the environment at every compilation and refuses a
    value that differs from the one it was imported with once its thread pool exists. A spawned
    Dask worker re-imports the parent's ``__main__`` (the ``granchaos`` script, hence numba)
    before its Nanny applies any environment, so the variable is aligned with what numba read
    at import; ``set_num_threads(1)`` then limits the work to one thread."""
    try:
        import numba

        os.environ["NUMBA_NUM_THREADS"] = str(numba.config.NUMBA_NUM_THREADS)
        numba.set_num_threads(1)
    except Exception:  # noqa: BLE001 - a threading layer that cannot start is irrelevant here
        pass


def run_batch(kind: str | Protocol, config: Config, ensemble_seed: int, indices,
              bin_s: float | None = None) -> BatchResult:
    """Run the runs `indices` of an ensemble one after the other and fold them into one
    BatchResult (what a Dask task computes): per-step statistics, or with `bin_s` [s] the
    statistics of each run's bin averages (see granchaos.ensemble_file.run_series).  kind: a
    protocol's name or the Protocol (see :func:`run_single`)."""
    _single_numba_thread()
    started = time.time()
    t_start = time.perf_counter()
    steps = steps_per_block(config.protocol.block, config.model.dt)
    bin_steps = None if bin_s is None else steps_per_bin(bin_s, config.model.dt)
    records: dict[str, RecordPart] = {}
    done, failed = [], {}
    snap_index, snaps = None, {}
    for index in sorted(int(i) for i in indices):
        try:
            result = run_single(kind, config, ensemble_seed, index)
        except GranchaosError as exc:
            failed[index] = " ".join(str(exc).split())
            continue
        for name, rec in result.records.items():
            part = records.get(name)
            if part is None:
                stop = result.stop_times.get(name)
                part = records[name] = RecordPart.for_record(rec, config.model.dt, steps, stop,
                                                             bin_steps)
            part.add_run(index, rec)
        done.append(index)
        if snap_index is None:
            snap_index, snaps = index, _timed_snapshots(result)
    import socket

    return BatchResult(done, failed, records, snap_index, snaps, time.perf_counter() - t_start,
                       worker=f"{socket.gethostname()}:{os.getpid()}", started=started,
                       finished=time.time())


def _timed_snapshots(result: RunResult) -> dict[str, dict]:
    """The snapshots of a run, each with its time in record time [s] (``record_time``; see
    :attr:`RunResult.snapshot_times`: the settled pile before the first record is at minus the
    lead-in, the avalanche of a decay record at its drum stop)."""
    return {name: {**snap, "record_time": float(result.snapshot_times[name])}
            for name, snap in result.snapshots.items()}


# ------------------------------------------------------------------------------ verify

@dataclass
class RunCheck:
    """Outcome of recomputing one run of a file: index, and None (identical) or the first
    difference (see :func:`granchaos.ensemble_file.first_difference`)."""

    index: int
    difference: str | None

    @property
    def identical(self) -> bool:
        return self.difference is None

    def line(self) -> str:
        return f"run {self.index}: " + ("identical" if self.identical else f"differs: {self.difference}")


def verify_runs(path, indices=None, runs: int | None = None, progress: bool = False,
                on_run: Callable[[RunCheck], None] | None = None) -> list[RunCheck]:
    """Recompute runs of an ensemble file from its own config and seed and compare their block
    rows (and the snapshots of the snapshot run) bit for bit.

    indices: the run indices to check (each must be in the file); runs: check the `runs` lowest
    indices of runs_done instead; default: the lowest one.  on_run is called after each run."""
    from .ensemble_file import first_difference, read_ensemble, stored_block_rows

    ens = read_ensemble(path)
    done = sorted(int(i) for i in ens.runs_done)
    if not done:
        raise GranchaosError(f"{path}: runs_done is empty; nothing to verify")
    if indices:
        missing = sorted(set(int(i) for i in indices) - set(done))
        if missing:
            raise GranchaosError(f"{path}: runs {', '.join(map(str, missing[:5]))} are not in runs_done "
                                 f"(it holds {len(done)} runs, {done[0]}..{done[-1]})")
        wanted = sorted(set(int(i) for i in indices))
    else:
        wanted = done[: (runs or 1)]
    config = Config.from_dict(json.loads(ens.config))
    stored = stored_block_rows(path, wanted)
    out = []
    from tqdm.auto import tqdm

    for i in tqdm(wanted, desc="verify", unit="run", disable=not progress):
        result = run_single(ens.kind, config, ens.seed, i)
        diff = first_difference(stored[i], run_blocks(result, config))
        if diff is None:
            for name, snap in ens.snapshots.items():
                if snap.run_index == i and name in result.snapshots:
                    fresh = result.snapshots[name]
                    for key in ("positions", "velocities"):
                        if not np.array_equal(getattr(snap, key), fresh[key]):
                            d = float(np.max(np.abs(getattr(snap, key) - fresh[key])))
                            diff = f"snapshots/{name}/{key}: largest difference {d:.3g} " \
                                   f"{'m' if key == 'positions' else 'm/s'}"
                            break
                if diff:
                    break
        check = RunCheck(i, diff)
        out.append(check)
        if on_run is not None:
            on_run(check)
    return out


# ------------------------------------------------------------------------------ engines

def warm_numba_cache() -> float:
    """Compile (or load from Numba's on-disk cache) every kernel a run uses, by running a tiny
    pair protocol in this process; returns the seconds it took.  Done once in the client before
    workers start, so that they load the cache instead of all compiling at once."""
    t0 = time.perf_counter()
    try:
        _tiny_run()
    except GranchaosError:
        pass  # the kernels are compiled (and cached) by then; the real runs report real errors
    return time.perf_counter() - t0


def _tiny_run() -> None:
    from .config import ModelParams, ProtocolParams, SettleParams

    cfg = Config(model=ModelParams(n_mobile=12, n_wall=24, period=36.0),
                 settle=SettleParams(speed=1e-2, hold=0.004, max_time=2.0),
                 protocol=ProtocolParams(equilibration_angle=0.01, onset_duration=0.002,
                                         decay_rotating=0.001, decay_total=0.002, block=0.001))
    run_protocol("pair", cfg, np.random.SeedSequence(0))


# ---------------------------------------------------------------------------- the ensemble

@holding_output_lock
def run_ensemble(kind: str, config: Config, seed: int, runs: int, out, *, resume: bool = False,
                 scheduler: str | None = None, n_workers: int | None = None,
                 batch_size: int | None = None, in_flight_per_worker: int = 2,
                 checkpoint_every: float | None = None, retries: int = 2,
                 progress: bool = True, max_batches: int | None = None,
                 on_batch: Callable[[EnsembleProgress], None] | None = None, first: int = 0,
                 bin_s: float | None = None, command: str = "") -> EnsembleProgress:
    """Run (or continue) runs first .. first+runs-1 of the ensemble (kind, config, seed) into the
    file `out`.

    first: index of the first run (run i is always child i of SeedSequence(seed), so files of
    disjoint ranges are pieces of one ensemble and merge exactly).  bin_s: store the statistics
    over runs of each run's bin averages over bins of bin_s seconds (a whole number of model.dt)
    instead of per-step statistics (docs/ensemble-format.md).  command: the command line, kept in
    the file's provenance.

    scheduler: None = a LocalCluster of n_workers (default os.cpu_count()) single-threaded worker
    processes; "serial" = in this process without Dask; anything else = the address of a running
    Dask scheduler.  batch_size: runs per task (default :func:`default_batch_size`); at most
    in_flight_per_worker batches per worker thread are submitted at a time.  checkpoint_every:
    minimum seconds between checkpoints (default: adaptive, see CHECKPOINT_OVERHEAD; 0 = after
    every batch).  retries: Dask retries of a task that raised (a task whose worker died is
    rescheduled by Dask, and resubmitted here if Dask gives up).  max_batches: stop cleanly
    after that many finished batches (time-limited jobs, tests).  on_batch: called with the
    progress after each merged batch.

    An existing `out` without resume, or a resume of a file with another kind, seed or config,
    raises GranchaosError.  Ctrl-C (SIGINT) or SIGTERM stops cleanly after a final checkpoint
    and returns with .interrupted set.  Returns the EnsembleProgress of this call.
    """
    protocol = get_protocol(kind)
    meta = _checked_meta(kind, config, seed, runs, batch_size, in_flight_per_worker, first, bin_s,
                         command)
    out = Path(out)
    acc, history, exists = _open_output(out, meta, resume)
    processed = set(acc.runs_done) | set(acc.failed)
    todo = [i for i in meta.requested if i not in processed]
    prog = EnsembleProgress(out=out, kind=kind, runs=meta.runs, runs_done=len(acc.runs_done),
                            runs_failed=len(acc.failed))
    if not todo:
        prog.engine = "nothing to do"
        _record_empty_session(out, meta, acc, history, exists, processed, command)
        return prog

    session = _session_entry(0, command)
    history.append(session)
    warm_numba_cache()
    engine = (_SerialEngine(run_batch) if scheduler == "serial"
              else _DaskEngine(run_batch, scheduler, n_workers, retries))
    prog.engine = engine.describe()
    writer = _Checkpointer(out, meta, acc, history, session, prog, exists, checkpoint_every)
    bar = None
    try:
        pending, order = _plan_batches(engine, todo, batch_size, prog)
        bar = _progress_bar(kind, meta.runs, len(set(meta.requested) & processed), progress)
        _run_batches(engine, writer, bar, pending, order, (protocol, config, meta.seed, meta.bin_s),
                     in_flight_per_worker, retries, on_batch, max_batches)
    except Exception:
        _save_merged_runs(writer)  # a batch that cannot be computed (or merged): keep the rest
        raise
    finally:
        if bar is not None:
            bar.close()
        engine.cancel_all()
        engine.close()
        acc.close()
    return prog


def _checked_meta(kind: str, config: Config, seed, runs, batch_size, in_flight_per_worker, first,
                  bin_s, command: str) -> Meta:
    """The Meta of the requested ensemble, every count checked (and a bin that fits each record)
    before any work; GranchaosError (one line) otherwise."""
    seed = _check_seed(seed)
    runs, first = _check_request(runs, batch_size, in_flight_per_worker, first)
    meta = Meta(kind, config, seed, runs, first, None if bin_s is None else float(bin_s), command)
    if meta.bin_s is not None:
        _check_bin_fits(kind, config, meta.bin_steps)
    return meta


def _record_empty_session(out: Path, meta: Meta, acc, history: list, exists: bool,
                          processed: set, command: str) -> None:
    """Nothing left to run: a file whose requested range grows (a resume asking for runs it
    already holds) still gets the new range and a session entry in a checkpoint."""
    if exists and len(set(meta.requested) | processed) != _stored_runs(out):
        history.append(_session_entry(0, command))
        checkpoint(out, meta, acc, True, history, _provenance())


def _plan_batches(engine, todo: list[int], batch_size: int | None,
                  prog: EnsembleProgress) -> tuple[deque, dict[int, int]]:
    """The batches of the runs `todo` (after waiting for a Dask engine's first worker): the
    queue of batches to submit and {first run of a batch: its ordinal}; the batch size and the
    worker threads are noted in `prog`."""
    if isinstance(engine, _DaskEngine):
        engine.wait_for_workers()
    threads = engine.threads or 1
    size = batch_size or default_batch_size(len(todo), threads)
    prog.batch_size, prog.threads = size, threads
    pending = deque(todo[k:k + size] for k in range(0, len(todo), size))
    return pending, {batch[0]: k for k, batch in enumerate(pending)}


def _run_batches(engine, writer: _Checkpointer, bar, pending: deque, order: dict[int, int],
                 task_args: tuple, in_flight_per_worker: int, retries: int,
                 on_batch: Callable[[EnsembleProgress], None] | None,
                 max_batches: int | None) -> None:
    """Keep up to in_flight_per_worker batches per worker thread submitted, merge the finished
    ones in submission order (checkpointing as `writer` decides, calling on_batch) until all are
    done, max_batches are merged or a stop is requested; then the last checkpoint.
    task_args: (protocol, config, seed, bin_s) of every batch."""
    acc, prog = writer.acc, writer.prog
    finished = _InOrder(MAX_HELD_RESULTS)
    attempts: dict[int, int] = {}
    in_flight = 0
    t_start = writer.last_end = time.perf_counter()
    with _StopFlag() as stop:
        while (pending or in_flight) and not stop.requested:
            limit = max(1, engine.threads) * in_flight_per_worker
            in_flight += _submit_up_to(engine, pending, limit - in_flight, task_args)
            for batch, res, err in engine.ready(0.05):
                in_flight -= 1
                if err is not None:
                    _resubmit_or_raise(batch, err, attempts, retries, pending, prog, acc, writer.out)
                    continue
                finished.add(order[batch[0]], res)
            for res in finished.release():
                _merge_result(acc, res, prog, bar, t_start)
                writer.maybe(time.perf_counter())
                if on_batch is not None:
                    on_batch(prog)
                if max_batches is not None and prog.batches >= max_batches:
                    stop.requested = True
                if isinstance(engine, _DaskEngine):  # workers may come and go (Slurm)
                    engine.threads = engine.refresh_threads() or engine.threads
        prog.interrupted = bool(pending or in_flight or len(finished))
        prog.wall_s = time.perf_counter() - t_start
        if acc.unwritten or acc.snapshots_dirty or not writer.exists:
            writer.write(time.perf_counter())


def _save_merged_runs(writer: _Checkpointer) -> None:
    """After an error: checkpoint what was merged and not yet written (best effort; the original
    error is the one to report)."""
    acc = writer.acc
    if acc.unwritten or acc.snapshots_dirty:
        try:
            checkpoint(writer.out, writer.meta, acc, writer.exists, writer.history, _provenance())
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass


def _check_request(runs, batch_size, in_flight_per_worker, first) -> tuple[int, int]:
    """(runs, first) as ints; GranchaosError (one line) for counts that make no sense."""
    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise GranchaosError(f"--runs {runs!r} must be a positive integer")
    if batch_size is not None and batch_size < 1:
        raise GranchaosError(f"--batch-size {batch_size} must be >= 1")
    if in_flight_per_worker < 1:
        raise GranchaosError(f"--in-flight {in_flight_per_worker} must be >= 1")
    if isinstance(first, bool) or int(first) != first or first < 0:
        raise GranchaosError(f"--first {first!r} must be a non-negative integer")
    return int(runs), int(first)


def _check_bin_fits(kind: str, config: Config, bin_steps: int) -> None:
    """A one-line error before any work if a bin is longer than a record of protocol `kind`."""
    protocol, dt = get_protocol(kind), config.model.dt
    for name, seconds in protocol.record_seconds(config).items():
        if bin_steps > int(round(seconds / dt)):
            raise GranchaosError(f"--bin {bin_steps * dt:g} s is longer than the {name} record "
                                 f"({protocol.record_source(name)} = {seconds:g} s)")


