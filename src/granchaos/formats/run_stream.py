"""`granchaos run` in bounded memory: a run's record streamed to its file in chunks.

A run of any duration is advanced CHUNK_STEPS steps at a time (the engine gives the same result
bit for bit however a run is cut into calls); each chunk's per-step observables -- or, with a bin
width, their bin averages -- are appended to resizable, compressed datasets of the run file
(layout of :mod:`granchaos.formats.run_file`, format ``granchaos-run/1``), snapshots are written as they are
taken, and the final state at the end.  Memory stays at one chunk (~5 MB) whatever the duration.
The file is written to a temporary sibling and renamed when complete.

:func:`check_storable` refuses, in one line and before any work, a request whose record cannot
be stored: more samples than fit the free disk space (an uncompressed upper bound of
RECORD_BYTES_PER_SAMPLE bytes per sample), or an absurd number of steps.
"""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import h5py
import numpy as np

from ..errors import GranchaosError
from ..integrity import create_checked

CHUNK_STEPS = 100_000
"""Steps advanced and written per chunk (~5 MB of per-step record)."""

RECORD_BYTES_PER_SAMPLE = 72
"""Uncompressed bytes of one stored sample: t, V, lambda, max_overlap, PR, lambda_all,
lambda_si (float64) and rattlers, contacts (int64; float64 bin averages when binned); a run
with k > 1 tangent vectors adds 16 k (lambda_q and its running average)."""

MAX_STEPS = 2 ** 53
"""More steps than this cannot even be counted exactly in float64 time; refused."""

_H5_CHUNK = 65_536


