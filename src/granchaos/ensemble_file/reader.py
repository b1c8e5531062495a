"""Reading ensemble files for the analysis: :func:`read_ensemble` checks every name, shape and
unit and returns an :class:`EnsembleFile` of :class:`Record` and :class:`Snapshot` objects (SI);
:func:`describe_file` and :func:`session_cost` summarise a file without reading its statistics.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ..analysis import AnalysisError
from ..integrity import damaged, open_hdf5, read_dataset
from ..observables import is_spectrum, run_observables
from ..protocols import get_protocol
from .schema import (BLOCK_QUANTITIES, FORMAT, OBSERVABLES, OPTIONAL_BLOCK_QUANTITIES,
                     RECORDS_OF_KIND, UNAVAILABLE_ATTR, _one_line, as_str, block_rows,
                     canonical_config, count_name, decoded_attrs, file_records, file_sampling,
                     held_observables)


RECORD_UNITS = {"t": "s", "lambda_mean": "1/s", "lambda_var": "1/s^2", "lambda_count": "1",
                "V_mean": "m/s", "V_var": "m^2/s^2", "rattlers_mean": "1", "rattlers_var": "1",
                "count": "1"}

OPTIONAL_RECORD_DATASETS = ("rattlers_mean", "rattlers_var")

BLOCK_UNITS = {"t": "s", **{q: OBSERVABLES[q].unit for q in BLOCK_QUANTITIES
                             if q not in OPTIONAL_BLOCK_QUANTITIES}, "run_index": "1"}
"""Units of the datasets every ``blocks`` group holds (block centres, the block quantities every
file has, run indices)."""

def _extra() -> tuple[str, ...]:
    """The observables a Record carries in ``extra``: those declared after the first files
    (registered ones included)."""
    return tuple(ob.name for ob in run_observables() if ob.added)

SNAPSHOT_UNITS = {"positions": "m", "velocities": "m/s", "diameters": "m", "is_wall": "1"}

_UNIT_ALIASES = {"1/s": {"s^-1", "s-1", "hz"}, "1/s^2": {"s^-2", "s-2"}, "1": {"", "dimensionless"},
                 "m/s": {"ms^-1", "m*s^-1"}, "m^2/s^2": {"m2/s2", "m^2s^-2"}}


class EnsembleFileError(AnalysisError):
    """A file that is not a readable granchaos ensemble file; the message names file and problem."""


@dataclass(frozen=True)
class Record:
    """One protocol branch of an ensemble file (group onset/ or decay/), SI units.

    Per-step series, all (K,): t [s] record time; lambda_mean [1/s], lambda_var [1/s^2]
    (population variance over runs), lambda_count (runs with finite lambda); V_mean [m/s],
    V_var [m^2/s^2]; rattlers_mean, rattlers_var [1] (None if absent); count (runs merged).
    Blocks: block_t (B,) [s] centres, block_run_index (R,), and ``blocks``: {quantity: (R, B)
    float64 per-run block averages in the unit of :data:`OBSERVABLES` [quantity]}, row r the
    run block_run_index[r] -- every one of :data:`BLOCK_QUANTITIES` (``lambda`` [1/s], ``V``,
    ``V_drum`` [m/s]; an optional one the file lacks as NaN rows, :func:`block_rows`), plus any
    other declared observable the file stores blocks of (e.g. ``lambda_all`` written by hand).
    ``block_lambda`` and ``block_V`` are blocks["lambda"] and blocks["V"].  dt [s] sampling
    interval, t0 [s] attribute, stop_time [s] of the drum stop (decay) or None (onset).
    """

    name: str
    dt: float
    t0: float
    stop_time: float | None
    t: np.ndarray
    lambda_mean: np.ndarray
    lambda_var: np.ndarray
    lambda_count: np.ndarray
    V_mean: np.ndarray
    V_var: np.ndarray
    count: np.ndarray
    rattlers_mean: np.ndarray | None
    rattlers_var: np.ndarray | None
    block_t: np.ndarray
    blocks: dict[str, np.ndarray]
    block_run_index: np.ndarray
    sampling: str = "step"
    bin_width: float | None = None
    unavailable: tuple = ()
    extra: dict = field(default_factory=dict)
    """Observables beyond the paper's when the file holds them:
    name -> {"mean", "var", "count"} arrays (K,) in the units of granchaos.observables (PR [1],
    lambda_all and lambda_si [1/s], V_drum [m/s])."""

    @property
    def block_lambda(self) -> np.ndarray:
        """(R, B) per-run block averages of lambda [1/s] (blocks["lambda"])."""
        return self.blocks["lambda"]

    @property
    def block_V(self) -> np.ndarray:
        """(R, B) per-run block averages of V [m/s] (blocks["V"])."""
        return self.blocks["V"]

    @property
    def n_runs(self) -> int:
        """Largest number of runs merged at any step."""
        return int(self.count.max(initial=0))

    @property
    def duration(self) -> float:
        """Length K*dt of the record [s]."""
        return float(self.t.size * self.dt)


@dataclass(frozen=True)
class Snapshot:
    """One configuration (group snapshots/<name>/): positions (M, 2) [m], velocities (M, 2) [m/s],
    diameters (M,) [m], is_wall (M,) bool, time [s] in its record, run_index."""

    name: str
    positions: np.ndarray
    velocities: np.ndarray
    diameters: np.ndarray
    is_wall: np.ndarray
    time: float
    run_index: int

    def as_dict(self) -> dict:
        return {"positions": self.positions, "velocities": self.velocities,
                "diameters": self.diameters, "is_wall": self.is_wall}


@dataclass(frozen=True)
class EnsembleFile:
    """Contents of an ensemble file: root attributes, records by name, snapshots by name."""

    path: Path
    format: str
    kind: str
    config: str
    seed: int
    runs_done: np.ndarray
    n_runs_requested: int
    package_version: str
    git_commit: str
    created: str
    records: dict[str, Record] = field(default_factory=dict)
    snapshots: dict[str, Snapshot] = field(default_factory=dict)

    @property
    def config_dict(self) -> dict:
        """The resolved configuration parsed from its canonical JSON."""
        return json.loads(self.config)


def _unit_ok(found: str, expected: str) -> bool:
    norm = found.replace(" ", "").lower()
    return norm == expected.lower() or norm in _UNIT_ALIASES.get(expected, ())


def open_ensemble(path) -> h5py.File:
    """The HDF5 file `path` open for reading (:func:`granchaos.integrity.open_hdf5`), or a
    one-line EnsembleFileError naming it: missing, not a file, not HDF5, cannot be opened.  Its
    content (format, names) is checked by the reader functions, not here."""
    return open_hdf5(path, expected=f"a {FORMAT} ensemble file", error=EnsembleFileError)


class _Reader:
    def __init__(self, path: Path, h5):
        self.path, self.h5 = path, h5

    def fail(self, message):
        raise EnsembleFileError(f"{self.path}: {_one_line(message)}")

    def format(self) -> str:
        """The root attribute format, which must be FORMAT."""
        fmt = as_str(self.h5.attrs.get("format"))
        if fmt != FORMAT:
            self.fail(f"not a granchaos ensemble file (root attribute format = {fmt!r}, expected {FORMAT!r})")
        return fmt

    def identity(self) -> dict:
        """The identity attributes of the open file (see :func:`read_identity`), checked."""
        h5 = self.h5
        self.format()
        sampling = as_str(h5.attrs.get("sampling")) or "step"
        return {"kind": as_str(self.attr(h5, "kind")), "seed": self.integer(h5, "seed"),
                "config": canonical_config(self.attr(h5, "config")),
                "first_run": self.integer(h5, "first_run", required=False) or 0,
                "steps_per_bin": self.integer(h5, "steps_per_bin") if sampling == "bin" else None}

    def attr(self, obj, name, required=True):
        if name not in obj.attrs:
            if required:
                self.fail(f"attribute '{name}' of {obj.name} is missing (see docs/ensemble-format.md)")
            return None
        return obj.attrs[name]

    def number(self, obj, name, required=True) -> float | None:
        value = self.attr(obj, name, required)
        if value is None:
            return None
        try:
            value = float(np.asarray(value).reshape(()))
        except (TypeError, ValueError):
            self.fail(f"attribute '{name}' of {obj.name} must be a number, got {value!r}")
        if not math.isfinite(value):
            self.fail(f"attribute '{name}' of {obj.name} must be finite, got {value}")
        return value

    def integer(self, obj, name, required=True) -> int | None:
        value = self.attr(obj, name, required)
        if value is None:
            return None
        try:  # an int attribute, or a decimal string for seeds beyond int64
            text = as_str(value) if isinstance(value, (str, bytes)) else None
            out = int(text) if text is not None else int(np.asarray(value).reshape(()))
            if text is None and out != np.asarray(value).reshape(()):
                raise ValueError
        except (TypeError, ValueError):
            self.fail(f"attribute '{name}' of {obj.name} must be an integer, got {value!r}")
        return out

    def dataset(self, group, name, unit, required=True):
        where = f"{group.name.rstrip('/')}/{name}"
        if name not in group:
            if required:
                self.fail(f"dataset {where} is missing (see docs/ensemble-format.md)")
            return None
        obj = group[name]
        if not isinstance(obj, h5py.Dataset):
            self.fail(f"{where} must be a dataset, found a group")
        found = as_str(obj.attrs.get("units"))
        if found is None:
            self.fail(f"dataset {where} has no 'units' attribute (expected '{unit}')")
        if not _unit_ok(found, unit):
            self.fail(f"dataset {where} has units '{found}', expected '{unit}'")
        try:
            data = obj[()]
        except OSError as exc:
            self.fail(str(damaged(self.path, where, exc)).split(": ", 1)[1])
        if not isinstance(data, np.ndarray) or data.dtype.kind not in "biuf":
            self.fail(f"dataset {where} must hold numbers, got {getattr(data, 'dtype', type(data))}")
        return data

    def observable_dataset(self, group, q: str):
        """Dataset `q` of `group`, checked, in the unit of observable q."""
        return self.dataset(group, q, OBSERVABLES[q].unit)

    def record(self, name: str, stops: bool = False) -> Record:
        """Record `name`, checked; `stops`: the walls stop inside it, so it must carry the
        attribute stop_time [s]."""
        group = self.h5[name]
        if not isinstance(group, h5py.Group):
            self.fail(f"/{name} must be a group")
        dt = self.number(group, "dt")
        if not dt > 0:
            self.fail(f"attribute 'dt' of /{name} must be positive, got {dt}")
        t0 = self.number(group, "t0")
        stop_time = self.number(group, "stop_time") if stops else None
        data = {key: self.dataset(group, key, unit, key not in OPTIONAL_RECORD_DATASETS)
                for key, unit in RECORD_UNITS.items()}
        t = np.asarray(data["t"], dtype=float)
        least = 1 if as_str(group.attrs.get("sampling")) == "bin" else 2  # one bin: a record mean
        if t.ndim != 1 or t.size < least:
            self.fail(f"/{name}/t must be a 1-D array of at least {least} times, got shape {t.shape}")
        for key, value in data.items():
            if value is not None and value.shape != t.shape:
                self.fail(f"/{name}/{key} has shape {value.shape}, expected {t.shape} like /{name}/t")
        if not np.all(np.isfinite(t)):
            self.fail(f"/{name}/t holds non-finite times")
        steps = np.diff(t)
        if steps.size and np.max(np.abs(steps - dt)) > 1e-6 * dt + 4 * np.finfo(float).eps * np.max(np.abs(t)):
            self.fail(f"/{name}/t is not uniformly spaced by dt = {dt} s "
                      f"(steps range over [{steps.min():.6g}, {steps.max():.6g}] s)")
        if "blocks" not in group:
            self.fail(f"group /{name}/blocks is missing (see docs/ensemble-format.md)")
        block_t, run_index, block_data = self.blocks(group["blocks"], name)
        counts = {k: np.asarray(data[k]) for k in ("lambda_count", "count")}
        for key, value in counts.items():
            if value.dtype.kind not in "iu" and not np.array_equal(value, np.round(value)):
                self.fail(f"/{name}/{key} must hold integer run counts")
        return Record(
            name=name, dt=dt, t0=t0, stop_time=stop_time, t=t,
            lambda_mean=np.asarray(data["lambda_mean"], dtype=float),
            lambda_var=np.asarray(data["lambda_var"], dtype=float),
            lambda_count=counts["lambda_count"].astype(np.int64),
            V_mean=np.asarray(data["V_mean"], dtype=float),
            V_var=np.asarray(data["V_var"], dtype=float),
            count=counts["count"].astype(np.int64),
            rattlers_mean=None if data["rattlers_mean"] is None else np.asarray(data["rattlers_mean"], float),
            rattlers_var=None if data["rattlers_var"] is None else np.asarray(data["rattlers_var"], float),
            block_t=block_t, blocks=block_data, block_run_index=run_index.astype(np.int64),
            sampling=as_str(group.attrs.get("sampling")) or "step",
            bin_width=(float(group.attrs["bin_width"]) if "bin_width" in group.attrs else None),
            unavailable=tuple(json.loads(as_str(group.attrs.get(UNAVAILABLE_ATTR)) or "[]")),
            extra=self.extra_observables(group, t.shape))

    def blocks(self, group, name: str) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(t (B,) [s], run_index (R,), {quantity: (R, B) float64}) of the blocks group of record
        `name`, checked: every BLOCK_QUANTITIES entry (schema.block_rows: NaN rows for an
        optional one the file lacks), then any other declared observable stored there."""
        block_t = np.asarray(self.dataset(group, "t", BLOCK_UNITS["t"]), dtype=float)
        if block_t.ndim != 1 or block_t.size == 0:
            self.fail(f"/{name}/blocks/t must be a non-empty 1-D array, got shape {block_t.shape}")
        run_index = np.asarray(self.dataset(group, "run_index", BLOCK_UNITS["run_index"]))
        if run_index.ndim != 1:
            self.fail(f"/{name}/blocks/run_index must be 1-D, got shape {run_index.shape}")
        shape = (run_index.size, block_t.size)
        stored = [q for q in group if q not in BLOCK_QUANTITIES and q in OBSERVABLES]
        out = {}
        for q in (*BLOCK_QUANTITIES, *stored):
            rows = np.asarray(block_rows(group, q, read=self.observable_dataset), dtype=float)
            if rows.shape != shape:
                self.fail(f"/{name}/blocks/{q} has shape {rows.shape}, "
                          f"expected (runs, blocks) = {shape}")
            out[q] = rows
        return block_t, run_index, out

    def extra_observables(self, group, shape) -> dict:
        """{name: {"mean", "var", "count"}} of PR, lambda_all, lambda_si, V_drum and the
        spectrum's lambda_1 .. lambda_k where present."""
        out = {}
        extra = _extra()
        for q in (*extra, *held_observables(group)):
            if q in out or q not in extra and not is_spectrum(q):
                continue
            if f"{q}_mean" not in group:
                continue
            ob = OBSERVABLES[q]
            d = {"mean": self.dataset(group, f"{q}_mean", ob.unit),
                 "var": self.dataset(group, f"{q}_var", ob.var_unit),
                 "count": self.dataset(group, count_name(q), "1")}
            for key, value in d.items():
                if value.shape != shape:
                    self.fail(f"/{group.name}/{q}_{key} has shape {value.shape}, expected {shape}")
            out[q] = {k: np.asarray(v, float if k != "count" else np.int64) for k, v in d.items()}
        return out

    def snapshot(self, group, name: str) -> Snapshot:
        d = {key: self.dataset(group, key, unit) for key, unit in SNAPSHOT_UNITS.items()}
        m = d["diameters"].shape
        if len(m) != 1:
            self.fail(f"/snapshots/{name}/diameters must be 1-D, got shape {m}")
        for key, shape in (("positions", m + (2,)), ("velocities", m + (2,)), ("is_wall", m)):
            if d[key].shape != shape:
                self.fail(f"/snapshots/{name}/{key} has shape {d[key].shape}, expected {shape}")
        return Snapshot(name=name, positions=np.asarray(d["positions"], float),
                        velocities=np.asarray(d["velocities"], float),
                        diameters=np.asarray(d["diameters"], float),
                        is_wall=np.asarray(d["is_wall"]).astype(bool),
                        time=self.number(group, "time"), run_index=self.integer(group, "run_index"))


