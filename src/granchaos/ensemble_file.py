"""The ensemble file format ``granchaos-ensemble/1`` (docs/ensemble-format.md): one owner.

An ensemble file holds, per record (``onset/``, ``decay/``), the statistics over runs of each
per-step observable -- either at every time step (a *per-step* file) or of each run's *bin
averages* over bins of ``steps_per_bin`` consecutive steps (a *binned* file) -- plus every run's
block averages (``blocks/``, for bootstrap errors over runs) and the Fig. 2 snapshots of its
lowest run.  Statistics are count, mean and Chan's M2 per sample (float64), so files of disjoint
runs merge exactly (:func:`granchaos.stats.RunningStats.merge`).

This module owns everything about that layout:

* the declared observables (:data:`OBSERVABLES`) and what a run contributes to a record
  (:func:`run_series`: its per-step series, or its bin averages);
* the in-memory form of a record (:class:`RecordPart`) and of a whole file (:class:`Accumulated`);
* writing: :func:`checkpoint` (atomic: temporary sibling + ``os.replace``);
* reading back for ``--resume``: :func:`load`.

The analysis-side reader with its checks of names, shapes and units is
:func:`granchaos.report.read_ensemble`; merging, binning and verifying live in
:mod:`granchaos.ensemble_tools`.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from .errors import GranchaosError
from .stats import RunningStats, block_means

FORMAT = "granchaos-ensemble/1"
"""Root attribute ``format`` of an ensemble file (per-step and binned files alike)."""

RECORDS_OF_KIND = {"onset": ("onset",), "decay": ("decay",), "pair": ("onset", "decay")}
"""The records (HDF5 groups) each protocol kind produces."""


@dataclass(frozen=True)
class Observable:
    """A per-step observable of a run: the :class:`granchaos.simulation.Recording` attribute it
    comes from, the unit of its values and of its variance (SI)."""

    attr: str
    unit: str
    var_unit: str


OBSERVABLES: dict[str, Observable] = {
    "lambda": Observable("lam", "1/s", "1/s^2"),
    "V": Observable("V", "m/s", "m^2/s^2"),
    "rattlers": Observable("rattlers", "1", "1"),
    "max_overlap": Observable("max_overlap", "1", "1"),
    "contacts": Observable("contacts", "1", "1"),
}
"""Every per-step observable an ensemble can keep, by dataset name (``<name>_mean`` ...)."""

STEP_OBSERVABLES = ("lambda", "V", "rattlers")
"""Observables of a per-step file (each costs 3 x 8 bytes per step: ~24 MB per pair record)."""

BIN_OBSERVABLES = tuple(OBSERVABLES)
"""Observables of a binned file (all of them: a few kB per record each)."""

MISSING_ALLOWED = ("lambda",)
"""Observables whose samples may be non-finite (missing data, with a count of their own:
``lambda_count``); every other observable counts the runs merged (``count``)."""

BLOCK_QUANTITIES = ("lambda", "V")
"""Quantities whose per-run block averages are stored (``blocks/lambda``, ``blocks/V``)."""

ATTRIBUTE_UNITS = {"dt": "s", "t0": "s", "stop_time": "s", "bin_width": "s", "bin_origin": "s",
                   "bin_edges": "s", "model_dt": "s"}
"""Units of the numeric attributes of a record group (stored as JSON in ``attribute_units``)."""

_INDEX_CHUNK = 4096
_BLOCK_CHUNK_ROWS = 256
_LIBVER = ("v108", "latest")  # dense attribute storage: runs_done may exceed 64 KiB
# Files are created with a persistent free-space manager, so that the space of the attributes and
# snapshots rewritten at every checkpoint is reused (otherwise each checkpoint would leak the old
# runs_done, ~0.5 MB at 70,000 runs).
BIN_TOLERANCE = 1e-6
"""A bin width must be a whole number of time steps to this relative tolerance."""


# ------------------------------------------------------------------------------ sampling

def steps_per_bin(bin_s: float, dt: float) -> int:
    """Time steps in a bin of `bin_s` seconds at step `dt` [s]; GranchaosError unless bin_s is a
    positive whole multiple of dt (to BIN_TOLERANCE)."""
    if not (isinstance(bin_s, (int, float)) and math.isfinite(bin_s) and bin_s > 0):
        raise GranchaosError(f"--bin {bin_s!r} must be a positive number of seconds")
    steps = int(round(bin_s / dt))
    if steps < 1 or abs(steps * dt - bin_s) > BIN_TOLERANCE * bin_s:
        raise GranchaosError(f"--bin {bin_s:g} s is not a whole number of time steps of "
                             f"model.dt = {dt:g} s (e.g. {max(steps, 1) * dt:g} s)")
    return steps


def record_times(rec, dt: float) -> np.ndarray:
    """The stored time axis of a per-step record: t0 + dt * arange(K) [s] with t0 = rec.t[0]
    (the end of its first step); equal to rec.t up to rounding."""
    k = rec.t.size
    t0 = float(rec.t[0]) if k else 0.0
    return t0 + float(dt) * np.arange(k)


def bin_times(t0: float, dt: float, steps: int, n_bins: int) -> np.ndarray:
    """Time [s] of each bin: the mean of the times of its steps, t0 + dt (steps k + (steps-1)/2)."""
    return t0 + dt * (steps * np.arange(n_bins) + 0.5 * (steps - 1))


def bin_edges(t0: float, dt: float, steps: int, n_bins: int) -> np.ndarray:
    """Edges [s] of the bins: bin k holds the steps ending in (edge_k, edge_k+1], i.e. the
    samples at t0 + dt * j for j in [k steps, (k+1) steps); edge_0 = t0 - dt."""
    return (t0 - dt) + dt * steps * np.arange(n_bins + 1)


def run_series(rec, names, bin_steps: int | None) -> dict[str, np.ndarray]:
    """What one run contributes to a record, float64 per observable in `names`: its per-step
    series (bin_steps None), or its bin averages -- the mean of its finite samples in each bin of
    bin_steps consecutive steps (NaN if none; a trailing partial bin is dropped)."""
    out = {}
    for q in names:
        x = np.asarray(getattr(rec, OBSERVABLES[q].attr), np.float64)
        out[q] = x if bin_steps is None else block_means(x, bin_steps)
    return out


# ------------------------------------------------------------------------ in-memory records

@dataclass
class RecordPart:
    """What a set of runs contributes to one record: per sample (time step, or bin) the
    statistics of each observable, and the block averages of each run (rows in the order of
    `block_run_index`).

    t: sample times [s] (step times, or bin times :func:`bin_times`); dt: their spacing [s]
    (model.dt, or the bin width); stop_time: drum stop of a decay record [s] or None;
    bin_steps: steps per bin (None for a per-step record); model_dt [s]."""

    t: np.ndarray
    dt: float
    stop_time: float | None
    stats: dict[str, RunningStats]
    block_t: np.ndarray
    block_steps: int
    block_run_index: list[int] = field(default_factory=list)
    blocks: dict[str, list[np.ndarray]] = field(default_factory=dict)
    bin_steps: int | None = None
    model_dt: float | None = None

    @classmethod
    def for_record(cls, rec, model_dt: float, block_steps: int, stop_time,
                   bin_steps: int | None = None) -> "RecordPart":
        """An empty part shaped like the per-step record `rec` (a Recording)."""
        t_steps = record_times(rec, model_dt)
        names = STEP_OBSERVABLES if bin_steps is None else BIN_OBSERVABLES
        if bin_steps is None:
            t, dt = t_steps, float(model_dt)
        else:
            n_bins = t_steps.size // bin_steps
            if n_bins < 1:
                raise GranchaosError(f"--bin {bin_steps * model_dt:g} s is longer than the record "
                                     f"({t_steps.size * model_dt:g} s)")
            t0 = float(t_steps[0]) if t_steps.size else float(model_dt)
            t, dt = bin_times(t0, model_dt, bin_steps, n_bins), bin_steps * float(model_dt)
        return cls(t=t, dt=dt, stop_time=stop_time,
                   stats={q: RunningStats.empty(t.size) for q in names},
                   block_t=block_means(t_steps, block_steps), block_steps=block_steps,
                   blocks={q: [] for q in BLOCK_QUANTITIES}, bin_steps=bin_steps,
                   model_dt=float(model_dt))

    @property
    def binned(self) -> bool:
        return self.bin_steps is not None

    def add_run(self, index: int, rec) -> None:
        """Fold one run's record (a Recording) in: its series or bin averages, and its blocks."""
        series = run_series(rec, self.stats, self.bin_steps)
        for q, x in series.items():
            if x.shape != self.stats[q].count.shape:
                raise GranchaosError(f"run {index}: record has {x.size} samples of {q}, expected "
                                     f"{self.stats[q].count.size}")
        for q, x in series.items():
            self.stats[q].add(x)
        self.block_run_index.append(int(index))
        for q in BLOCK_QUANTITIES:
            self.blocks[q].append(block_means(getattr(rec, OBSERVABLES[q].attr), self.block_steps))

    def compatible(self, other: "RecordPart") -> str | None:
        """None if `other` can be merged into this part, else what differs."""
        if other.t.shape != self.t.shape or other.block_t.shape != self.block_t.shape:
            return f"{other.t.size} samples / {other.block_t.size} blocks vs {self.t.size} / {self.block_t.size}"
        if other.bin_steps != self.bin_steps:
            return f"steps per bin {other.bin_steps} vs {self.bin_steps}"
        if set(other.stats) != set(self.stats):
            return f"observables {sorted(other.stats)} vs {sorted(self.stats)}"
        return None

    def merge(self, other: "RecordPart") -> None:
        why = self.compatible(other)
        if why is not None:
            raise GranchaosError(f"records differ ({why}): runs of one ensemble must share one "
                                 "config and one --bin")
        for q, s in self.stats.items():
            s.merge(other.stats[q])
        self.block_run_index += other.block_run_index
        for q in BLOCK_QUANTITIES:
            self.blocks[q] += other.blocks[q]


