"""GSD trajectories (HOOMD-blue's format, schema "hoomd"): streamed, viewable, restartable.

:class:`GSDWriter` is a run writer like :class:`granchaos.formats.h5md.H5MDWriter`: it appends
one frame at the chunk boundaries of the compiled loop every ``every`` seconds and flushes it,
so the file holds every complete frame after Ctrl-C (GSD readers see only frames whose index
entry was written).  The file is written in double precision (``gsd.hoomd.open(...,
precision="double")``): positions and velocities are the engine's float64 values bit for bit,
and any frame restarts a run (:func:`simulation_from_gsd`).

Units: granchaos's reduced units, as HOOMD-blue's are unitless -- length d_s, mass m_s, time
sqrt(d_s/g), velocity sqrt(g d_s); the SI value of each is in the frame-0 entry
``log/granchaos/units`` (JSON).  The per-frame observables of ``log/granchaos/`` are SI.

Frame layout::

    configuration/step        the engine's step count
    configuration/dimensions  2
    configuration/box         [L, L, 0, 0, 0, 0], L = 2 (R + d_w/2) [d_s]: the square around
                              the drum, whose centre is the origin
    particles/N, types        M disks: mobile first, then the walls in drum order;
                              types ["small", "large", "wall"], typeid = species code
    particles/position        (M, 3) [d_s], z = 0, float64
    particles/velocity        (M, 3) [sqrt(g d_s)], v_z = 0, float64
    particles/diameter        (M,) [d_s];  particles/mass (M,) [m_s] = (d/d_s)^2
    log/particles/lyapunov_weight   (M,) [1] w_i of the tangent vector (Section II.3), 0 on
                              walls, sum 1 (only when a tangent vector is integrated)
    log/granchaos/time        (1,) [s];  drum_angle (1,) [rad]
    log/granchaos/lambda      (1,) [1/s] lambda(t) of the frame's step, as the run's record
                              has it (NaN for the first frame, before any step)
    log/granchaos/V           (1,) [m/s] the global speed V = sqrt(sum_i |v_i|^2) of that step
    log/granchaos/state/*     the rest of the engine's state (reduced units: stored forces,
                              Verlet list, drum clocks, spring history) and
    log/granchaos/tangent/*   the tangent vector(s): what a bitwise restart needs
    log/granchaos/config, seed, provenance, units   frame 0 only: JSON as uint8 bytes

Strings are stored as uint8 arrays of UTF-8 JSON (:func:`gsd_text`), because GSD chunks are
numeric.  OVITO shows ``log/particles/lyapunov_weight`` as a particle property.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import GranchaosError
from ..seeds import seed_record
from .h5md import SPECIES, species_codes

TYPES = sorted(SPECIES, key=SPECIES.get)
"""GSD type names by typeid: small = 0, large = 1, wall = 2 (the H5MD species codes)."""
PREFIX = "granchaos"
_TANGENT_ARRAYS = ("dpos", "dvel", "dforce", "dspin", "dtorque")


def gsd_text(obj) -> np.ndarray:
    """`obj` as UTF-8 JSON in a uint8 array (a GSD chunk)."""
    return np.frombuffer(json.dumps(obj).encode(), dtype=np.uint8).copy()


def text_of(chunk) -> object:
    """Inverse of :func:`gsd_text`."""
    return json.loads(np.asarray(chunk, dtype=np.uint8).tobytes().decode())


def _open(path, mode: str):
    """gsd.hoomd.open in double precision; a file read is checked against its sha256 digest
    (integrity.check_digest) first."""
    import gsd.hoomd

    from ..integrity import check_digest

    if mode == "r" and Path(path).is_file():
        check_digest(path)
    try:
        return gsd.hoomd.open(str(path), mode, precision="double")
    except (OSError, RuntimeError, ValueError) as exc:
        raise GranchaosError(f"cannot open GSD file {path}: {exc}") from None


def _xyz(a2: np.ndarray) -> np.ndarray:
    return np.column_stack([a2, np.zeros(a2.shape[0])])


class GSDWriter:
    """Streams frames of a :class:`~granchaos.Simulation` to a GSD file (reduced units).

    Usage::

        with GSDWriter("traj.gsd", sim, every=0.1) as traj:   # a frame every 0.1 s
            traj.write(sim)                                   # the first frame, now
            sim.run(5.0, writers=[traj])                      # frames at chunk boundaries

    ``every`` [s] is rounded to whole steps (``period_steps``); :meth:`write` skips a frame at a
    step already written.  :meth:`observe` (called by the run loops before :meth:`write`) hands
    it the lambda [1/s] and V [m/s] of the step just done.  Every frame is flushed.
    """

    def __init__(self, path, sim, every: float):
        if not (every > 0):
            raise GranchaosError(f"--every = {every!r} s must be > 0")
        self.path = Path(path)
        self.period_steps = max(1, sim.steps_for(every))
        self.n_frames = 0
        self._last_step = None
        self._observed = (float("nan"), float("nan"))
        self._file = _open(self.path, "w")

    def observe(self, lam: float, speed: float) -> None:
        """Record lambda [1/s] and V [m/s] of the current step for the next frame."""
        self._observed = (float(lam), float(speed))

    def write(self, sim) -> None:
        """Append the current state of `sim` as one frame and flush it."""
        if self._file is None:
            raise GranchaosError(f"trajectory {self.path} is closed")
        step = int(sim.state.step)
        if step == self._last_step:
            return
        frame = frame_of(sim, *self._observed, first=self.n_frames == 0)
        self._file.append(frame)
        self._file.flush()
        self.n_frames += 1
        self._last_step = step
        self._observed = (float("nan"), float("nan"))

    def close(self) -> None:
        """Close the file and write its digest PATH.sha256 (integrity.write_digest)."""
        from ..integrity import write_digest

        if self._file is not None:
            self._file.close()
            self._file = None
            write_digest(self.path)

    def __enter__(self) -> "GSDWriter":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


def frame_of(sim, lam: float = float("nan"), speed: float = float("nan"), *, first: bool = False):
    """A ``gsd.hoomd.Frame`` of the current state of `sim` (layout in the module docstring);
    lam [1/s] and speed [m/s] go to ``log/granchaos/lambda`` and ``V``; `first` adds the
    frame-0 entries (config, seed, provenance, units)."""
    import gsd.hoomd

    from .run_file import provenance
    from .h5md import perturbation_weights

    s, mod = sim.state, sim.model
    u = mod.units
    side = 2.0 * (mod.radius + 0.5 * mod.d_wall)
    f = gsd.hoomd.Frame()
    f.configuration.step = int(s.step)
    f.configuration.dimensions = 2
    f.configuration.box = [side, side, 0.0, 0.0, 0.0, 0.0]
    p = f.particles
    p.N = s.n_disks
    p.types = TYPES
    p.typeid = species_codes(s.diam, s.is_wall, mod.d_small, mod.d_large).astype(np.uint32)
    p.position = _xyz(s.pos)
    p.velocity = _xyz(s.vel)
    p.diameter = s.diam.copy()
    p.mass = s.diam**2
    log = {f"{PREFIX}/time": np.array([sim.time]), f"{PREFIX}/drum_angle": np.array([s.theta]),
           f"{PREFIX}/lambda": np.array([lam]), f"{PREFIX}/V": np.array([speed])}
    if sim.tangent is not None:
        log["particles/lyapunov_weight"] = perturbation_weights(sim)
    log.update(_state_chunks(s))
    log.update(_tangent_chunks(sim))
    if first:
        seed = seed_record(sim.seed)
        log[f"{PREFIX}/config"] = gsd_text(json.loads(sim.config.to_json()))
        log[f"{PREFIX}/seed"] = gsd_text(seed)
        log[f"{PREFIX}/provenance"] = gsd_text(provenance())
        log[f"{PREFIX}/units"] = gsd_text({
            "length": ["d_s", u.length, "m"], "mass": ["m_s", u.mass, "kg"],
            "time": ["sqrt(d_s/g)", u.time, "s"],
            "velocity": ["sqrt(g d_s)", u.scale("velocity"), "m/s"],
            "log": "log/granchaos/time [s], drum_angle [rad], lambda [1/s], V [m/s]; "
                   "lyapunov_weight [1]; state and tangent in reduced units"})
    f.log = log
    return f


def _state_chunks(s) -> dict[str, np.ndarray]:
    """The State's saved fields (:func:`granchaos.state.saved_fields`) as log chunks; the
    positions and velocities are the frame's particles, npairs is stored for older readers."""
    from ..state import STATE_CLOCKS, saved_fields

    out = {}
    for name, value in saved_fields(s).items():
        if name in ("pos", "vel"):
            continue
        if name in STATE_CLOCKS:
            value = np.array([value], np.int64 if STATE_CLOCKS[name] is int else np.float64)
        out[f"{PREFIX}/state/{name}"] = np.ascontiguousarray(value)
    out[f"{PREFIX}/state/npairs"] = np.array([s.npairs], np.int64)
    return out