def read_ensemble(path) -> EnsembleFile:
    """Load an ensemble file (docs/ensemble-format.md) into an `EnsembleFile`, SI units.

    Raises EnsembleFileError (one line, naming the file) if the file is missing, is not HDF5,
    is not format "granchaos-ensemble/1", or lacks (or mis-shapes, or mis-labels the units of)
    a dataset the analysis needs.  Absent records (onset/ or decay/) are simply not in `records`;
    a file with neither is an error.
    """
    path = Path(path)
    with open_ensemble(path) as h5:
        r = _Reader(path, h5)
        fmt = r.format()
        kind = as_str(r.attr(h5, "kind"))
        if kind not in RECORDS_OF_KIND:
            r.fail(f"root attribute kind = {kind!r} is not a registered protocol "
                   f"({', '.join(RECORDS_OF_KIND)})")
        config = as_str(r.attr(h5, "config"))
        try:
            if not isinstance(json.loads(config), dict):
                raise ValueError
        except ValueError:
            r.fail("root attribute config is not a JSON object")
        runs_done = r.attr(h5, "runs_done", required=False)
        if runs_done is None and "runs_done" in h5:  # a dataset is accepted too (see the doc)
            runs_done = read_dataset(h5["runs_done"])
        if runs_done is None:
            r.fail("attribute 'runs_done' of / is missing (see docs/ensemble-format.md)")
        runs_done = np.atleast_1d(np.asarray(runs_done))
        if runs_done.ndim != 1 or (runs_done.size and runs_done.dtype.kind not in "iu"):
            r.fail(f"root attribute runs_done must be a 1-D integer array, got {runs_done.dtype} {runs_done.shape}")
        protocol = get_protocol(kind)
        records = {name: r.record(name, protocol.stops(name)) for name in file_records(h5, kind)}
        if not records:
            r.fail(f"holds none of the records of a {kind} ensemble "
                   f"({', '.join(f'{n}/' for n in protocol.record_names)})")
        snapshots = {}
        if "snapshots" in h5:
            for name, group in h5["snapshots"].items():
                if isinstance(group, h5py.Group):
                    snapshots[name] = r.snapshot(group, name)
        return EnsembleFile(
            path=path, format=fmt, kind=kind, config=config, seed=r.integer(h5, "seed"),
            runs_done=runs_done.astype(np.int64), n_runs_requested=r.integer(h5, "n_runs_requested"),
            package_version=as_str(h5.attrs.get("package_version")) or "unknown",
            git_commit=as_str(h5.attrs.get("git_commit")) or "unknown",
            created=as_str(h5.attrs.get("created")) or "unknown",
            records=records, snapshots=snapshots)