@dataclass
class Meta:
    """What identifies an ensemble file: kind, resolved config, ensemble seed, the requested runs
    first .. first + runs - 1, the bin width (None = per step) and the command that asked."""

    kind: str
    config: object  # granchaos.config.Config
    seed: int
    runs: int
    first: int = 0
    bin_s: float | None = None
    command: str = ""

    @property
    def requested(self) -> range:
        return range(self.first, self.first + self.runs)

    @property
    def bin_steps(self) -> int | None:
        return None if self.bin_s is None else steps_per_bin(self.bin_s, self.config.model.dt)


@dataclass
class Accumulated:
    """Everything merged so far: statistics (all runs), blocks not yet written, bookkeeping."""

    records: dict[str, RecordPart] = field(default_factory=dict)
    runs_done: list[int] = field(default_factory=list)
    unwritten: int = 0  # runs merged since the last checkpoint
    failed: dict[int, str] = field(default_factory=dict)
    snapshot_index: int | None = None
    snapshots: dict[str, dict] = field(default_factory=dict)
    snapshots_dirty: bool = False

    def check(self, res) -> None:
        """Raise (before anything is changed) if the batch result `res` cannot be merged."""
        for name, part in res.records.items():
            mine = self.records.get(name)
            why = None if mine is None else mine.compatible(part)
            if why is not None:
                raise GranchaosError(f"{name} record of runs {res.indices[0]}..{res.indices[-1]} "
                                     f"does not match the ensemble ({why})")
        twice = set(res.indices) & set(self.runs_done)
        if twice:
            raise GranchaosError(f"runs {sorted(twice)} were merged already")

    def merge(self, res) -> None:
        """Fold a batch result (records, indices, failed, snapshot_index, snapshots) in."""
        self.check(res)
        for name, part in res.records.items():
            mine = self.records.get(name)
            if mine is None:
                self.records[name] = part
            else:
                mine.merge(part)
        self.runs_done += res.indices
        self.unwritten += len(res.indices) + len(res.failed)
        self.failed.update(res.failed)
        if res.snapshot_index is not None and (self.snapshot_index is None
                                               or res.snapshot_index < self.snapshot_index):
            self.snapshot_index, self.snapshots = res.snapshot_index, res.snapshots
            self.snapshots_dirty = True


