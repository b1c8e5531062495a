"""Trajectories in H5MD 1.1 (https://nongnu.org/h5md/): streamed while a run goes on.

:class:`H5MDWriter` is a writer object handed to :meth:`granchaos.Simulation.run` (as in HOOMD:
writers are kept apart from the physics).  It appends one frame at the chunk boundaries of the
compiled loop every ``every`` seconds and flushes it, in HDF5's single-writer/multiple-reader
(SWMR) mode, so the file can be read while the run goes on (``h5py.File(path, "r", swmr=True)``)
and holds every complete frame after Ctrl-C (or even a kill).  Layout (SI units except lengths,
which are in nm so that MDAnalysis opens the file with ``mda.Universe(path)`` -- it knows no
metre; each dataset's ``unit`` attribute in the notation of the H5MD units module)::

    h5md/                     version = [1, 1]; author/ (name), creator/ (name, version)
         modules/units/       version = [1, 0], system = "SI"
    particles/trajectory/     all M disks, mobile disks first, then the walls in drum order
        box/                  dimension = 3, boundary = [none, none, none]
            edges/{step, time, value (F, 3) [nm]}   2 R_out, 2 R_out, disk height h
        position/{step (F,), time (F,) [s], value (F, M, 3) [nm]}   z = 0
        velocity/{step, time, value (F, M, 3) [m s-1]}             vz = 0
        lyapunov_weight/{step, time, value (F, M)}   only when a tangent vector is integrated
        species (M,)  enumeration small = 0, large = 1, wall = 2
        radius (M,) [nm], mass (M,) [kg]
    observables/drum_angle/{step, time, value (F,) [rad]}
    parameters/               attrs: config (canonical JSON, SI), seed, package_version,
                              git_commit, created, reduced units (d_s [m], m_s [kg], t0 [s])

Lengths are float64 nm = (SI metres) x 1e9, one rounding; :func:`read_trajectory` returns
metres again (within 1 ulp of the engine's SI values).  All ``step`` and ``time`` datasets are hard links to those of ``position``.  The disks are 2D, but
the box and the vectors are 3D with z = 0: MDAnalysis (the most used H5MD reader) accepts only
dimension 3.  The centre of the drum is the origin, so the box, whose boundaries are ``none``
(its edges are placeholders in H5MD), spans [-edges/2, edges/2].

lyapunov_weight is w_i = (|dr_i|^2 + |dv_i|^2) / sum_j (|dr_j|^2 + |dv_j|^2) of the tangent
vector (Section II.3) in the reduced metric (dr in d_s, dv in sqrt(g d_s)), 0 for the walls: the
share of disk i in the perturbation, summing to 1.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import GranchaosError
from ..integrity import create_checked, read_dataset
from .run_file import provenance
from ..seeds import seed_record
from ..units import metres_to_nm, nm_to_metres

H5MD_VERSION = (1, 1)
GROUP = "trajectory"
SPECIES = {"small": 0, "large": 1, "wall": 2}
"""Species codes of the H5MD file; LAMMPS atom types are these plus 1."""
LENGTH_UNIT, VELOCITY_UNIT, TIME_UNIT = "nm", "m s-1", "s"


def species_codes(diam: np.ndarray, is_wall: np.ndarray, d_small: float, d_large: float):
    """Species (M,) of every disk: wall, else small or large by the nearer of the two diameters
    (any consistent length unit)."""
    large = np.asarray(diam) > 0.5 * (d_small + d_large)
    codes = np.where(large, SPECIES["large"], SPECIES["small"])
    return np.where(np.asarray(is_wall, bool), SPECIES["wall"], codes).astype(np.int32)


def perturbation_weights(sim) -> np.ndarray:
    """w_i (M,) [1] of the tangent vector of `sim`, reduced metric, sum 1 over mobile disks, 0 on
    walls; zeros when there is no tangent or it vanishes."""
    w = np.zeros(sim.state.n_disks)
    if sim.tangent is not None:
        n = sim.state.n_mobile
        t = sim.tangent
        sq = np.sum(t.dpos[:n] ** 2, axis=1) + np.sum(t.dvel[:n] ** 2, axis=1)
        total = sq.sum()
        if total > 0:
            w[:n] = sq / total
    return w


def box_edges(sim) -> np.ndarray:
    """Edges (3,) [m] of a box around the drum: the outer diameter 2 (R + d_w/2) in x and y, the
    disk height h in z (the H5MD file stores them in nm)."""
    m = sim.config.model
    outer = 2.0 * sim.model.units.to_si(sim.model.radius + 0.5 * sim.model.d_wall, "length")
    return np.array([outer, outer, m.height])


def _time_element(parent: h5py.Group, name: str, shape: tuple, dtype, clock: h5py.Group | None,
                  unit: str | None) -> h5py.Group:
    """An empty time-dependent H5MD element (step, time, value), resizable along frames; its
    step/time are hard links to `clock`'s when given."""
    g = parent.create_group(name)
    if clock is None:
        create_checked(g, "step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
        t = create_checked(g, "time", shape=(0,), maxshape=(None,), dtype=np.float64,
                             chunks=(256,))
        t.attrs["unit"] = TIME_UNIT
    else:
        g["step"] = clock["step"]
        g["time"] = clock["time"]
    v = create_checked(g, "value", shape=(0,) + shape, maxshape=(None,) + shape, dtype=dtype,
                         chunks=(1,) + shape)
    if unit is not None:
        v.attrs["unit"] = unit
    return g


class H5MDWriter:
    """Streams frames of a :class:`~granchaos.Simulation` to an H5MD 1.1 file (SI units,
    lengths in nm).

    Usage::

        with H5MDWriter("traj.h5", sim, every=0.1) as traj:   # a frame every 0.1 s
            traj.write(sim)                                   # the first frame, now
            sim.run(5.0, writers=[traj])                      # frames at chunk boundaries

    ``every`` [s] is rounded to whole steps (``period_steps``); :meth:`write` skips a frame at a
    step already written.  Every frame is flushed; :meth:`close` (also on an exception or Ctrl-C)
    trims any frame that was not written completely.
    """

    def __init__(self, path, sim, every: float, *, author: str | None = None):
        if not (every > 0):
            raise GranchaosError(f"--every = {every!r} s must be > 0")
        self.path = Path(path)
        self.period_steps = max(1, sim.steps_for(every))
        self.n_frames = 0
        self._last_step = None
        self._has_weights = sim.tangent is not None
        m = sim.state.n_disks
        try:
            self._file = h5py.File(self.path, "w", libver="latest")
        except OSError as exc:
            raise GranchaosError(f"cannot create trajectory {self.path}: {exc}") from None
        f = self._file
        self._write_metadata(f, sim, author)
        part = f.create_group(f"particles/{GROUP}")
        pos = _time_element(part, "position", (m, 3), np.float64, None, LENGTH_UNIT)
        self._clock = pos
        self._elements = {"position": pos["value"],
                          "velocity": _time_element(part, "velocity", (m, 3), np.float64, pos,
                                                    VELOCITY_UNIT)["value"]}
        box = part.create_group("box")
        box.attrs["dimension"] = 3
        box.attrs["boundary"] = np.array([b"none"] * 3, dtype="S4")
        box.attrs["granchaos_origin"] = "the drum centre is the origin: box = [-edges/2, edges/2]"
        self._elements["edges"] = _time_element(box, "edges", (3,), np.float64, pos,
                                                LENGTH_UNIT)["value"]
        if self._has_weights:
            w = _time_element(part, "lyapunov_weight", (m,), np.float64, pos, None)
            w.attrs["description"] = ("w_i = (|dr_i|^2 + |dv_i|^2) / sum_j (...), reduced metric "
                                      "(dr in d_s, dv in sqrt(g d_s)); 0 on walls; dimensionless")
            self._elements["lyapunov_weight"] = w["value"]
        self._elements["drum_angle"] = _time_element(f.create_group("observables"), "drum_angle",
                                                     (), np.float64, pos, "rad")["value"]
        self._write_particle_fields(part, sim)
        f.swmr_mode = True  # from here on readers may open the file while frames are appended

    # -- fixed content ------------------------------------------------------------------------
    @staticmethod
    def _write_metadata(f: h5py.File, sim, author: str | None) -> None:
        u = sim.model.units
        seed = "none" if sim.seed is None else json.dumps(seed_record(sim.seed))
        p = _write_header(f, sim.config.to_json(), seed, author, (u.length, u.mass, u.time))
        p.attrs["dt_s"] = sim.config.model.dt
        p.attrs["n_mobile"] = sim.state.n_mobile

    @staticmethod
    def _write_particle_fields(part: h5py.Group, sim) -> None:
        s, mod, u = sim.state, sim.model, sim.model.units
        enum = h5py.enum_dtype(SPECIES, basetype="i4")
        create_checked(part, "species", data=species_codes(s.diam, s.is_wall, mod.d_small,
                                                           mod.d_large), dtype=enum)
        create_checked(part, "radius", data=metres_to_nm(u.to_si(0.5 * s.diam, "length"))
                       ).attrs["unit"] = LENGTH_UNIT
        mass = create_checked(part, "mass", data=u.to_si(s.diam**2, "mass"))
        mass.attrs["unit"] = "kg"
        mass.attrs["description"] = ("(d/d_s)^2 m_s: disks of equal height and density; wall "
                                     "disks move rigidly with the drum, their mass never enters")

    # -- frames -------------------------------------------------------------------------------
    def write(self, sim) -> None:
        """Append the current state of `sim` as one frame (SI) and flush it."""
        if self._file is None:
            raise GranchaosError(f"trajectory {self.path} is closed")
        step = int(sim.state.step)
        if step == self._last_step:
            return
        u = sim.model.units
        s = sim.state
        k = self.n_frames
        values = {
            "position": metres_to_nm(_xyz(u.to_si(s.pos, "length"))),
            "velocity": _xyz(u.to_si(s.vel, "velocity")),
            "edges": metres_to_nm(box_edges(sim)),
            "drum_angle": s.theta,
        }
        if self._has_weights:
            values["lyapunov_weight"] = perturbation_weights(sim)
        for name in ("step", "time"):
            self._clock[name].resize((k + 1,))
        self._clock["step"][k] = step
        self._clock["time"][k] = sim.time
        for name, value in values.items():
            ds = self._elements[name]
            ds.resize((k + 1,) + ds.shape[1:])
            ds[k] = value
        for name in ("step", "time"):
            self._clock[name].flush()
        for ds in self._elements.values():
            ds.flush()
        self.n_frames = k + 1
        self._last_step = step

    def close(self) -> None:
        """Trim a frame that was interrupted half-way and close the file."""
        if self._file is None:
            return
        try:
            n = self.n_frames
            for ds in (self._clock["step"], self._clock["time"], *self._elements.values()):
                if ds.shape[0] != n:
                    ds.resize((n,) + ds.shape[1:])
        finally:
            self._file.close()
            self._file = None

    def __enter__(self) -> "H5MDWriter":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


def _xyz(a2: np.ndarray) -> np.ndarray:
    """(M, 2) -> (M, 3) with z = 0."""
    return np.column_stack([a2, np.zeros(a2.shape[0])])


@dataclass
class Trajectory:
    """Frames of an H5MD file written by :class:`H5MDWriter`, SI units.

    step (F,) [1], time (F,) [s], positions and velocities (F, M, 2) [m, m/s], drum_angle (F,)
    [rad], weights (F, M) [1] or None, species (M,), radius (M,) [m], mass (M,) [kg], edges (F, 3)
    [m], config (canonical JSON), reduced-unit scales length_m, mass_kg, time_s, dt_s.
    """

    step: np.ndarray
    time: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    drum_angle: np.ndarray
    weights: np.ndarray | None
    species: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    edges: np.ndarray
    config: str
    length_m: float
    mass_kg: float
    time_s: float
    dt_s: float

    @property
    def n_frames(self) -> int:
        return len(self.step)

    @property
    def is_wall(self) -> np.ndarray:
        return self.species == SPECIES["wall"]


def read_trajectory(path) -> Trajectory:
    """Read every complete frame of an H5MD trajectory (also while it is being written)."""
    try:
        f = h5py.File(path, "r", swmr=True)
    except (FileNotFoundError, OSError) as exc:
        raise GranchaosError(f"cannot open trajectory {path}: {exc}") from None
    with f:
        if "h5md" not in f or f"particles/{GROUP}/position" not in f:
            raise GranchaosError(f"{path} is not an H5MD trajectory written by granchaos")
        part = f[f"particles/{GROUP}"]
        pos = part["position"]
        # frames are appended position first; a reader racing the writer takes the common length
        names = ["position/value", "velocity/value", "box/edges/value"]
        if "lyapunov_weight" in part:
            names.append("lyapunov_weight/value")
        n = min([pos["step"].shape[0], pos["time"].shape[0], f["observables/drum_angle/value"].shape[0]]
                + [part[name].shape[0] for name in names])
        p = f["parameters"].attrs
        return Trajectory(
            step=read_dataset(pos["step"], np.s_[:n]), time=read_dataset(pos["time"], np.s_[:n]),
            positions=nm_to_metres(read_dataset(part["position/value"], np.s_[:n, :, :2])),
            velocities=read_dataset(part["velocity/value"], np.s_[:n, :, :2]),
            drum_angle=read_dataset(f["observables/drum_angle/value"], np.s_[:n]),
            weights=(read_dataset(part["lyapunov_weight/value"], np.s_[:n])
                     if "lyapunov_weight" in part else None),
            species=read_dataset(part["species"]).astype(np.int32), radius=_metres(part["radius"]),
            mass=read_dataset(part["mass"]), edges=_metres(part["box/edges/value"], n),
            config=str(p["config"]),
            length_m=float(p["reduced_length_m"]), mass_kg=float(p["reduced_mass_kg"]),
            time_s=float(p["reduced_time_s"]), dt_s=float(p["dt_s"]))


def _metres(ds: h5py.Dataset, n: int | None = None) -> np.ndarray:
    """A length dataset in metres: nm (current files) or m (files of granchaos < 0.2)."""
    values = read_dataset(ds) if n is None else read_dataset(ds, np.s_[:n])
    return nm_to_metres(values) if ds.attrs.get("unit") == "nm" else values


def _write_header(f: h5py.File, config_json: str, seed: str, author: str | None,
                  reduced_units: tuple[float, float, float]) -> h5py.Group:
    """The fixed content of a granchaos H5MD file: the h5md group (version, author -- $USER when
    None --, creator, units module "SI") and /parameters with the config (canonical JSON),
    the seed record, provenance and the reduced units (length [m], mass [kg], time [s]);
    returns /parameters."""
    h = f.create_group("h5md")
    h.attrs["version"] = np.array(H5MD_VERSION, dtype=np.int32)
    h.create_group("author").attrs["name"] = author or os.environ.get("USER", "unknown")
    creator = h.create_group("creator")
    creator.attrs["name"] = "granchaos"
    creator.attrs["version"] = __version__
    units = h.create_group("modules/units")
    units.attrs["version"] = np.array([1, 0], dtype=np.int32)
    units.attrs["system"] = "SI"
    p = f.create_group("parameters")
    p.attrs["config"] = config_json
    p.attrs["seed"] = seed
    p.attrs.update(provenance())
    for name, value in zip(("reduced_length_m", "reduced_mass_kg", "reduced_time_s"), reduced_units):
        p.attrs[name] = value
    return p


def write_h5md_trajectory(traj: Trajectory, out) -> None:
    """Write a :class:`Trajectory` (e.g. read from GSD) as H5MD in the layout of
    :class:`H5MDWriter` (lengths in nm, from its SI values)."""
    from ..config import Config

    m = traj.positions.shape[1]
    with h5py.File(out, "w", libver="latest") as f:
        p = _write_header(f, Config.from_json(traj.config).to_json(), "none", None,
                          (traj.length_m, traj.mass_kg, traj.time_s))
        p.attrs["dt_s"] = traj.dt_s
        p.attrs["n_mobile"] = int((traj.species != SPECIES["wall"]).sum())
        part = f.create_group(f"particles/{GROUP}")
        pos = _time_element(part, "position", (m, 3), np.float64, None, LENGTH_UNIT)
        pos["step"].resize((traj.n_frames,))
        pos["step"][:] = traj.step
        pos["time"].resize((traj.n_frames,))
        pos["time"][:] = traj.time
        box = part.create_group("box")
        box.attrs["dimension"] = 3
        box.attrs["boundary"] = np.array([b"none"] * 3, dtype="S4")
        values = {(part, "position", LENGTH_UNIT): metres_to_nm(_xyz3(traj.positions)),
                  (part, "velocity", VELOCITY_UNIT): _xyz3(traj.velocities),
                  (box, "edges", LENGTH_UNIT): metres_to_nm(traj.edges)}
        if traj.weights is not None:
            values[(part, "lyapunov_weight", None)] = traj.weights
        obs = f.create_group("observables")
        values[(obs, "drum_angle", "rad")] = traj.drum_angle
        for (parent, name, unit), data in values.items():
            g = pos if name == "position" else _time_element(parent, name, data.shape[1:],
                                                             np.float64, pos, unit)
            g["value"].resize(data.shape)
            g["value"][...] = data
        enum = h5py.enum_dtype(SPECIES, basetype="i4")
        create_checked(part, "species", data=traj.species, dtype=enum)
        create_checked(part, "radius", data=metres_to_nm(traj.radius)).attrs["unit"] = LENGTH_UNIT
        create_checked(part, "mass", data=traj.mass).attrs["unit"] = "kg"


def _xyz3(a: np.ndarray) -> np.ndarray:
    """(F, M, 2) -> (F, M, 3) with z = 0."""
    return np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)