def _human(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB", "EB"):
        if abs(n) < 1000 or unit == "EB":
            return f"{n:.3g} {unit}"
        n /= 1000.0
    return f"{n:.3g} EB"


def record_samples(n_steps: int, bin_steps: int | None) -> int:
    """Samples stored for n_steps steps: every step, or one per whole bin."""
    return n_steps if bin_steps is None else n_steps // bin_steps


def sample_bytes(vectors: int = 1) -> int:
    """Uncompressed bytes of one stored sample of a run with `vectors` tangent vectors."""
    return RECORD_BYTES_PER_SAMPLE + (16 * vectors if vectors > 1 else 0)


def check_storable(out: Path, duration_s: float, dt_s: float, bin_steps: int | None,
                   extra_bytes: int = 0, vectors: int = 1) -> int:
    """Number of steps of a run of duration_s at dt_s [s]; GranchaosError (one line) if its
    record (with `vectors` tangent vectors) cannot be stored in out's directory (disk space) or
    the request is absurd."""
    steps = duration_s / dt_s
    if not math.isfinite(steps) or steps > MAX_STEPS:
        raise GranchaosError(f"--duration {duration_s:g} s is {steps:.3g} time steps of {dt_s:g} s: "
                             f"more than granchaos can count ({MAX_STEPS:.3g})")
    n = int(round(steps))
    per = sample_bytes(vectors)
    need = record_samples(n, bin_steps) * per + extra_bytes
    directory = Path(out).resolve().parent
    free = shutil.disk_usage(directory if directory.exists() else Path.cwd()).free
    if need > free:
        hint = ""
        if bin_steps is None:
            bin_1s = max(1, int(round(1.0 / dt_s)))
            hint = (f"; --bin 1 stores one bin average per second instead "
                    f"(~{_human(record_samples(n, bin_1s) * per)})")
        raise GranchaosError(f"the record of --duration {duration_s:g} s ({n:.4g} steps) needs up to "
                             f"{_human(need)}, but {directory} has {_human(free)} free{hint}")
    return n


class _Appender:
    """Resizable, gzip-compressed 1-D datasets of a record group, appended chunk by chunk."""

    def __init__(self, group: h5py.Group, units: dict[str, str], dtypes: dict[str, str]):
        self.group = group
        for name, unit in units.items():
            d = create_checked(group, name, shape=(0,), maxshape=(None,), dtype=dtypes[name],
                               chunks=(_H5_CHUNK,), compression="gzip", compression_opts=4,
                               shuffle=True)
            d.attrs["units"] = unit
        self.names = list(units)
        self.size = 0

    def append(self, arrays: dict[str, np.ndarray]) -> None:
        k = len(next(iter(arrays.values())))
        if k == 0:
            return
        for name in self.names:
            d = self.group[name]
            d.resize((self.size + k,))
            d[self.size:] = arrays[name]
        self.size += k


class RecordStream:
    """The run's /record/ group: per-step samples, or bin averages of bin_steps steps (a
    trailing partial bin is held back and never written), appended chunk by chunk."""

    def __init__(self, group: h5py.Group, config, bin_steps: int | None):
        from ..observables import observables_for

        self.declared = observables_for(config.lyapunov.vectors)
        self.bin_steps = bin_steps
        self.dt_s = float(config.model.dt)
        binned = bin_steps is not None
        group.attrs["sampling"] = "bin" if binned else "step"
        if binned:
            group.attrs["steps_per_bin"] = int(bin_steps)
            group.attrs["bin_width"] = bin_steps * self.dt_s
            group.attrs["bin_origin"] = 0.0
            group.attrs["bin_time"] = "mean of the times of the bin's steps"
        units = {"t": "s", **{ob.name: ob.unit for ob in self.declared}}
        dtypes = {"t": "f8", **{ob.name: "f8" if binned else ob.dtype for ob in self.declared}}
        self.rec = _Appender(group, units, dtypes)
        self.pending = {ob.name: np.empty(0) for ob in self.declared}

    @property
    def size(self) -> int:
        """Samples written so far."""
        return self.rec.size

    def append(self, part, t_s: np.ndarray) -> None:
        """Add one chunk: `part` a Recording of k steps, t_s (k,) their times [s]."""
        series = {ob.name: ob.values(part) for ob in self.declared}
        if self.bin_steps is None:
            self.rec.append({**series, "t": t_s})
            return
        from ..ensemble_file import bin_times
        from ..stats import block_means

        for q in self.pending:
            self.pending[q] = np.concatenate([self.pending[q], np.asarray(series[q], float)])
        whole = (self.pending["V"].size // self.bin_steps) * self.bin_steps
        if whole:
            first_bin = self.rec.size
            data = {q: block_means(x[:whole], self.bin_steps) for q, x in self.pending.items()}
            data["t"] = bin_times(self.dt_s, self.dt_s, self.bin_steps,
                                  first_bin + whole // self.bin_steps)[first_bin:]
            self.rec.append(data)
            self.pending = {q: x[whole:] for q, x in self.pending.items()}


class SnapshotWriter:
    """Snapshots (:meth:`Simulation.snapshot`, SI) into a run file's /snapshots/NNNN groups: every
    period_steps steps of the run and at its end (None: at the end only), like any writer of
    :func:`stream_run`; `first` (a snapshot dict) is stored first."""

    def __init__(self, group: h5py.Group, period_steps: int | None, first: dict | None = None):
        self.group, self.period_steps, self.count = group, period_steps, 0
        if first is not None:
            self._store(first)

    def _store(self, snap: dict) -> None:
        from .run_file import write_snapshot

        write_snapshot(self.group.create_group(f"{self.count:04d}"), snap)
        self.count += 1

    def write(self, sim) -> None:
        self._store(sim.snapshot())


def _write_run_header(f: h5py.File, config, seed) -> None:
    """The root attributes of a run file (layout of :mod:`granchaos.formats.run_file`)."""
    from ..config import small_pair_contact_time
    from .run_file import RUN_FORMAT, provenance

    f.attrs["format"] = RUN_FORMAT
    f.attrs["config"] = config.to_json()
    f.attrs["seed"] = str(seed)
    tau = small_pair_contact_time(config.model)
    f.attrs["tau_s"] = tau
    f.attrs["tau_over_dt"] = tau / config.model.dt
    f.attrs.update(provenance())


def _next_chunk(done: int, n: int, chunk_steps: int, writers) -> int:
    """Steps of the next call: at most chunk_steps, ending on the next step any writer is due."""
    k = min(chunk_steps, n - done)
    for w in writers:
        if w.period_steps is not None:
            k = min(k, w.period_steps - done % w.period_steps)
    return k


def _call_due_writers(writers, sim, part, done: int, n: int) -> None:
    """Write with every writer whose period divides `done`, and with all of them at the end."""
    for w in writers:
        if (w.period_steps is not None and done % w.period_steps == 0) or done == n:
            if hasattr(w, "observe"):  # per-frame lambda [1/s], V [m/s]
                w.observe(part.lam[-1], part.V[-1])
            w.write(sim)


def stream_run(sim, out, duration_s: float, *, seed, bin_steps: int | None = None,
               snapshot_every_s: float | None = None, progress: bool = False,
               chunk_steps: int = CHUNK_STEPS, first_snapshot: dict | None = None,
               writers=()) -> dict:
    """Advance the (settled, perturbed) Simulation `sim` by duration_s seconds with the drum
    turning, streaming its record to the run file `out` (per step, or bin averages of bin_steps
    steps; a trailing partial bin is dropped), snapshots every snapshot_every_s [s] (and at the
    end; `first_snapshot` is stored first), and the final state.  writers: objects with
    ``period_steps`` and ``write(sim)`` (as for :meth:`Simulation.run`), called every
    period_steps steps of this run and at its end, after the snapshots.  Returns {"steps",
    "samples", "V_end" [m/s], "lambda_mean" [1/s]}."""
    from tqdm.auto import tqdm

    from .run_file import atomic_path, write_state

    out = Path(out)
    config, u = sim.config, sim.model.units
    n = sim.steps_for(duration_s)
    every = None if not snapshot_every_s else max(1, sim.steps_for(snapshot_every_s))
    tmp = atomic_path(out)
    done, lam_sum, lam_n, v_end = 0, 0.0, 0, float("nan")
    try:
        with h5py.File(tmp, "w") as f:
            _write_run_header(f, config, seed)
            record = RecordStream(f.create_group("record"), config, bin_steps)
            snapshots = SnapshotWriter(f.create_group("snapshots"), every, first_snapshot)
            all_writers = [snapshots, *writers]
            with tqdm(total=n, desc="rotate", unit="step", disable=not progress, leave=False) as bar:
                while done < n:
                    k = _next_chunk(done, n, chunk_steps, all_writers)
                    part = sim.run(steps=k, rotating=True)
                    record.append(part, u.to_si((done + np.arange(1, k + 1)) * sim.model.dt, "time"))
                    finite = np.isfinite(part.lam)
                    lam_sum += float(part.lam[finite].sum())
                    lam_n += int(finite.sum())
                    v_end = float(part.V[-1])
                    done += k
                    _call_due_writers(all_writers, sim, part, done, n)
                    bar.update(k)
            if n == 0 and every is None:    # a run of no steps still stores its one snapshot
                snapshots.write(sim)
            write_state(f.create_group("state"), sim.state, config.to_json())
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return {"steps": n, "samples": record.size, "V_end": v_end,
            "lambda_mean": lam_sum / lam_n if lam_n else float("nan")}