def session_cost(path) -> dict:
    """Compute cost from the file's `sessions` attribute: seconds of one core per run and
    core-hours per 100 runs, summed over the sessions that computed runs (merges compute none),
    and the same for the latest of them alone (``latest``: its start time, git commit, runs,
    core_s_per_run; None without one), i.e. what the code of that commit costs."""
    with open_ensemble(path) as f:
        raw = f.attrs.get("sessions")
    out = {"sessions": 0, "runs": 0, "compute_s": 0.0, "core_s_per_run": None,
           "core_hours_per_100_runs": None, "engines": [], "source": "sessions attribute",
           "latest": None}
    if raw is None:
        out["source"] = "no sessions attribute in the file"
        return out
    try:
        sessions = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except ValueError:
        out["source"] = "sessions attribute is not JSON"
        return out
    for s in sessions:
        runs, sec = int(s.get("runs") or 0), float(s.get("compute_s") or 0.0)
        if runs > 0 and sec > 0:
            out["sessions"] += 1
            out["runs"] += runs
            out["compute_s"] += sec
            if s.get("engine") and s["engine"] not in out["engines"]:
                out["engines"].append(s["engine"])
            if out["latest"] is None or str(s.get("started", "")) >= out["latest"]["started"]:
                out["latest"] = {"started": str(s.get("started", "")),
                                 "git_commit": s.get("git_commit"), "runs": runs,
                                 "core_s_per_run": sec / runs,
                                 "core_hours_per_100_runs": 100 * sec / runs / 3600.0}
    if out["runs"]:
        out["core_s_per_run"] = out["compute_s"] / out["runs"]
        out["core_hours_per_100_runs"] = 100 * out["core_s_per_run"] / 3600.0
    return out


