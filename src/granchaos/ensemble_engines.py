"""Where an ensemble's batches run and how they come back (used by `granchaos.ensemble`).

Owns the two engines -- `_SerialEngine` (in this process, no Dask) and `_DaskEngine` (a
LocalCluster started here, or a running Dask scheduler) -- which both submit a batch, report
the batches that are ready as (batch, BatchResult or None, error or None) and cancel and close;
the default batch size (`default_batch_size`, `MAX_BATCH`, `BATCHES_PER_THREAD`); the in-order
release of finished batches (`_InOrder`, `MAX_HELD_RESULTS`), so that the statistics do not
depend on the schedule; and what happens to a failed batch (`_resubmit_or_raise`: a lost
worker's batch is sent again up to the retry limit, any other error is one line).  The batch
function itself (`granchaos.ensemble.run_batch`) is given to an engine by its caller.
"""
from __future__ import annotations

import math
import os
import sys
import time
import uuid
from collections import deque
from pathlib import Path

from .errors import GranchaosError


MAX_BATCH = 16
"""Largest default batch: a worker that dies loses at most this many runs."""


class _SerialEngine:
    """Runs batches in this process, one at a time, when asked for a result (no Dask).
    task: the batch function, called as task(*args) (granchaos.ensemble.run_batch)."""

    threads = 1

    def __init__(self, task):
        self._task = task
        self._queue: deque = deque()

    def submit(self, batch, args):
        self._queue.append((batch, args))
        return batch

    def ready(self, timeout: float):
        if not self._queue:
            return []
        batch, args = self._queue.popleft()
        return [(batch, self._task(*args), None)]

    def refresh_threads(self) -> int:
        return 1

    def cancel_all(self):
        self._queue.clear()

    def close(self):
        pass

    def describe(self) -> str:
        return "serial (in this process)"


class _DaskEngine:
    """Batches as Dask tasks, tracked with distributed.as_completed.  task: the batch function
    each Dask task runs as task(*args) (granchaos.ensemble.run_batch, importable on the workers)."""

    def __init__(self, task, scheduler: str | None, n_workers: int | None, retries: int):
        from distributed import Client, LocalCluster, as_completed

        self.task = task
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
        fut = self.client.submit(self.task, *args, pure=False, retries=self.retries,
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
        self.held: dict[int, object] = {}  # ordinal -> BatchResult
        self.early: set[int] = set()
        self.released_early = 0

    def add(self, ordinal: int, result) -> None:
        """Hold `result` (a BatchResult), the `ordinal`-th batch submitted."""
        self.held[ordinal] = result

    def release(self) -> list:
        """The BatchResults that may be merged now, in submission order."""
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
