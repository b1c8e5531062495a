"""The ensemble file's side of a `granchaos.ensemble.run_ensemble` session: opening the output,
the checkpoint policy, and the session and provenance entries each checkpoint writes.

Owns `_open_output` (a new file, or the checkpoint read back with --resume), `_Checkpointer`
(at most one checkpoint per `checkpoint_every` seconds, or adaptive so that writing costs at
most `CHECKPOINT_OVERHEAD` of the wall time), the session entry of the file's history
(`_session_entry`, `_update_session`: runs, compute and wall seconds [s], engine) and the
provenance (`_provenance`: package version and git commit, looked up once per process).  The
file layout itself is owned by `granchaos.ensemble_file`.
"""
from __future__ import annotations

import time
from pathlib import Path

from .ensemble_file import Accumulated, Meta, checkpoint, describe_file, load, remove_stale_temps
from .ensemble_progress import EnsembleProgress
from .errors import GranchaosError


CHECKPOINT_OVERHEAD = 0.01
"""With the default checkpoint policy, the client spends at most this fraction of the wall time
writing checkpoints: it writes after a finished batch unless the last write was less than
(write time / CHECKPOINT_OVERHEAD) ago; small files are therefore written after (nearly) every
batch, a 70,000-run pair file (~0.5 GB, ~1.5 s per write) every ~2.5 minutes."""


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


def _provenance() -> dict[str, str]:
    """granchaos.formats.run_file.provenance(), with the git commit looked up once per process."""
    import datetime as _dt

    global _PROVENANCE
    if _PROVENANCE is None:
        from .formats.run_file import provenance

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


def _update_session(session: dict, prog: EnsembleProgress) -> None:
    session["runs"] = prog.runs_new
    session["compute_s"] = round(prog.compute_s, 3)
    session["wall_s"] = round(prog.wall_s, 3)
    session["engine"] = prog.engine


def _stored_runs(out: Path) -> int:
    """The number of runs the ensemble file `out` was requested for (n_runs_requested)."""
    return describe_file(out)["runs_requested"]
