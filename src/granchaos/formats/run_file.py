"""HDF5 layout of granchaos outputs (one place), with units as attributes and provenance.

Single run file (``granchaos run``)::

    /                attrs: format="granchaos-run/1", config (canonical JSON, SI), seed,
                     package_version, git_commit, created, tau_s, tau_over_dt
    /record/{t, V, lambda, rattlers, contacts, max_overlap, PR, lambda_all, lambda_si, V_drum}
                     per step, attrs "units" and "doc": the declared observables of
                     granchaos.observables (s, m/s, 1/s, 1, 1, 1, 1, 1/s, 1/s, m/s); with
                     lyapunov.vectors = k > 1 also lambda_1..lambda_k and lambda_q_running
                     [1/s].  Files written before PR, lambda_all, lambda_si (V_drum) existed lack them.
                     (protocol runs: /onset/... and /decay/... instead of /record/)
                     ``granchaos run`` streams /record/ in chunks (granchaos.formats.run_stream); with
                     --bin its datasets hold bin averages (attrs sampling="bin",
                     steps_per_bin, bin_width [s], bin_origin [s]; t = mean time of each bin)
    /snapshots/NNNN/{positions, velocities, diameters, is_wall[, weights]}   attrs time (s),
                     angle_deg (deg)[, spearman_speed, spearman_contacts]: with a perturbation
                     the per-disk weights w_i (N,) of the (first) tangent vector and their
                     Spearman correlations with |v_i| and the contact count
    /state/...       the final state (reduced units, attr units="reduced"), reloadable

A saved state (``save_state``) holds the reduced-unit arrays of :class:`granchaos.stepping.State`
plus its scalar clocks, and the config it belongs to.
"""
from __future__ import annotations

import datetime as _dt
import os
import subprocess
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import GranchaosError
from ..integrity import create_checked, read_dataset
from ..seeds import seed_from_record, seed_record

RUN_FORMAT = "granchaos-run/1"
STATE_FORMAT = "granchaos-state/1"
_SNAPSHOT_ARRAYS = {"positions": "m", "velocities": "m/s", "diameters": "m", "is_wall": "1"}
_SNAPSHOT_OPTIONAL = {"weights": "1"}
_SNAPSHOT_SCALARS = ("spearman_speed", "spearman_contacts")


def record_arrays(record) -> dict[str, tuple[np.ndarray, object]]:
    """The datasets of a Recording, name -> (values, Observable or None for t), in the order
    of the declared list (granchaos.observables)."""
    out = {"t": (record.t, None)}
    for ob in record.observables():
        out[ob.name] = (ob.values(record), ob)
    return out


def git_commit() -> str:
    """The git commit of the source tree granchaos runs from, or "unknown"."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True)
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict[str, str]:
    """Package version, git commit, creation time (UTC, ISO 8601) and the versions of the
    toolchain that made the numbers (:func:`toolchain_versions`) for output attributes."""
    return {"package_version": __version__, "git_commit": git_commit(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            **toolchain_versions()}


TOOLCHAIN = ("python", "numpy", "numba", "llvmlite")
"""What decides the bits of a run besides granchaos's own code: the compiler (numba emitting
LLVM IR, llvmlite's LLVM generating machine code), numpy and the interpreter."""


def toolchain_versions() -> dict[str, str]:
    """{"python_version", "numpy_version", "numba_version", "llvmlite_version"}: the versions
    running now (attribute names of every output file)."""
    import platform

    import llvmlite
    import numba

    return {"python_version": platform.python_version(), "numpy_version": np.__version__,
            "numba_version": numba.__version__, "llvmlite_version": llvmlite.__version__}


def toolchain_differences(attrs) -> list[str]:
    """The toolchain versions stored in `attrs` (a file's attributes) that differ from the ones
    running now, as "numba 0.59.0 (file) vs 0.68.1 (now)"; versions the file does not record
    (files of granchaos < 0.2) are listed as "not recorded"."""
    now = toolchain_versions()
    out = []
    for name in TOOLCHAIN:
        key = f"{name}_version"
        stored = attrs.get(key)
        if isinstance(stored, bytes):
            stored = stored.decode()
        stored = None if stored is None else str(stored)
        if stored != now[key]:
            out.append(f"{name} {stored or 'not recorded'} (file) vs {now[key]} (now)")
    return out


def atomic_path(path: str | os.PathLike) -> Path:
    """Temporary sibling of `path` to write into before an atomic os.replace."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_state(group: h5py.Group, state, config_json: str) -> None:
    """Store a State (reduced units) into an HDF5 group: its arrays as datasets, its clocks as
    attributes (:func:`granchaos.state.saved_fields`; the Verlet list and its reference
    positions make a reloaded run continue bit for bit: same pair order, same rebuild steps)."""
    from ..state import STATE_CLOCKS, saved_fields

    group.attrs["format"] = STATE_FORMAT
    group.attrs["units"] = "reduced (length d_s, mass m_s, time sqrt(d_s/g))"
    group.attrs["config"] = config_json
    for name, value in saved_fields(state).items():
        if name in STATE_CLOCKS:
            group.attrs[name] = value
        else:
            create_checked(group, name, data=value)


def read_state(group: h5py.Group):
    """Rebuild a State from :func:`write_state`'s group, Verlet list included (bitwise restart)."""
    from ..stepping import STATE_ARRAYS, STATE_CLOCKS, STATE_OPTIONAL, state_from_fields

    if group.attrs.get("format") != STATE_FORMAT:
        raise GranchaosError(f"{group.file.filename}:{group.name} is not a granchaos state")
    names = STATE_ARRAYS + STATE_OPTIONAL + ("pairs", "history")
    fields = {name: read_dataset(group[name]) for name in names if name in group}
    fields.update({name: group.attrs[name].item() for name in STATE_CLOCKS if name in group.attrs})
    return state_from_fields(fields)