# ------------------------------------------------------------------------------- writing

def seed_attr(seed: int):
    """The ensemble seed as stored: int64 when it fits, else its decimal string."""
    return seed if seed <= np.iinfo(np.int64).max else str(seed)


def fixed(text: str) -> np.bytes_:
    """A fixed-length UTF-8 string attribute value (every new variable-length string written
    into an existing file costs a fresh 4 KiB global-heap collection that is never reused)."""
    return np.bytes_(text.encode("utf-8"))


def count_name(q: str) -> str:
    """The dataset counting the samples of observable q: ``lambda_count`` or ``count``."""
    return f"{q}_count" if q in MISSING_ALLOWED else "count"


def _write_record(g: h5py.Group, part: RecordPart) -> None:
    g.attrs["dt"] = part.dt
    g.attrs["t0"] = float(part.t[0])
    g.attrs["model_dt"] = float(part.model_dt if part.model_dt is not None else part.dt)
    if part.stop_time is not None:
        g.attrs["stop_time"] = float(part.stop_time)
    if part.binned:
        g.attrs["sampling"] = "bin"
        g.attrs["bin_width"] = part.dt
        g.attrs["steps_per_bin"] = int(part.bin_steps)
        edges = bin_edges(float(part.t[0]) - 0.5 * (part.bin_steps - 1) * part.model_dt,
                          part.model_dt, part.bin_steps, part.t.size)
        g.attrs["bin_origin"] = float(edges[0])
        g.attrs["bin_edges"] = edges
        g.attrs["bin_time"] = "mean of the times of the bin's steps"
    else:
        g.attrs["sampling"] = "step"
    g.attrs["observables"] = json.dumps(list(part.stats))
    g.attrs["attribute_units"] = json.dumps(ATTRIBUTE_UNITS)
    g.create_dataset("t", data=part.t).attrs["units"] = "s"
    for q in part.stats:
        ob = OBSERVABLES[q]
        g.create_dataset(f"{q}_mean", shape=part.t.shape, dtype="f8").attrs["units"] = ob.unit
        g.create_dataset(f"{q}_var", shape=part.t.shape, dtype="f8").attrs["units"] = ob.var_unit
        # Chan's M2 itself, so that --resume and merges continue the sums exactly.
        g.create_dataset(f"{q}_m2", shape=part.t.shape, dtype="f8").attrs["units"] = ob.var_unit
    g.create_dataset("lambda_count", shape=part.t.shape, dtype="i8").attrs["units"] = "1"
    g.create_dataset("count", shape=part.t.shape, dtype="i8").attrs["units"] = "1"
    b = g.create_group("blocks")
    b.attrs["steps_per_block"] = int(part.block_steps)
    b.create_dataset("t", data=part.block_t).attrs["units"] = "s"
    nb = part.block_t.size
    b.create_dataset("run_index", shape=(0,), maxshape=(None,), dtype="i8",
                     chunks=(_INDEX_CHUNK,)).attrs["units"] = "1"
    for q in BLOCK_QUANTITIES:
        b.create_dataset(q, shape=(0, nb), maxshape=(None, nb), dtype="f8",
                         chunks=(_BLOCK_CHUNK_ROWS, max(nb, 1)), compression="gzip",
                         compression_opts=4, shuffle=True).attrs["units"] = OBSERVABLES[q].unit


