"""Where a running ensemble stands: the progress record, its progress bar, and the clean stop
on Ctrl-C / SIGTERM (used by `granchaos.ensemble.run_ensemble`).

Owns `EnsembleProgress` (runs done, new and failed, batches, wall, compute and checkpoint times
[s], the engine, the batch timeline; given to on_batch callbacks and returned at the end),
`_merge_result` (one finished batch merged into the statistics and counted), the tqdm bar
(`_progress_bar`) and `_StopFlag` (stop after the current batch; a second SIGINT raises
KeyboardInterrupt).
"""
from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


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


def _progress_bar(kind: str, runs: int, initial: int, progress: bool):
    """The tqdm bar of an ensemble: runs done of runs requested, with the rate as postfix."""
    from tqdm.auto import tqdm

    return tqdm(total=runs, initial=initial, unit="run", desc=f"ensemble {kind}",
                disable=not progress, dynamic_ncols=True,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}<{remaining}{postfix}]")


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
