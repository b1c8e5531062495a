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
import math
import os
import signal
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

from .config import Config
from .errors import GranchaosError
from .filelock import holding_output_lock
from .protocols import Protocol, RunResult, get_protocol, run_protocol
from .seeds import child_seed
from .ensemble_file import (BLOCK_QUANTITIES, FORMAT, OBSERVABLES, RECORDS_OF_KIND,
                            STEP_OBSERVABLES, Accumulated, Meta, RecordPart, checkpoint, load,
                            record_times as _record_times, remove_stale_temps, steps_per_bin)
from .stats import block_means, steps_per_block

__all__ = ["FORMAT", "RECORDS_OF_KIND", "QUANTITIES", "BLOCK_QUANTITIES", "run_seed", "run_single",
           "run_blocks", "run_batch", "run_ensemble", "record_times", "warm_numba_cache",
           "default_batch_size", "BatchResult", "EnsembleProgress"]

QUANTITIES = {q: (OBSERVABLES[q].attr, OBSERVABLES[q].unit, OBSERVABLES[q].var_unit)
              for q in STEP_OBSERVABLES}
"""Per-step statistics of a per-step file: name -> (Recording attribute, unit, unit of variance)."""

MAX_BATCH = 16
"""Largest default batch: a worker that dies loses at most this many runs."""

CHECKPOINT_OVERHEAD = 0.01
"""With the default checkpoint policy, the client spends at most this fraction of the wall time
writing checkpoints: it writes after a finished batch unless the last write was less than
(write time / CHECKPOINT_OVERHEAD) ago; small files are therefore written after (nearly) every
batch, a 70,000-run pair file (~0.5 GB, ~1.5 s per write) every ~2.5 minutes."""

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


class _SerialEngine:
    """Runs batches in this process, one at a time, when asked for a result (no Dask)."""

    threads = 1

    def __init__(self):
        self._queue: deque = deque()

    def submit(self, batch, args):
        self._queue.append((batch, args))
        return batch

    def ready(self, timeout: float):
        if not self._queue:
            return []
        batch, args = self._queue.popleft()
        return [(batch, run_batch(*args), None)]

    def refresh_threads(self) -> int:
        return 1

    def cancel_all(self):
        self._queue.clear()

    def close(self):
        pass

    def describe(self) -> str:
        return "serial (in this process)"