def _tangent_chunks(sim) -> dict[str, np.ndarray]:
    """The tangent vector (one) or set (k > 1) and its running sums, reduced units."""
    if sim.tangent is None:
        return {}
    if sim.tangents is not None:
        t = sim.tangents
        return {f"{PREFIX}/tangent/set_dpos": t.dpos, f"{PREFIX}/tangent/set_dvel": t.dvel,
                f"{PREFIX}/tangent/set_dforce": t.dforce,
                f"{PREFIX}/tangent/qr_phase": np.array([t.qr_phase], np.int64),
                f"{PREFIX}/tangent/local_sum": sim._local_sum.copy(),
                f"{PREFIX}/tangent/local_count": sim._local_count.copy()}
    t = sim.tangent
    out = {f"{PREFIX}/tangent/{k}": getattr(t, k) for k in _TANGENT_ARRAYS
           if getattr(t, k) is not None}
    if t.dhistory is not None:
        out[f"{PREFIX}/tangent/dhistory"] = t.dhistory[: sim.state.npairs]
    return out


# ----------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------


def parse_frame_spec(spec: str) -> tuple[str, int]:
    """``FILE[:FRAME]`` -> (FILE, FRAME); FRAME defaults to -1 (the last), negative counts
    from the end."""
    path, sep, frame = str(spec).rpartition(":")
    if sep and frame.lstrip("-").isdigit():
        return path, int(frame)
    return str(spec), -1


