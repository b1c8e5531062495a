"""Runs of a geometry with several wall rings (the couette cell) on the run loops.

The lower-level entry of issue 22's shear cell (docs/geometry.md, "What the step loop must
consume"): :func:`state_from_geometry` builds a :class:`granchaos.state.State` from a
:class:`granchaos.geometry.Geometry` (walls from :meth:`~granchaos.geometry.Geometry.walls`,
each wall disk's ring in ``State.wall_group``, the ring clocks ``ring_theta``, ``ring_omega``
from the schedules), :func:`geometry_model` the model with the geometry's gravity, and
:func:`advance_schedule` runs it with every ring on its own piecewise-constant schedule, split
into calls of :func:`granchaos.stepping.advance` (the compiled one-vector loops,
kernels/integrate.py :func:`run_steps` for Eq. (1) and kernels/frictional.py
:func:`run_steps_frictional` for the spring/rotation model, both moving G rings at constant
angular velocities within one call) at the steps where a ring's angular velocity changes.

Reduced units throughout (lengths in d_s, times in sqrt(d_s/g), angles in rad, angular
velocities in rad per sqrt(d_s/g)).  The clock is the step count: t = step * dt.  The k-vector
spectrum runs Eq. (1) (as on the drum).  :func:`compress` is the preparation step: it grows the
fill's disks from their fill diameters to their targets in stages and relaxes them, on the
Eq. (1) loop whatever the model (docs/geometry.md, "The fill and its compression").
A :class:`granchaos.simulation.Simulation` of a cell calls these: its ``from_seed`` builds the
state (:func:`state_from_geometry`), its ``settle`` is :func:`compress`, its runs are
:func:`advance_schedule`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import SimulationError
from .geometry import Geometry
from .stepping import (OVERLAP_LIMIT, StepRecord, advance, advance_k, refresh_forces)
from .kernels import integrate as _k
from .kernels.neighbors import NEAR_REACH
from .state import State, Tangent, TangentSet
from .units import ReducedModel


def geometry_model(model: ReducedModel, geometry: Geometry) -> ReducedModel:
    """The model a run of `geometry` uses: `model` with gravity = ``geometry.gravity`` [g]
    (0 for a horizontal cell; the drum's is model.gravity itself)."""
    return dataclasses.replace(model, gravity=float(geometry.gravity))


def place_rings(state: State, thetas, omegas) -> None:
    """Put every wall disk k of `state` at ring angle thetas[g] [rad] of its ring
    g = state.wall_group[k], moving with omegas[g] [rad per sqrt(d_s/g)] (thetas, omegas (G,);
    positions and velocities in place): kernels/integrate.py :func:`place_walls_rings`."""
    _k.place_walls_rings(state.pos, state.vel, state.n_mobile, state.wall_radius,
                         state.wall_phase, state.wall_group, state.center,
                         np.asarray(thetas, np.float64), np.asarray(omegas, np.float64))


def state_from_geometry(model: ReducedModel, geometry: Geometry, positions, diameters,
                        velocities=None, masses_from=None, step: int = 0) -> State:
    """A state of `geometry` holding the given mobile disks, its rings at their schedule
    angles and angular velocities at t = step * dt (forces from the positions and velocities).

    positions (N, 2) [d_s], diameters (N,) [d_s] (e.g. ``Fill.fill_diameters``: the fill is
    free of overlap at those), velocities (N, 2) [sqrt(g d_s)] (default 0); masses_from (N,)
    [d_s]: the diameters the masses m = (d/d_s)^2 m_s follow from (default `diameters`; a
    fill's target diameters give the masses of the run).  Walls: ``geometry.walls()`` (radius,
    phase, group, diameter, centre), rows after the mobile disks in that order.  The state
    carries ``wall_group`` and the ring clocks (``ring_theta``, ``ring_omega``,
    ``ring_segment_theta``, (G,)); advance it with :func:`advance_schedule`, or with
    :func:`granchaos.stepping.advance` and one angular velocity per ring.  model: the
    contact law and dt (gravity is the geometry's: :func:`geometry_model`)."""
    walls = geometry.walls()
    pos_m = np.asarray(positions, np.float64)
    n = pos_m.shape[0]
    if pos_m.shape != (n, 2):
        raise ValueError(f"positions have shape {pos_m.shape}; expected (N, 2)")
    diam_m = np.asarray(diameters, np.float64)
    if diam_m.shape != (n,):
        raise ValueError(f"diameters have shape {diam_m.shape}; expected ({n},)")
    mass_d = diam_m if masses_from is None else np.asarray(masses_from, np.float64)
    m = n + walls.n_wall
    pos = np.zeros((m, 2))
    vel = np.zeros((m, 2))
    pos[:n] = pos_m
    if velocities is not None:
        vel[:n] = np.asarray(velocities, np.float64)
    diam = np.concatenate([diam_m, np.asarray(walls.diameter, np.float64)])
    inv_mass = np.zeros(m)
    inv_mass[:n] = 1.0 / mass_d ** 2  # m = (d/d_s)^2 m_s, as integrate.new_state
    is_wall = np.zeros(m, np.uint8)
    is_wall[n:] = 1
    theta, omega = geometry.ring_state(int(step) * model.dt)
    state = State(pos=pos, vel=vel, force=np.zeros((m, 2)), diam=diam, inv_mass=inv_mass,
                  is_wall=is_wall, n_mobile=n,
                  wall_radius=np.ascontiguousarray(walls.radius, np.float64),
                  wall_phase=np.ascontiguousarray(walls.phase, np.float64),
                  center=np.ascontiguousarray(walls.center, np.float64), step=int(step),
                  wall_group=np.ascontiguousarray(walls.group, np.int64),
                  ring_theta=theta.copy(), ring_omega=omega.copy(),
                  ring_segment_theta=theta.copy())
    place_rings(state, theta, omega)
    refresh_forces(state, geometry_model(model, geometry))
    return state


def _segment(times: np.ndarray, t: float) -> int:
    """Index of the last breakpoint <= t (-1 before the first)."""
    return int(np.searchsorted(times, t, side="right")) - 1


def schedule_pieces(geometry: Geometry, dt: float, step: int, nsteps: int):
    """The calls that run steps step+1 .. step+nsteps of `geometry`'s schedules (reduced units):
    a list of (n, theta_start (G,), omega (G,)), each n steps long with every ring's angular
    velocity constant over the end times t = s dt of its steps, and theta_start the ring
    angles that make theta_start + omega dt k the schedule's exact angle
    thetas[j] + omegas[j] (t - times[j]) at the end of the piece's step k (k = 1..n): the
    angle of the new segment extrapolated to the piece's start, so a breakpoint inside a step
    is honoured at the next step's end.  Step s's walls are at theta_g(s dt) and move with
    omega_g(s dt)."""
    sch = geometry.schedules()
    times = [np.asarray(s.times) for s in sch]
    thetas = [np.asarray(s.thetas) for s in sch]
    omegas = [np.asarray(s.omegas) for s in sch]
    out = []
    s0 = int(step)
    end = s0 + int(nsteps)
    while s0 < end:
        first = (s0 + 1) * dt
        seg = [_segment(tm, first) for tm in times]
        # the piece runs while no ring reaches its next breakpoint: last end step s1
        s1 = end
        for tm, j in zip(times, seg):
            if j + 1 < tm.shape[0]:
                nxt = int(math.ceil(tm[j + 1] / dt)) - 1
                while nxt >= s0 + 1 and _segment(tm, nxt * dt) > j:
                    nxt -= 1
                while _segment(tm, (nxt + 1) * dt) <= j:
                    nxt += 1
                s1 = min(s1, max(nxt, s0 + 1))
        t0 = s0 * dt
        th = np.empty(len(sch))
        om = np.empty(len(sch))
        for g, j in enumerate(seg):
            if j < 0:
                th[g], om[g] = sch[g].theta0, 0.0
            else:
                om[g] = omegas[g][j]
                th[g] = thetas[g][j] + om[g] * (t0 - times[g][j])
        out.append((s1 - s0, th, om))
        s0 = s1
    return out


def advance_schedule(state: State, model: ReducedModel, geometry: Geometry, nsteps: int,
                     tangent: Tangent | None = None, overlap_limit: float = OVERLAP_LIMIT,
                     renormalize: bool = True, near_reach: float = NEAR_REACH,
                     growth: np.ndarray | None = None, tangents: TangentSet | None = None,
                     qr_every: int = 1) -> StepRecord:
    """Advance a state of :func:`state_from_geometry` by nsteps with every ring on its
    schedule (Eq. (1), gravity from the geometry), in place; returns the per-step record of
    :func:`granchaos.stepping.advance` (speed_drum is the lab-frame V with several rings), or
    with `tangents` (k vectors, QR every `qr_every` steps) the SpectrumStepRecord of
    :func:`granchaos.stepping.advance_k` (tangent, renormalize and growth are then unused).

    The steps are split at the schedules' breakpoints (:func:`schedule_pieces`); each piece is
    one compiled call with its own segment start, so the ring angles are the schedule's exact
    angles to rounding, with no drift over the calls.  growth: the selected growth rate and
    rattler projection of :func:`granchaos.stepping.growth_selection` (None: neither)."""
    if state.ring_theta is None:
        raise ValueError("the state has no ring clocks: build it with state_from_geometry")
    run_model = geometry_model(model, geometry)

    def piece(n: int, omega: np.ndarray) -> StepRecord:
        if tangents is not None:
            return advance_k(state, run_model, n, omega, tangents, qr_every, overlap_limit,
                             near_reach)
        return advance(state, run_model, n, omega, tangent, overlap_limit, renormalize,
                       near_reach, growth)

    records = []
    for n, theta, omega in schedule_pieces(geometry, model.dt, state.step, nsteps):
        state.ring_segment_theta = theta.copy()
        state.ring_theta = theta.copy()
        state.ring_omega = omega.copy()
        state.segment_step = 0
        records.append(piece(n, omega))
    if not records:
        return piece(0, state.ring_omega)
    if len(records) == 1:
        return records[0]
    return type(records[0])(**{f.name: np.concatenate([getattr(r, f.name) for r in records])
                               for f in dataclasses.fields(records[0])})



def advance_on(state: State, model: ReducedModel, geometry: Geometry | None, nsteps: int,
               omega: float, tangent: Tangent | None = None, *,
               overlap_limit: float = OVERLAP_LIMIT, growth: np.ndarray | None = None,
               tangents: TangentSet | None = None, qr_every: int = 1):
    """Advance a state by nsteps on its geometry, in place: the drum (geometry None) turning at
    omega [reduced] (:func:`granchaos.stepping.advance`, or :func:`~granchaos.stepping.advance_k`
    with a TangentSet), a couette cell with every ring on its schedule (:func:`advance_schedule`;
    omega is then unused).  Returns the compiled loop's per-step record."""
    if geometry is not None:
        return advance_schedule(state, model, geometry, nsteps, tangent,
                                overlap_limit=overlap_limit, growth=growth, tangents=tangents,
                                qr_every=qr_every)
    if tangents is not None:
        return advance_k(state, model, nsteps, omega, tangents, qr_every,
                         overlap_limit=overlap_limit)
    return advance(state, model, nsteps, omega, tangent, overlap_limit=overlap_limit,
                   growth=growth)

COMPRESS_STAGES = 20
"""Growth stages of :func:`compress`: stage k sets d_i = d0_i + (d_i^target - d0_i) k/stages."""

COMPRESS_BLOCK = 40
"""Steps of one quenched block of :func:`compress` (about half a contact duration of the
Table 1 model, pi sqrt(m_eff/k_n) ~ 82 steps)."""

COMPRESS_OVERLAP = 1e-3
"""Default tolerance of :func:`compress`: the record's max_overlap (largest overlap over the
smaller diameter of a pair, walls included) at the end [1]."""

COMPRESS_STAGE_OVERLAP = 1e-3
"""Overlap an intermediate stage relaxes to before the next growth [1]."""

COMPRESS_KINETIC = 1e-6
"""Default bound of :func:`compress` on the kinetic energy per mobile disk at the end,
(1/2N) sum_i m_i |v_i|^2 [m_s g d_s]."""

COMPRESS_BLOCKS = 2000
"""Default budget of :func:`compress`: quenched blocks per stage (80 000 steps at 40)."""


@dataclasses.dataclass(frozen=True)
class Compression:
    """What :func:`compress` did: steps run, stages, and the final packing fraction phi [1],
    max_overlap [1] (of the last step), kinetic energy per mobile disk [m_s g d_s] and contacts."""

    steps: int
    stages: int
    phi: float
    max_overlap: float
    kinetic_energy: float
    contacts: int


def kinetic_energy(state: State) -> float:
    """(1/2N) sum_i m_i |v_i|^2 over the N mobile disks [m_s g d_s], m_i = 1/inv_mass_i."""
    n = state.n_mobile
    return float(0.5 * np.sum(np.sum(state.vel[:n] ** 2, axis=1) / state.inv_mass[:n]) / n)


def compress(state: State, model: ReducedModel, geometry: Geometry, diameters,
             stages: int = COMPRESS_STAGES, block: int = COMPRESS_BLOCK,
             overlap_tol: float = COMPRESS_OVERLAP,
             stage_overlap: float = COMPRESS_STAGE_OVERLAP,
             kinetic_tol: float = COMPRESS_KINETIC,
             max_blocks: int = COMPRESS_BLOCKS) -> Compression:
    """Grow the mobile disks of `state` from their current diameters d0_i [d_s] (a fill's
    ``fill_diameters``) to `diameters` [d_s] (its targets), in place; the preparation step of
    docs/geometry.md.  Returns a :class:`Compression`.

    The state must come from :func:`state_from_geometry` with ``masses_from=diameters``: the
    masses m_i = (d_i/d_s)^2 m_s are those of the targets from the start and stay so (the
    growth changes ``State.diam`` only), so the compressed state has exactly the masses
    :func:`granchaos.stepping.new_state` gives disks of those diameters, and no momentum or
    energy is rescaled as a disk grows (a quench has no physical time to keep).

    Algorithm (gravity 0, every ring at rest at its current angle, Eq. (1) with its damping):
    stage k = 1..stages sets d_i = d0_i + (d_i - d0_i) k/stages (the last stage sets the
    targets exactly, so phi = ``geometry.packing_fraction(diameters)`` to rounding), rebuilds
    the pair list and forces (:func:`granchaos.stepping.refresh_forces`: the Verlet skin covers
    displacement, not growth), then relaxes in quenched blocks: the mobile velocities are set to
    0 and `block` steps run in one compiled call (:func:`granchaos.stepping.advance`), until the
    last step's max_overlap is below `stage_overlap` (intermediate stages) or, at the targets,
    below `overlap_tol` with the kinetic energy per disk (:func:`kinetic_energy`, velocities
    the block left) below `kinetic_tol` [m_s g d_s].  At most `max_blocks` blocks a stage; a
    stage that does not relax in that budget raises a one-line SimulationError naming the
    stage, phi and the overlap (a packing above its jamming fraction keeps overlaps set by its
    pressure: raise overlap_tol for it).

    At the end the clock is reset to t = 0 of the schedules (step 0, ring angles and angular
    velocities of ``geometry.ring_state(0)``, walls placed there, forces recomputed): the
    schedules start where the preparation ends.  The stages run the Eq. (1) loop for every
    model (gravity 0); a spring/rotation model's forces are then recomputed with its own law,
    with zero tangential history and the mobile disks' spins as they were (zero for a fill).
    """
    if state.ring_theta is None:
        raise ValueError("the state has no ring clocks: build it with state_from_geometry")
    n = state.n_mobile
    target = np.asarray(diameters, np.float64)
    if target.shape != (n,):
        raise ValueError(f"diameters have shape {target.shape}; expected ({n},)")
    if not np.array_equal(state.inv_mass[:n], 1.0 / target ** 2):
        raise ValueError("the state's masses are not those of the target diameters: build it "
                         "with state_from_geometry(..., masses_from=diameters)")
    if int(stages) < 1 or int(block) < 1 or int(max_blocks) < 1:
        raise ValueError("stages, block and max_blocks must be >= 1")
    # Eq. (1) whatever the model: a spring model's history and the spins start with the
    # schedules (the last refresh_forces below), from zero.
    run_model = dataclasses.replace(model, gravity=0.0, friction="viscous", rotation=False)
    rest = np.zeros(state.n_groups)
    start = state.diam[:n].copy()
    steps = 0
    rec = None
    for k in range(1, int(stages) + 1):
        state.diam[:n] = target if k == stages else start + (target - start) * (k / stages)
        refresh_forces(state, run_model)
        last = k == stages
        tol = overlap_tol if last else stage_overlap
        for _ in range(int(max_blocks)):
            state.vel[:n] = 0.0
            rec = advance(state, run_model, int(block), rest)
            steps += int(block)
            if rec.max_overlap[-1] < tol and (not last or kinetic_energy(state) < kinetic_tol):
                break
        else:
            phi = geometry.packing_fraction(state.diam[:n])
            raise SimulationError(
                f"compress: stage {k} of {stages} (phi = {phi:.4f}) did not relax within "
                f"{max_blocks} blocks of {block} steps: max overlap {rec.max_overlap[-1]:.3g} "
                f"(tolerance {tol:.3g}), kinetic energy {kinetic_energy(state):.3g} per disk")
    ke = kinetic_energy(state)
    theta, omega = geometry.ring_state(0.0)
    state.step = 0
    state.segment_step = 0
    state.ring_theta = theta.copy()
    state.ring_omega = omega.copy()
    state.ring_segment_theta = theta.copy()
    place_rings(state, theta, omega)
    refresh_forces(state, geometry_model(model, geometry))
    return Compression(steps=steps, stages=int(stages),
                       phi=geometry.packing_fraction(state.diam[:n]),
                       max_overlap=float(rec.max_overlap[-1]), kinetic_energy=ke,
                       contacts=int(rec.contacts[-1]))