class _DaskEngine:
    """Batches as Dask tasks, tracked with distributed.as_completed."""

    def __init__(self, scheduler: str | None, n_workers: int | None, retries: int):
        from distributed import Client, LocalCluster, as_completed

        self.cluster = None
        if scheduler is None:
            n = n_workers or os.cpu_count() or 1
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address=None,
                                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
            self.client = Client(self.cluster)
            self.where = f"LocalCluster, {n} single-threaded worker processes"
        else:
            try:
                self.client = Client(scheduler, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise GranchaosError(f"cannot reach the Dask scheduler at {scheduler}: "
                                     f"{' '.join(str(exc).split())}") from None
            self.where = f"Dask scheduler {scheduler}"
        self.retries = retries
        self.ac = as_completed(with_results=False)
        self.futures = {}  # future -> batch
        self.threads = self.refresh_threads()

    def refresh_threads(self) -> int:
        workers = self.client.scheduler_info(n_workers=-1).get("workers", {})
        self.threads = sum(int(w.get("nthreads", 1)) for w in workers.values())
        return self.threads

    def wait_for_workers(self):
        if self.refresh_threads() == 0:
            print("waiting for Dask workers to join ...", file=sys.stderr)
            self.client.wait_for_workers(1)
            self.refresh_threads()

    def submit(self, batch, args):
        fut = self.client.submit(run_batch, *args, pure=False, retries=self.retries,
                                 key=f"granchaos-{args[0]}-runs-{batch[0]}-{batch[-1]}-"
                                     f"{uuid.uuid4().hex[:8]}")
        self.futures[fut] = batch
        self.ac.add(fut)
        return batch

    def ready(self, timeout: float):
        if self.ac.is_empty():
            return []
        if not self.ac.has_ready():
            time.sleep(timeout)
            return []
        out = []
        for fut in self.ac.next_batch(block=False):
            batch = self.futures.pop(fut)
            try:
                if fut.status == "finished":
                    out.append((batch, fut.result(), None))
                else:
                    err = fut.exception() if fut.status == "error" else None
                    out.append((batch, None, err or RuntimeError(f"task {fut.status}")))
            except Exception as exc:  # noqa: BLE001 - e.g. a result lost with its worker
                out.append((batch, None, exc))
            fut.release()
        return out

    def cancel_all(self):
        futs = list(self.futures)
        self.futures.clear()
        self.ac.clear()
        if futs:
            try:
                self.client.cancel(futs)
            except Exception:  # noqa: BLE001 - best effort while stopping
                pass

    def close(self):
        for closer in (self.client.close, getattr(self.cluster, "close", None)):
            if closer is not None:
                try:
                    closer()
                except Exception:  # noqa: BLE001 - best effort while stopping
                    pass

    def describe(self) -> str:
        return self.where


# ---------------------------------------------------------------------------- the ensemble

@dataclass
class EnsembleProgress:
    """Where an ensemble stands (given to on_batch callbacks and returned at the end).

    runs_done: runs merged in the file (all sessions); runs_new: merged in this call;
    runs_failed: runs left out because they raised (all sessions); batches: finished in this call;
    wall_s: seconds since the first submission; compute_s: summed worker compute time of this
    call's batches [s]; checkpoint_s: time spent writing checkpoints [s]; interrupted: stopped
    before all runs were done; resubmitted: batches sent again after Dask gave up on them;
    timeline: (worker, started, finished, runs) of every batch of this call (Unix times).
    """

    out: Path
    kind: str
    runs: int
    runs_done: int = 0
    runs_new: int = 0
    runs_failed: int = 0
    batches: int = 0
    batch_size: int = 0
    wall_s: float = 0.0
    compute_s: float = 0.0
    checkpoint_s: float = 0.0
    checkpoints: int = 0
    merge_s: float = 0.0
    engine: str = ""
    threads: int = 0
    interrupted: bool = False
    resubmitted: int = 0
    timeline: list = field(default_factory=list)

    @property
    def runs_per_hour(self) -> float:
        return 3600.0 * self.runs_new / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def core_hours(self) -> float:
        return self.compute_s / 3600.0

    def line(self) -> str:
        status = "interrupted" if self.interrupted else "done"
        fails = f", {self.runs_failed} failed" if self.runs_failed else ""
        per_run = self.compute_s / self.runs_new if self.runs_new else math.nan
        return (f"ensemble {self.kind} {status}: {self.runs_done} of {self.runs} runs in {self.out} "
                f"({self.runs_new} this session{fails}) in {_hms(self.wall_s)} on {self.engine}; "
                f"{self.runs_per_hour:.4g} runs/h, {per_run:.3g} s/run, "
                f"{self.core_hours:.3g} core-hours")


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class _StopFlag:
    """SIGINT/SIGTERM -> stop after the current step, checkpoint, exit cleanly; a second SIGINT
    raises KeyboardInterrupt (the file is still valid: it is only ever replaced atomically)."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


BATCHES_PER_THREAD = 8
"""Default batch size aims at this many batches per worker thread (load balance at the end)."""


MAX_HELD_RESULTS = 8
"""Finished batches the client holds back to merge them in submission order (~80 MB each for
pair runs at the paper's durations)."""


class _InOrder:
    """Releases finished batches in submission order, so that the floating-point sums of the
    per-step statistics (and the file) do not depend on the schedule.

    At most `cap` results wait for an earlier, slower batch; beyond that they are released early
    (memory stays bounded on a large cluster, and the statistics then agree across schedules to
    rounding instead of bit for bit).
    """

    def __init__(self, cap: int):
        self.cap = cap
        self.next = 0
        self.held: dict[int, BatchResult] = {}
        self.early: set[int] = set()
        self.released_early = 0

    def add(self, ordinal: int, result: "BatchResult") -> None:
        self.held[ordinal] = result

    def release(self) -> list["BatchResult"]:
        out = []
        while self.next in self.held or self.next in self.early:
            if self.next in self.held:
                out.append(self.held.pop(self.next))
            else:
                self.early.discard(self.next)
            self.next += 1
        if len(self.held) > self.cap:
            for k in sorted(self.held):
                out.append(self.held.pop(k))
                self.early.add(k)
                self.released_early += 1
        return out

    def __len__(self) -> int:
        return len(self.held)


def default_batch_size(n_todo: int, threads: int) -> int:
    """Runs per task: about BATCHES_PER_THREAD batches per worker thread, between 1 and
    MAX_BATCH runs (70,000 runs on 200 cores: 16)."""
    return max(1, min(MAX_BATCH, math.ceil(n_todo / (BATCHES_PER_THREAD * max(threads, 1)))))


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
    seed = _check_seed(seed)
    runs, first = _check_request(runs, batch_size, in_flight_per_worker, first)
    meta = Meta(kind, config, seed, runs, first, None if bin_s is None else float(bin_s), command)
    if meta.bin_s is not None:
        _check_bin_fits(kind, config, meta.bin_steps)
    out = Path(out)
    acc, history, exists = _open_output(out, meta, resume)
    processed = set(acc.runs_done) | set(acc.failed)
    todo = [i for i in meta.requested if i not in processed]
    prog = EnsembleProgress(out=out, kind=kind, runs=runs, runs_done=len(acc.runs_done),
                            runs_failed=len(acc.failed))
    if not todo:
        prog.engine = "nothing to do"
        if exists and len(set(meta.requested) | processed) != _stored_runs(out):
            history.append(_session_entry(0, command))
            checkpoint(out, meta, acc, True, history, _provenance())
        return prog

    session = _session_entry(0, command)
    history.append(session)
    warm_numba_cache()
    engine = _SerialEngine() if scheduler == "serial" else _DaskEngine(scheduler, n_workers, retries)
    prog.engine = engine.describe()
    writer = _Checkpointer(out, meta, acc, history, session, prog, exists, checkpoint_every)
    bar = None
    try:
        if isinstance(engine, _DaskEngine):
            engine.wait_for_workers()
        threads = engine.threads or 1
        size = batch_size or default_batch_size(len(todo), threads)
        prog.batch_size, prog.threads = size, threads
        pending = deque(todo[k:k + size] for k in range(0, len(todo), size))
        order = {batch[0]: k for k, batch in enumerate(pending)}
        finished = _InOrder(MAX_HELD_RESULTS)
        attempts: dict[int, int] = {}
        in_flight = 0
        bar = _progress_bar(kind, runs, len(set(meta.requested) & processed), progress)
        t_start = writer.last_end = time.perf_counter()
        with _StopFlag() as stop:
            while (pending or in_flight) and not stop.requested:
                limit = max(1, engine.threads) * in_flight_per_worker
                in_flight += _submit_up_to(engine, pending, limit - in_flight,
                                           (protocol, config, seed, meta.bin_s))
                for batch, res, err in engine.ready(0.05):
                    in_flight -= 1
                    if err is not None:
                        _resubmit_or_raise(batch, err, attempts, retries, pending, prog, acc, out)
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
    except Exception:
        # A batch that cannot be computed (or merged): keep everything merged before it.
        if acc.unwritten or acc.snapshots_dirty:
            try:
                checkpoint(out, meta, acc, writer.exists, history, _provenance())
            except Exception:  # noqa: BLE001 - the original error is the one to report
                pass
        raise
    finally:
        if bar is not None:
            bar.close()
        engine.cancel_all()
        engine.close()
        acc.close()
    return prog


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


def _open_output(out: Path, meta: Meta, resume: bool):
    """(Accumulated, session history, whether the file exists) of the output: a checkpoint read
    back with --resume, else a new one (its folder made); an existing file without --resume is
    refused in one line."""
    remove_stale_temps(out)
    if out.exists():
        if not resume:
            raise GranchaosError(f"{out} exists; pass --resume to continue it, or choose another --out")
        acc, history = load(out, meta)
        return acc, history, True
    if not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    return Accumulated(), [], False


def _progress_bar(kind: str, runs: int, initial: int, progress: bool):
    """The tqdm bar of an ensemble: runs done of runs requested, with the rate as postfix."""
    from tqdm.auto import tqdm

    return tqdm(total=runs, initial=initial, unit="run", desc=f"ensemble {kind}",
                disable=not progress, dynamic_ncols=True,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}<{remaining}{postfix}]")


def _submit_up_to(engine, pending: deque, room: int, args: tuple) -> int:
    """Submit up to `room` batches from the front of `pending`; returns how many."""
    protocol, config, seed, bin_s = args
    n = 0
    while pending and n < room:
        batch = pending.popleft()
        engine.submit(batch, (protocol, config, seed, batch, bin_s))
        n += 1
    return n


def _resubmit_or_raise(batch, err, attempts: dict, retries: int, pending: deque, prog, acc,
                       out: Path) -> None:
    """A batch that failed: a lost worker's batch goes back to the front of `pending` (Dask gave
    up on it) until the retry limit; any other error is raised as one line."""
    n = attempts[batch[0]] = attempts.get(batch[0], 0) + 1
    if _worker_lost(err) and n > retries + 1:
        raise _retries_exhausted(batch, n, err, acc, out)
    if not _worker_lost(err):
        raise GranchaosError(f"runs {batch[0]}..{batch[-1]} failed: "
                             f"{type(err).__name__}: {' '.join(str(err).split())}")
    pending.appendleft(batch)
    prog.resubmitted += 1


def _merge_result(acc, res, prog, bar, t_start: float) -> None:
    """Merge one batch's statistics (checked first: a bad batch leaves acc unchanged) and count
    it in the progress and the bar."""
    t0 = time.perf_counter()
    acc.merge(res)
    prog.merge_s += time.perf_counter() - t0
    prog.batches += 1
    prog.runs_new += len(res.indices)
    prog.runs_done = len(acc.runs_done)
    prog.runs_failed = len(acc.failed)
    prog.compute_s += res.seconds
    prog.timeline.append((res.worker, res.started, res.finished, len(res.indices)))
    bar.update(len(res.indices) + len(res.failed))
    prog.wall_s = time.perf_counter() - t_start
    bar.set_postfix_str(f"{prog.runs_per_hour:.3g} runs/h", refresh=False)


class _Checkpointer:
    """Writes the ensemble's checkpoints: at most one per `every` seconds, or (every = None) so
    that writing costs at most CHECKPOINT_OVERHEAD of the time since the last one."""

    def __init__(self, out, meta, acc, history, session, prog, exists: bool, every):
        self.out, self.meta, self.acc, self.history = out, meta, acc, history
        self.session, self.prog, self.exists, self.every = session, prog, exists, every
        self.last_end, self.last_cost = time.perf_counter(), 0.0

    def maybe(self, now: float) -> None:
        """Checkpoint if one is due at `now` (perf_counter seconds)."""
        due = self.every if self.every is not None else self.last_cost / CHECKPOINT_OVERHEAD
        if now - self.last_end >= due:
            self.write(now)

    def write(self, now: float) -> None:
        """Checkpoint now: the session's entry updated, the file replaced atomically."""
        _update_session(self.session, self.prog)
        checkpoint(self.out, self.meta, self.acc, self.exists, self.history, _provenance())
        self.exists = True
        self.last_end = time.perf_counter()
        self.last_cost = self.last_end - now
        self.prog.checkpoint_s += self.last_cost
        self.prog.checkpoints += 1


def _retries_exhausted(batch, n: int, err: BaseException, acc, out: Path) -> GranchaosError:
    """The one-line error of a batch whose worker died `n` times: Dask's retry limit reached
    (distributed.scheduler.allowed-failures, then ``retries`` resubmissions here)."""
    which = f"run {batch[0]}" if len(batch) == 1 else f"runs {batch[0]}..{batch[-1]}"
    return GranchaosError(
        f"{which} lost its worker {n} times ({type(err).__name__}: Dask's "
        f"retry limit reached; a worker keeps dying, e.g. out of memory); {len(acc.runs_done)} "
        f"runs merged so far are kept in {out}; continue with the same command and --resume")


def _worker_lost(err: BaseException) -> bool:
    """True for failures of the machinery rather than of the batch: a worker that died (Dask's
    KilledWorker after allowed-failures), a cancelled or lost task, a broken connection."""
    try:
        from distributed import KilledWorker
    except ImportError:  # pragma: no cover
        KilledWorker = ()
    import asyncio
    import concurrent.futures

    if isinstance(err, GranchaosError):
        return False
    return isinstance(err, (KilledWorker, OSError, asyncio.CancelledError,
                            concurrent.futures.CancelledError)) or (
        isinstance(err, RuntimeError) and str(err).startswith("task "))


def _provenance() -> dict[str, str]:
    """granchaos.io.provenance(), with the git commit looked up once per process."""
    import datetime as _dt

    global _PROVENANCE
    if _PROVENANCE is None:
        from .io import provenance

        _PROVENANCE = provenance()
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    return {**_PROVENANCE, "created": now}


_PROVENANCE: dict | None = None


def _session_entry(runs: int, command: str = "") -> dict:
    p = _provenance()
    entry = {"package_version": p["package_version"], "git_commit": p["git_commit"],
             "started": p["created"], "runs": runs, "compute_s": 0.0}
    if command:
        entry["command"] = command
    return entry


def _check_bin_fits(kind: str, config: Config, bin_steps: int) -> None:
    """A one-line error before any work if a bin is longer than a record of protocol `kind`."""
    protocol, dt = get_protocol(kind), config.model.dt
    for name, seconds in protocol.record_seconds(config).items():
        if bin_steps > int(round(seconds / dt)):
            raise GranchaosError(f"--bin {bin_steps * dt:g} s is longer than the {name} record "
                                 f"({protocol.record_source(name)} = {seconds:g} s)")


def _update_session(session: dict, prog: EnsembleProgress) -> None:
    session["runs"] = prog.runs_new
    session["compute_s"] = round(prog.compute_s, 3)
    session["wall_s"] = round(prog.wall_s, 3)
    session["engine"] = prog.engine


def _stored_runs(out: Path) -> int:
    with h5py.File(out, "r") as f:
        return int(f.attrs["n_runs_requested"])