def _frame(path, index: int):
    if not Path(path).exists():
        raise GranchaosError(f"cannot open GSD file {path}: no such file")
    traj = _open(path, "r")
    n = len(traj)
    if not -n <= index < n:
        traj.close()
        raise GranchaosError(f"--from-gsd {path}:{index}: the file has {n} frames")
    return traj, traj[index], n


def _needs(path, frame, name: str) -> np.ndarray:
    key = f"{PREFIX}/{name}"
    if key not in frame.log:
        raise GranchaosError(f"{path} has no {key}: not a GSD trajectory written by granchaos "
                             "(granchaos run --trajectory FILE.gsd)")
    return frame.log[key]


def simulation_from_gsd(path, index: int = -1):
    """The Simulation at frame `index` of a granchaos GSD trajectory, restored bit for bit:
    positions and velocities (float64), the rest of the state, the config, the seed, and the
    tangent vector(s) when the run integrated them (then ``sim.tangent`` is set and the run
    continues lambda(t) too).  A frame from another program is refused in one line."""
    from ..config import Config
    from ..stepping import STATE_ARRAYS, STATE_CLOCKS, STATE_OPTIONAL, Tangent, TangentSet
    from ..simulation import Simulation

    traj, frame, _ = _frame(path, index)
    with traj:
        config = Config.from_dict(text_of(_needs(path, traj[0], "config")))
        seed_info = text_of(_needs(path, traj[0], "seed"))
        p = frame.particles
        if p.position.dtype != np.float64 or p.velocity.dtype != np.float64:
            raise GranchaosError(f"{path}: positions are {p.position.dtype}, a bitwise restart "
                                 "needs float64 (precision='double')")
        fields = {"pos": np.array(p.position[:, :2]), "vel": np.array(p.velocity[:, :2])}
        for name in STATE_ARRAYS[2:] + ("pairs",):
            fields[name] = _needs(path, frame, f"state/{name}")
        for name, kind in STATE_CLOCKS.items():
            fields[name] = kind(_needs(path, frame, f"state/{name}")[0])
        for name in STATE_OPTIONAL + ("history",):
            if f"{PREFIX}/state/{name}" in frame.log:
                fields[name] = frame.log[f"{PREFIX}/state/{name}"]
        sim = Simulation.from_fields(config, fields, seed_info)
        state, npairs = sim.state, sim.state.npairs
        lg = frame.log
        if f"{PREFIX}/tangent/set_dpos" in lg:
            sim.tangents = TangentSet(np.array(lg[f"{PREFIX}/tangent/set_dpos"]),
                                      np.array(lg[f"{PREFIX}/tangent/set_dvel"]),
                                      np.array(lg[f"{PREFIX}/tangent/set_dforce"]),
                                      int(lg[f"{PREFIX}/tangent/qr_phase"][0]))
            sim.tangent = sim.tangents.vector(0)
            sim._local_sum = np.array(lg[f"{PREFIX}/tangent/local_sum"])
            sim._local_count = np.array(lg[f"{PREFIX}/tangent/local_count"])
        elif f"{PREFIX}/tangent/dpos" in lg:
            parts = {k: np.array(lg[f"{PREFIX}/tangent/{k}"]) for k in _TANGENT_ARRAYS
                     if f"{PREFIX}/tangent/{k}" in lg}
            t = Tangent(**parts)
            if f"{PREFIX}/tangent/dhistory" in lg:
                t.dhistory = np.zeros((state.pairs.shape[0], 2))
                t.dhistory[:npairs] = lg[f"{PREFIX}/tangent/dhistory"]
            sim.tangent = t
    return sim