def _ranges(indices) -> str:
    """Sorted run indices as compact ranges, e.g. [0, 1, 2, 5, 7, 8] -> "0-2, 5, 7-8"."""
    idx = sorted(int(i) for i in indices)
    parts, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            parts.append(f"{start}" if start == i else f"{start}-{i}")
            start = None
    return ", ".join(parts) if parts else "none"


def read_identity(path) -> dict:
    """What makes the ensemble file `path` a piece of one ensemble, from its root attributes
    alone (cheap for any size): {"kind": protocol name (str), "seed": ensemble seed (int, of any
    size), "config": the canonical JSON of its config (str, :func:`canonical_config`: comparable
    with ``Config.to_json()``), "first_run": the lowest run index it was made for (int; 0 where
    not recorded), "steps_per_bin": time steps per bin (int), None for a per-step file}.

    Raises EnsembleFileError (a GranchaosError; one line naming the file) if the file is missing,
    is not HDF5, is not a granchaos ensemble file, or lacks (or mis-types) one of these."""
    path = Path(path)
    with open_ensemble(path) as h5:
        return _Reader(path, h5).identity()


def read_attributes(path) -> dict:
    """Every root attribute of the HDF5 file `path` as {name: value}, strings decoded to str
    (:func:`decoded_attrs`), numbers and arrays as stored; EnsembleFileError (one line) if it
    cannot be opened.  For provenance such as the recorded toolchain versions
    (:func:`granchaos.formats.run_file.toolchain_differences`); the format is not checked."""
    with open_ensemble(path) as h5:
        return decoded_attrs(h5.attrs)