def _counts_of(part: RecordPart) -> tuple[np.ndarray, np.ndarray]:
    """(lambda_count, count) of a part; GranchaosError if an observable that cannot be missing
    has a count of its own (a non-finite V would be a blow-up, reported before this)."""
    count = part.stats["V"].count
    for q, s in part.stats.items():
        if q not in MISSING_ALLOWED and not np.array_equal(s.count, count):
            raise GranchaosError(f"observable {q} has non-finite samples; cannot store it")
    return part.stats["lambda"].count, count


def _update_record(g: h5py.Group, part: RecordPart) -> None:
    """Overwrite the statistics (same shapes) and append the blocks not yet written."""
    lambda_count, count = _counts_of(part)
    for q, s in part.stats.items():
        g[f"{q}_mean"][...] = s.mean_or_nan()
        g[f"{q}_var"][...] = s.variance(ddof=0)
        g[f"{q}_m2"][...] = s.m2
    g["lambda_count"][...] = lambda_count
    g["count"][...] = count
    if part.block_run_index:
        b = g["blocks"]
        n0, n1 = b["run_index"].shape[0], len(part.block_run_index)
        b["run_index"].resize((n0 + n1,))
        b["run_index"][n0:] = np.asarray(part.block_run_index, np.int64)
        for q in BLOCK_QUANTITIES:
            b[q].resize((n0 + n1, b[q].shape[1]))
            b[q][n0:] = np.stack(part.blocks[q])


def write_snapshots(f: h5py.File, index: int, snaps: dict[str, dict]) -> None:
    """(Re)write snapshots/ from run `index`'s snapshot dicts (SI; ``record_time`` [s])."""
    if "snapshots" in f:
        del f["snapshots"]
    g = f.create_group("snapshots")
    g.attrs["run_index"] = int(index)
    units = {"positions": "m", "velocities": "m/s", "diameters": "m", "is_wall": "1"}
    for name, snap in snaps.items():
        s = g.create_group(name)
        for key, unit in units.items():
            s.create_dataset(key, data=snap[key]).attrs["units"] = unit
        s.attrs["time"] = float(snap["record_time"])
        s.attrs["time_units"] = "s"
        s.attrs["simulation_time"] = float(snap["time"])
        s.attrs["angle_deg"] = float(snap["angle_deg"])
        s.attrs["run_index"] = int(index)