def read_gsd_trajectory(path):
    """Every frame of a granchaos GSD file as a :class:`granchaos.formats.h5md.Trajectory` (SI:
    reduced values times the config's unit scales, the same products H5MD stores)."""
    from ..config import Config
    from .h5md import Trajectory
    from ..units import reduce_model

    if not Path(path).exists():
        raise GranchaosError(f"cannot open trajectory {path}: no such file")
    with _open(path, "r") as traj:
        if len(traj) == 0:
            raise GranchaosError(f"{path} holds no frames")
        first = traj[0]
        config = Config.from_dict(text_of(_needs(path, first, "config")))
        u = reduce_model(config.model).units
        frames = list(traj)
        has_w = "particles/lyapunov_weight" in first.log
        side = np.array([f.configuration.box[0] for f in frames])
        return Trajectory(
            step=np.array([f.configuration.step for f in frames], np.int64),
            time=np.array([f.log[f"{PREFIX}/time"][0] for f in frames]),
            positions=u.to_si(np.stack([f.particles.position[:, :2] for f in frames]), "length"),
            velocities=u.to_si(np.stack([f.particles.velocity[:, :2] for f in frames]),
                               "velocity"),
            drum_angle=np.array([f.log[f"{PREFIX}/drum_angle"][0] for f in frames]),
            weights=np.stack([f.log["particles/lyapunov_weight"] for f in frames]) if has_w else None,
            species=np.asarray(first.particles.typeid, np.int32),
            radius=u.to_si(0.5 * np.asarray(first.particles.diameter, float), "length"),
            mass=u.to_si(np.asarray(first.particles.mass, float), "mass"),
            edges=np.column_stack([u.to_si(side, "length"), u.to_si(side, "length"),
                                   np.full(len(frames), config.model.height)]),
            config=config.to_json(), length_m=u.length, mass_kg=u.mass, time_s=u.time,
            dt_s=float(config.model.dt))


def write_gsd_trajectory(traj, out) -> None:
    """Write a :class:`~granchaos.formats.h5md.Trajectory` (e.g. read from H5MD) as GSD in reduced
    units (SI / unit scale, to rounding).  Such a file has no ``log/granchaos/state``: it is for
    viewers and analysis, not for restarts (those need a file written by the run)."""
    import gsd.hoomd

    from ..config import Config
    from ..units import reduce_model

    config = Config.from_json(traj.config)
    u = reduce_model(config.model).units
    with _open(out, "w") as fh:
        for k in range(traj.n_frames):
            f = gsd.hoomd.Frame()
            f.configuration.step = int(traj.step[k])
            f.configuration.dimensions = 2
            side = u.to_reduced(float(traj.edges[k, 0]), "length")
            f.configuration.box = [side, side, 0.0, 0.0, 0.0, 0.0]
            p = f.particles
            p.N = len(traj.species)
            p.types = TYPES
            p.typeid = traj.species.astype(np.uint32)
            p.position = _xyz(u.to_reduced(traj.positions[k], "length"))
            p.velocity = _xyz(u.to_reduced(traj.velocities[k], "velocity"))
            p.diameter = u.to_reduced(2.0 * traj.radius, "length")
            p.mass = u.to_reduced(traj.mass, "mass")
            f.log = {f"{PREFIX}/time": np.array([traj.time[k]]),
                     f"{PREFIX}/drum_angle": np.array([traj.drum_angle[k]]),
                     f"{PREFIX}/lambda": np.array([np.nan]), f"{PREFIX}/V": np.array([np.nan])}
            if traj.weights is not None:
                f.log["particles/lyapunov_weight"] = traj.weights[k]
            if k == 0:
                f.log[f"{PREFIX}/config"] = gsd_text(json.loads(traj.config))
                f.log[f"{PREFIX}/seed"] = gsd_text(None)
            fh.append(f)
    from ..integrity import write_digest

    write_digest(out)


def is_gsd(path) -> bool:
    """True if `path` starts with GSD's magic number."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return False
    return int.from_bytes(head, "little") == 0x65DF65DF65DF65DF