def save_state(path, sim) -> None:
    """Save a Simulation's state and config to `path` (HDF5), atomically."""
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs.update(provenance())
        write_state(f.create_group("state"), sim.state, sim.config.to_json())
        if sim.seed is not None:
            f.attrs["seed_entropy"] = seed_record(sim.seed)["entropy"]
            f.attrs["seed_spawn_key"] = np.asarray(sim.seed.spawn_key, np.int64)
    os.replace(tmp, path)


def load_state(path):
    """Load a Simulation saved by :func:`save_state` (or the final state of a run file)."""
    from ..config import Config
    from ..simulation import Simulation
    try:
        f = h5py.File(path, "r")
    except (FileNotFoundError, OSError) as exc:
        raise GranchaosError(f"cannot open state file {path}: {exc}") from None
    with f:
        if "state" not in f:
            raise GranchaosError(f"{path} holds no saved state")
        config = Config.from_json(f["state"].attrs["config"])
        state = read_state(f["state"])
        seed = None
        if "seed_entropy" in f.attrs:
            seed = seed_from_record({"entropy": f.attrs["seed_entropy"],
                                     "spawn_key": f.attrs["seed_spawn_key"]})
    return Simulation(config, state, seed)


def write_run(path, config, records, seed, *, snapshots=None, state=None,
              extra_attrs: dict | None = None) -> None:
    """Write a run file: config, seed, provenance, per-step records, snapshots, final state.

    records: a Recording (stored as group ``record``) or a dict name -> Recording (e.g. the
    ``onset`` and ``decay`` records of a protocol run); snapshots: list of snapshot dicts (default:
    those carried by the records); state: the final State to store (optional).
    """
    from ..config import small_pair_contact_time

    if not isinstance(records, dict):
        records = {"record": records}
    if snapshots is None:
        snapshots = [snap for rec in records.values() for snap in rec.snapshots]
    tau = small_pair_contact_time(config.model)
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = RUN_FORMAT
        f.attrs["config"] = config.to_json()
        f.attrs["seed"] = str(seed)
        f.attrs["tau_s"] = tau
        f.attrs["tau_over_dt"] = tau / config.model.dt
        f.attrs.update(provenance())
        for key, value in (extra_attrs or {}).items():
            f.attrs[key] = value
        for group_name, record in records.items():
            g = f.create_group(group_name)
            for name, (values, ob) in record_arrays(record).items():
                d = create_checked(g, name, data=values, compression="gzip")
                d.attrs["units"] = "s" if ob is None else ob.unit
                if ob is not None:
                    d.attrs["doc"] = ob.doc
        snaps = f.create_group("snapshots")
        for k, snap in enumerate(snapshots):
            write_snapshot(snaps.create_group(f"{k:04d}"), snap)
        if state is not None:
            write_state(f.create_group("state"), state, config.to_json())
    os.replace(tmp, path)


def write_snapshot(group: h5py.Group, snap: dict) -> None:
    """Store one snapshot dict (SI) with unit attributes."""
    for name, unit in {**_SNAPSHOT_ARRAYS, **_SNAPSHOT_OPTIONAL}.items():
        if name in snap:
            create_checked(group, name, data=snap[name]).attrs["units"] = unit
    for name in _SNAPSHOT_SCALARS:
        if name in snap:
            group.attrs[name] = snap[name]
    group.attrs["time"] = snap["time"]
    group.attrs["time_units"] = "s"
    group.attrs["angle_deg"] = snap["angle_deg"]


def read_snapshots(path) -> list[dict]:
    """All snapshots of a run file, in order, as dicts of SI arrays."""
    try:
        f = h5py.File(path, "r")
    except (FileNotFoundError, OSError) as exc:
        raise GranchaosError(f"cannot open {path}: {exc}") from None
    with f:
        if "snapshots" not in f or len(f["snapshots"]) == 0:
            raise GranchaosError(f"{path} contains no snapshots")
        out = []
        for key in sorted(f["snapshots"]):
            g = f["snapshots"][key]
            snap = {name: read_dataset(g[name]) for name in _SNAPSHOT_ARRAYS}
            snap.update({name: read_dataset(g[name]) for name in _SNAPSHOT_OPTIONAL if name in g})
            snap.update({name: float(g.attrs[name]) for name in _SNAPSHOT_SCALARS
                         if name in g.attrs})
            snap["time"] = float(g.attrs["time"])
            snap["angle_deg"] = float(g.attrs["angle_deg"])
            out.append(snap)
        return out


def read_record(path, name: str = "record") -> dict[str, np.ndarray]:
    """A per-step record of a run file (group `name`: "record", or "onset"/"decay" for protocol
    runs): t [s] and every declared observable the file holds (granchaos.observables: V [m/s],
    lambda [1/s], rattlers, contacts, max_overlap, and in newer files PR, lambda_all, lambda_si,
    lambda_1.. [1/s])."""
    try:
        f = h5py.File(path, "r")
    except (FileNotFoundError, OSError) as exc:
        raise GranchaosError(f"cannot open {path}: {exc}") from None
    with f:
        if f.attrs.get("format") != RUN_FORMAT:
            raise GranchaosError(f"{path} is not a granchaos run file")
        if name not in f:
            raise GranchaosError(f"{path} has no record {name!r}")
        from ..observables import BY_NAME, spectrum_observables, spectrum_width

        g = f[name]
        declared = ["t", *BY_NAME, *(ob.name for ob in spectrum_observables(spectrum_width(g)))]
        return {key: read_dataset(g[key]) for key in declared if key in g}