def describe_file(path) -> dict:
    """What an ensemble file holds, from its root attributes only (cheap for any size): kind,
    seed, sampling (bin width in s), runs done / requested / failed (and whether the ensemble is
    complete), the config's differences from Table 1 (SI), the code and command that wrote it and
    the compute cost (:func:`session_cost`).  Raises EnsembleFileError for a file that is not a
    granchaos ensemble file."""
    from ..config import Config, config_changes

    path = Path(path)
    with open_ensemble(path) as h5:
        r = _Reader(path, h5)
        r.format()
        config = json.loads(as_str(r.attr(h5, "config")))
        done = np.atleast_1d(np.asarray(r.attr(h5, "runs_done"))).astype(np.int64)
        failed = json.loads(as_str(h5.attrs.get("runs_failed")) or "{}")
        requested = r.integer(h5, "n_runs_requested")
        sampling, steps = file_sampling(h5)
        out = {"file": str(path), "kind": as_str(r.attr(h5, "kind")), "seed": r.integer(h5, "seed"),
               "sampling": sampling,
               "bin_width_s": float(h5.attrs["bin_width"]) if sampling == "bin" else None,
               "steps_per_bin": steps,
               "records": file_records(h5, as_str(r.attr(h5, "kind"))),
               "runs_requested": requested, "runs_done": int(done.size),
               "runs_done_ranges": _ranges(done), "runs_failed": failed,
               "complete": int(done.size) + len(failed) == requested,
               "config_changes": config_changes(Config().to_dict(), config),
               "package_version": as_str(h5.attrs.get("package_version")) or "unknown",
               "git_commit": as_str(h5.attrs.get("git_commit")) or "unknown",
               "last_written": as_str(h5.attrs.get("created")) or "unknown",
               "command": as_str(h5.attrs.get("command")) or ""}
    out["cost"] = session_cost(path)
    return out