def fsync(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def tmp_path(out: Path) -> Path:
    """A temporary sibling of `out` (removed by :func:`remove_stale_temps` if its writer died)."""
    return out.with_name(f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def remove_stale_temps(out: Path) -> None:
    """Delete temporary files of `out` left by a process that was killed while writing."""
    for tmp in out.parent.glob(f".{out.name}.tmp-*"):
        try:
            pid = int(tmp.name[len(out.name) + 6:].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except (ValueError, OSError):
            pass


def new_file(path: Path) -> h5py.File:
    """A new, empty ensemble HDF5 file (dense attributes, persistent free-space manager)."""
    return h5py.File(path, "w", libver=_LIBVER, fs_strategy="fsm", fs_persist=True)


def write_identity(f: h5py.File, meta: Meta) -> None:
    """The attributes fixed at creation: format, kind, config, seed, sampling, first run."""
    f.attrs["format"] = FORMAT
    f.attrs["kind"] = meta.kind
    f.attrs["config"] = meta.config.to_json()
    f.attrs["seed"] = seed_attr(meta.seed)
    f.attrs["sampling"] = "step" if meta.bin_s is None else "bin"
    if meta.bin_s is not None:
        f.attrs["bin_width"] = meta.bin_steps * float(meta.config.model.dt)
        f.attrs["steps_per_bin"] = int(meta.bin_steps)
    f.attrs["first_run"] = int(meta.first)


def write_bookkeeping(f: h5py.File, prov: dict, runs_done, n_requested: int, failed: dict,
                      history: list, command: str = "") -> None:
    """The attributes rewritten at every checkpoint (fixed-length strings, see :func:`fixed`)."""
    f.attrs["package_version"] = fixed(prov["package_version"])
    f.attrs["git_commit"] = fixed(prov["git_commit"])
    f.attrs["created"] = fixed(prov["created"])  # time of the last write
    f.attrs["runs_done"] = np.sort(np.asarray(list(runs_done), np.int64))
    f.attrs["n_runs_requested"] = int(n_requested)
    f.attrs["runs_failed"] = fixed(json.dumps({str(k): v for k, v in sorted(failed.items())}))
    f.attrs["sessions"] = fixed(json.dumps(history))
    if command:
        f.attrs["command"] = fixed(command)


def checkpoint(out: Path, meta: Meta, acc: Accumulated, exists: bool, history: list[dict],
               prov: dict) -> None:
    """Write everything merged so far into `out` atomically: build the new version in a temporary
    sibling (a copy of the current file updated in place, or a fresh file) and os.replace it."""
    tmp = tmp_path(out)
    try:
        if exists:
            shutil.copyfile(out, tmp)
        with (h5py.File(tmp, "r+", libver=_LIBVER) if exists else new_file(tmp)) as f:
            if not exists:
                write_identity(f, meta)
            n_requested = len(set(meta.requested) | set(acc.runs_done) | set(acc.failed))
            write_bookkeeping(f, prov, acc.runs_done, n_requested, acc.failed, history,
                              meta.command)
            for name, part in acc.records.items():
                if name not in f:
                    _write_record(f.create_group(name), part)
                _update_record(f[name], part)
            if acc.snapshots_dirty:
                write_snapshots(f, acc.snapshot_index, acc.snapshots)
        fsync(tmp)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    for part in acc.records.values():  # the blocks are in the file now
        part.block_run_index = []
        part.blocks = {q: [] for q in BLOCK_QUANTITIES}
    acc.unwritten = 0
    acc.snapshots_dirty = False


# ------------------------------------------------------------------------------- reading back

def as_str(value) -> str | None:
    if value is None:
        return None
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return as_str(value[()])
    return str(value)


def file_sampling(f: h5py.File) -> tuple[str, int | None]:
    """("step", None) or ("bin", steps per bin) of an open ensemble file (absent = per step)."""
    sampling = as_str(f.attrs.get("sampling")) or "step"
    if sampling == "bin":
        return sampling, int(f.attrs["steps_per_bin"])
    return "step", None


def read_record_part(g: h5py.Group) -> RecordPart:
    """A record group back as a RecordPart with its full statistics and no unwritten blocks."""
    t = g["t"][()]
    names = [q for q in OBSERVABLES if f"{q}_m2" in g]
    stats = {}
    for q in names:
        count = g[count_name(q)][()].astype(np.int64)
        mean = np.where(count > 0, g[f"{q}_mean"][()], 0.0)
        stats[q] = RunningStats(count, mean, g[f"{q}_m2"][()])
    bin_steps = int(g.attrs["steps_per_bin"]) if as_str(g.attrs.get("sampling")) == "bin" else None
    dt = float(g.attrs["dt"])
    return RecordPart(
        t=t, dt=dt, stop_time=float(g.attrs["stop_time"]) if "stop_time" in g.attrs else None,
        stats=stats, block_t=g["blocks"]["t"][()],
        block_steps=int(g["blocks"].attrs.get("steps_per_block", 0)),
        blocks={q: [] for q in BLOCK_QUANTITIES}, bin_steps=bin_steps,
        model_dt=float(g.attrs.get("model_dt", dt)))


def config_diff(a: dict, b: dict) -> str:
    """The first differing fields of two config dicts, as 'section.key = A in the file, B now'."""
    out = []
    for section in sorted(set(a) | set(b)):
        sa, sb = a.get(section, {}), b.get(section, {})
        for key in sorted(set(sa) | set(sb)):
            if sa.get(key) != sb.get(key):
                out.append(f"{section}.{key} = {sa.get(key)!r} in the file, {sb.get(key)!r} now")
    return "; ".join(out[:3]) + ("; ..." if len(out) > 3 else "") if out else "canonical JSON differs"


def _sampling_text(bin_steps: int | None, dt: float) -> str:
    return "per-step statistics" if bin_steps is None else f"bins of {bin_steps * dt:g} s"


def load(out: Path, meta: Meta) -> tuple[Accumulated, list[dict]]:
    """Read an ensemble file back for --resume; refuse one of another kind, config, seed, first
    run or sampling."""
    try:
        f = h5py.File(out, "r")
    except OSError as exc:
        raise GranchaosError(f"cannot open {out} to resume: {' '.join(str(exc).split())}") from None
    with f:
        if as_str(f.attrs.get("format")) != FORMAT:
            raise GranchaosError(f"{out} is not a granchaos ensemble file; cannot resume it")
        kind = as_str(f.attrs["kind"])
        seed = int(as_str(f.attrs["seed"]) if isinstance(f.attrs["seed"], (str, bytes)) else f.attrs["seed"])
        config = as_str(f.attrs["config"])
        if kind != meta.kind:
            raise GranchaosError(f"cannot resume {out}: it holds a {kind} ensemble, not {meta.kind}")
        if seed != meta.seed:
            raise GranchaosError(f"cannot resume {out}: it was made with --seed {seed}, not {meta.seed}")
        if config != meta.config.to_json():
            diff = config_diff(json.loads(config), meta.config.to_dict())
            raise GranchaosError(f"cannot resume {out}: its config differs ({diff})")
        first = int(f.attrs.get("first_run", 0))
        if first != meta.first:
            raise GranchaosError(f"cannot resume {out}: it was made with --first {first}, "
                                 f"not {meta.first}")
        _, steps = file_sampling(f)
        if steps != meta.bin_steps:
            dt = meta.config.model.dt
            raise GranchaosError(f"cannot resume {out}: it holds {_sampling_text(steps, dt)}, "
                                 f"not {_sampling_text(meta.bin_steps, dt)} (--bin)")
        acc = Accumulated()
        done = f.attrs["runs_done"] if "runs_done" in f.attrs else f["runs_done"][()]
        acc.runs_done = [int(i) for i in np.atleast_1d(done)]
        if len(set(acc.runs_done)) != len(acc.runs_done):
            raise GranchaosError(f"{out} lists a run twice in runs_done; the file is inconsistent")
        acc.failed = {int(k): v for k, v in
                      json.loads(as_str(f.attrs.get("runs_failed", "{}"))).items()}
        history = json.loads(as_str(f.attrs.get("sessions", "[]")))
        for name in RECORDS_OF_KIND[kind]:
            if name not in f:
                continue
            acc.records[name] = read_record_part(f[name])
            n_blocks = f[name]["blocks"]["run_index"].shape[0]
            if n_blocks != len(acc.runs_done):
                raise GranchaosError(f"{out}: {name}/blocks holds {n_blocks} runs but runs_done "
                                     f"{len(acc.runs_done)}; the file is inconsistent")
        if "snapshots" in f:
            acc.snapshot_index = int(f["snapshots"].attrs["run_index"])
    return acc, history
