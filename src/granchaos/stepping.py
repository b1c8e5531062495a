"""Stepping a state: the Python side of the compiled run loops (Section II.2), reduced units.

Owns :func:`new_state` (a drum state with its walls placed and its forces computed),
:func:`place_walls` and :func:`refresh_forces`, the kernels' packed parameter vectors
(:func:`packed_params`, :func:`frictional_params`) and growth-rate selection
(:func:`growth_selection`), and the validated wrappers :func:`advance` (one tangent vector or
none) and :func:`advance_k` (K vectors with QR), which run nsteps at a constant drum angular
velocity in compiled calls (kernels/integrate.py, kernels/spectrum.py, kernels/frictional.py)
and return the per-step observables as a :class:`StepRecord`, or raise a SimulationError naming
the step and disk of a blow-up.  Rotation is started or stopped abruptly between two calls by
passing a different ``omega``.  :class:`granchaos.state.State` and the other names of
:mod:`granchaos.state` are re-exported here.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import SimulationError
from .kernels import frictional as _fr
from .kernels import integrate as _k
from .kernels.contact import accumulate_forces
from .kernels.layout import Outputs
from .kernels.neighbors import NEAR_REACH, build_pairs
from .observables import RUN_OBSERVABLES
from .units import ReducedModel
from . import drum
from .state import (STATE_ARRAYS, STATE_CLOCKS, STATE_OPTIONAL, State, Tangent,  # noqa: F401
                    TangentSet, pair_capacity, saved_fields, state_from_fields)


KERNEL_FIELDS: tuple[tuple[str, str], ...] = tuple(
    (ob.kernel, ob.dtype) for ob in RUN_OBSERVABLES if ob.kernel is not None) + (("lam_sel", "f8"),)
"""(StepRecord field, dtype) of every kernel reduction: the ``kernel`` of each built-in
observable of :data:`granchaos.observables.RUN_OBSERVABLES`, in its order, then lam_sel (the
growth rate of lyapunov.metric/exclusion, a source of lambda rather than an observable)."""

NAN_FIELDS = frozenset({"lam_sel", "torque_0", "torque_1"})
"""Kernel fields that start NaN in :meth:`StepRecord.empty`: the loops that do not compute them
(lam_sel: all but the Eq. (1) one-vector loop with a selection; the ring torques: the k-vector
loop) leave them so."""


# (dtype, the fields of that dtype in block order with the NaN fields last, the first NaN row)
_BLOCKS = tuple(
    (np.dtype(dtype), names, len(names) - sum(name in NAN_FIELDS for name in names))
    for dtype in dict.fromkeys(d for _, d in KERNEL_FIELDS)
    for names in [sorted((name for name, d in KERNEL_FIELDS if d == dtype),
                         key=lambda name: name in NAN_FIELDS)])


def _empty_record(cls, n: int, **extra):
    """Uninitialised (n,) arrays of every kernel field's dtype (the NAN_FIELDS NaN: a loop that
    does not compute them leaves them so), plus `extra` (e.g. ``local=`` of a
    SpectrumStepRecord).  The fields of one dtype are the rows of one C-contiguous block (one
    allocation per dtype: a record is made per compiled call)."""
    arrays = {}
    for dtype, names, first_nan in _BLOCKS:
        block = np.empty((len(names), n), dtype)
        if first_nan < len(names):
            block[first_nan:] = np.nan
        arrays.update(zip(names, block))
    return cls(**arrays, **extra)


StepRecord = dataclasses.make_dataclass(
    "StepRecord",
    [(name, np.ndarray, dataclasses.field(default_factory=lambda dt=dtype: np.zeros(0, dt)))
     for name, dtype in KERNEL_FIELDS],
    namespace={"empty": classmethod(_empty_record), "__module__": __name__})
StepRecord.__doc__ = """Per-step observables of one :func:`advance` call, reduced units, shapes (K,);
    one field per kernel reduction (:data:`KERNEL_FIELDS`, generated from the declaration in
    :mod:`granchaos.observables`), which the compiled loops fill.

    speed: V = sqrt(sum_i |v_i|^2) over mobile disks [sqrt(g d_s)]; contacts: number of touching
    pairs; lam: local Lyapunov exponent [1/sqrt(d_s/g)] (NaN without tangent); rattlers: mobile
    disks with 0 or 1 contacts; max_overlap: the largest overlap -delta/min(d_i, d_j) [1];
    from the (first) tangent vector, NaN without one: pr its participation ratio [1] over the
    mobile disks, lam_all its growth rate over all mobile disks and lam_si its growth rate
    over the non-rattlers in the SI metric [both 1/sqrt(d_s/g)] (kernels/integrate.run_steps;
    the spring/rotation loop computes pr and lam_all in its own norm, with the spin term, and
    leaves lam_si NaN);
    lam_sel the growth rate [1/sqrt(d_s/g)] of the metric and exclusion chosen by
    :func:`growth_selection` (NaN when none is chosen, and in the spectrum and frictional
    loops); speed_drum: V_drum = sqrt(sum_i |v_i - omega z x (r_i - c)|^2), the global speed in
    the frame turning with the drum [sqrt(g d_s)] (= speed with the drum at rest); torque_0,
    torque_1: the z-torques [m_s g d_s] about the centre exerted by the mobile disks on wall
    ring 0 and ring 1 (kernels/integrate.py :func:`ring_torques`; with friction the contact
    forces at their points of application, kernels/frictional.py :func:`run_steps_frictional`;
    NaN for a missing ring and in the k-vector loop).
    ``StepRecord.empty(n, **extra)``: uninitialised arrays for n steps."""


def new_state(model: ReducedModel, mobile_pos: np.ndarray, mobile_diam: np.ndarray,
              mobile_vel: np.ndarray | None = None, theta: float = 0.0) -> State:
    """A drum at angle theta [rad], at rest, holding the given mobile disks (reduced units)."""
    n = mobile_pos.shape[0]
    n_wall = model.n_wall
    m = n + n_wall
    pos = np.zeros((m, 2))
    vel = np.zeros((m, 2))
    pos[:n] = mobile_pos
    if mobile_vel is not None:
        vel[:n] = mobile_vel
    diam = np.concatenate([np.asarray(mobile_diam, float), np.full(n_wall, model.d_wall)])
    inv_mass = np.zeros(m)
    inv_mass[:n] = 1.0 / diam[:n] ** 2  # mass = (d/d_s)^2 m_s: disks of equal height and density
    is_wall = np.zeros(m, np.uint8)
    is_wall[n:] = 1
    state = State(pos=pos, vel=vel, force=np.zeros((m, 2)), diam=diam, inv_mass=inv_mass,
                  is_wall=is_wall, n_mobile=n, wall_radius=np.full(n_wall, model.radius),
                  wall_phase=drum.wall_phases(n_wall), center=np.zeros(2), theta=theta,
                  segment_theta=theta)
    _k.place_walls(state.pos, state.vel, n, state.wall_radius, state.wall_phase, state.center,
                   theta, 0.0)
    refresh_forces(state, model)
    return state


CHUNK_STEPS = 10_000
"""Steps per compiled call in long runs (progress-bar granularity; not a per-step loop)."""

OVERLAP_LIMIT = 0.25
"""Default blow-up threshold (config ``model.overlap_limit``): an overlap beyond 25 % of the
smaller diameter of a pair stops a run (see docs/model.md for why not 10 %)."""


def packed_params(model: ReducedModel, overlap_limit: float = OVERLAP_LIMIT,
                  renormalize: bool = True, near_reach: float = NEAR_REACH) -> np.ndarray:
    """The kernel's parameter vector (k_n, gamma_n, gamma_t, mu, dt, g, skin, overlap limit,
    renormalise flag, near-list reach in skins, Coulomb-cap flag: 1.0 for
    model.coulomb_cap = "elastic"), reduced units.  The near-list reach
    (kernels/neighbors.py :func:`select_near_pairs`) changes only which out-of-contact pairs the
    pair loop visits, never a result."""
    prm = np.empty(_k.N_PARAMS)
    prm[_k.P_KN], prm[_k.P_GN], prm[_k.P_GT], prm[_k.P_MU] = model.contact_params
    prm[_k.P_DT] = model.dt
    prm[_k.P_G] = model.gravity
    prm[_k.P_SKIN] = model.skin
    prm[_k.P_OVERLAP] = overlap_limit
    prm[_k.P_RENORM] = 1.0 if renormalize else 0.0
    prm[_k.P_NEAR] = near_reach
    prm[_k.P_CAP] = 1.0 if model.elastic_cap else 0.0
    return prm


def si_metric(model: ReducedModel) -> np.ndarray:
    """Weights (d_s^2 [m^2], g d_s [m^2/s^2]) that turn the reduced |dr|^2, |dv|^2 of a tangent
    vector into SI (m^2 and (m/s)^2), for the growth rate lam_si."""
    u = model.units
    return np.array([u.scale("length") ** 2, u.scale("velocity") ** 2])


GROWTH_EXCLUSIONS = {"non_rattlers": _k.SEL_NON_RATTLERS, "none": _k.SEL_NONE,
                     "no_wall_contacts": _k.SEL_NO_WALL_CONTACTS}
"""Exclusion rules of the selected growth rate (docs/model.md): the mobile disks whose norms
count at step t are those with more than one contact, walls included ("non_rattlers", the
paper's), all of them ("none"), or those with more than one contact with other mobile disks
("no_wall_contacts": wall contacts do not count towards the two that make a disk no rattler)."""

GROWTH_METRICS = ("reduced", "si", "positions", "velocities")
"""Metrics of the selected growth rate: w_r |dr_i|^2 + w_v |dv_i|^2 with (w_r, w_v) = (1, 1)
(reduced units), (d_s^2, g d_s) (m^2, m^2/s^2), (1, 0) or (0, 1) (:func:`metric_weights`)."""

NO_SELECTION = np.zeros(4)
"""The growth argument of the compiled loop with no selected growth rate and no projection."""


def metric_weights(model: ReducedModel, metric: str) -> np.ndarray:
    """(w_r, w_v) of a metric of GROWTH_METRICS: the weights of the reduced |dr_i|^2 and
    |dv_i|^2 in the squared norm (for "si", d_s^2 [m^2] and g d_s [m^2/s^2], :func:`si_metric`)."""
    if metric == "si":
        return si_metric(model)
    weights = {"reduced": (1.0, 1.0), "positions": (1.0, 0.0), "velocities": (0.0, 1.0)}
    if metric not in weights:
        raise ValueError(f"metric = {metric!r} must be one of {', '.join(GROWTH_METRICS)}")
    return np.array(weights[metric])


def growth_selection(model: ReducedModel, metric: str | None = None,
                     exclusion: str | None = None, project_rattlers: bool = False) -> np.ndarray:
    """The growth argument (4,) of the compiled loop: (exclusion code, w_r, w_v, project).

    With metric and exclusion given, the loop's lam_sel is the growth rate
    (1/dt) ln(|du(t)|_S / |du(t - dt)|_S) in that metric over that set S of mobile disks at step
    t; with project_rattlers, the rattlers' components of du (rows of dr, dv, dF of disks with at
    most one contact) are set to zero after every step.  Neither changes the trajectory."""
    out = np.zeros(4)
    if (metric is None) != (exclusion is None):
        raise ValueError("give both metric and exclusion, or neither")
    if metric is not None:
        if exclusion not in GROWTH_EXCLUSIONS:
            raise ValueError(f"exclusion = {exclusion!r} must be one of "
                             f"{', '.join(GROWTH_EXCLUSIONS)}")
        out[0] = GROWTH_EXCLUSIONS[exclusion]
        out[1:3] = metric_weights(model, metric)
    out[3] = 1.0 if project_rattlers else 0.0
    return out


def place_walls(state: State, theta: float, omega: float) -> None:
    """Put the wall disks of `state` on the drum polygon at angle theta [rad], moving rigidly at
    angular velocity omega [rad per sqrt(d_s/g)] (positions and velocities, in place).
    One ring only (:func:`place_rings` for several)."""
    _one_ring_only(state, "place_walls")
    _k.place_walls(state.pos, state.vel, state.n_mobile, state.wall_radius, state.wall_phase,
                   state.center, theta, omega)


def refresh_forces(state: State, model: ReducedModel) -> None:
    """Rebuild the pair list and recompute the stored contact forces from pos and vel."""
    if model.frictional:
        _refresh_frictional(state, model)
        return
    state.pairs, state.npairs = build_pairs(state.pos, state.diam, state.is_wall, model.skin,
                                            np.zeros((8 * state.n_disks, 2), np.int64))
    state.pos_at_build = state.pos.copy()
    state.ncontact = np.zeros(state.n_disks, np.int64)
    kn, gn, gt, mu = model.contact_params
    accumulate_forces(state.pos, state.vel, state.diam, state.pairs, state.npairs, kn, gn, gt, mu,
                      state.force, state.ncontact, model.elastic_cap)


def zero_tangent(state: State) -> Tangent:
    """A tangent vector of zeros shaped like the state (with dspin, dtorque, dhistory for the
    spring/rotation model)."""
    shape = state.pos.shape
    if state.history is None:
        return Tangent(np.zeros(shape), np.zeros(shape), np.zeros(shape))
    m = state.n_disks
    return Tangent(np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(m), np.zeros(m),
                   np.zeros_like(state.history))


def _check_near_reach(near_reach: float) -> None:
    """ValueError unless 0 < near_reach <= 1 (skins)."""
    if not 0.0 < near_reach <= 1.0:
        raise ValueError(f"near_reach = {near_reach} must be in (0, 1] (a fraction of the skin)")


def advance(state: State, model: ReducedModel, nsteps: int, omega: float,
            tangent: Tangent | None = None, overlap_limit: float = OVERLAP_LIMIT,
            renormalize: bool = True, near_reach: float = NEAR_REACH,
            growth: np.ndarray | None = None) -> StepRecord:
    """Advance the drum by nsteps at drum angular velocity omega [rad per sqrt(d_s/g)].

    The state (and the tangent, if given) is updated in place.  Changing omega relative to the
    previous call starts or stops the rotation abruptly at this step.  Raises SimulationError on a
    blow-up (NaN, or an overlap beyond overlap_limit times the smaller diameter of a pair),
    naming the step and disk.  The tangent is renormalised to unit norm after every step unless
    renormalize is False (exact Jacobian products, for verification).

    near_reach (in skins, 0 < near_reach <= 1) only tunes speed: the Eq. (1) pair loop visits
    the Verlet pairs within near_reach skins of contact, reselected as disks move
    (kernels/neighbors.py :func:`select_near_pairs`); every result is bitwise the same for any
    value (1 visits the whole Verlet list).  The spring models' pair loops use it alike
    (kernels/frictional_lanes.py :func:`select_near_indices`); viscous + rotation ignores it.

    growth (:func:`growth_selection`, Eq. (1) only) adds the selected growth rate lam_sel and
    the rattler projection; None (the default) is neither.

    A state with several wall rings (:func:`state_from_geometry`) takes omega as a (G,) array,
    one angular velocity per ring, in every model (the Eq. (1) and the spring/rotation loops);
    :func:`advance_schedule` drives the rings from the geometry's schedules.
    """
    nsteps = int(nsteps)
    _check_near_reach(near_reach)
    if nsteps < 0:
        raise ValueError(f"nsteps = {nsteps} must be >= 0")
    _start_segment(state, omega)
    out = StepRecord.empty(nsteps)
    tangent_on = tangent is not None
    growth = NO_SELECTION if growth is None else np.asarray(growth, np.float64)
    if model.frictional and np.any(growth != 0.0):
        raise ValueError("growth (the selected growth rate, rattler projection) is available "
                         "for Eq. (1) only")
    if model.frictional:
        out.lam_si[:] = np.nan  # not computed by the frictional kernels
        status, done, bad, other, rebuilds = _run_frictional(state, model, nsteps, tangent,
                                                             overlap_limit, renormalize, out,
                                                             near_reach)
        _finish_call(state, model, status, done, bad, other, rebuilds, overlap_limit)
        return out
    t = tangent if tangent_on else _DUMMY
    status, done, bad, other, rebuilds, _ = _run_eq1(
        state, t, packed_params(model, overlap_limit, renormalize, near_reach), nsteps,
        tangent_on, out, si_metric(model), 0, _NO_LOCAL, growth)
    _finish_call(state, model, status, done, bad, other, rebuilds, overlap_limit)
    return out


_NO_LOCAL = np.zeros(0)


def _run_eq1(state: State, t: Tangent, prm: np.ndarray, nsteps: int, tangent_on: bool,
             out: StepRecord, metric: np.ndarray, renorm_phase: int, out_local: np.ndarray,
             growth: np.ndarray = NO_SELECTION):
    """One call of the Eq. (1) run loop (kernels/integrate.py :func:`run_steps`) on state and
    tangent t ((M, 2) C-contiguous arrays), prm from :func:`packed_params` (its renormalisation
    entry: renormalise every that many steps, 0 never); returns (status, steps done, bad disk,
    other disk, rebuilds, renorm_phase) and updates state's pair list."""
    (status, done, bad, other, state.pairs, state.npairs, rebuilds,
     renorm_phase) = _k.run_steps(
        disk_layout(state), (t.dpos, t.dvel, t.dforce), ring_layout(state),
        state.n_mobile, state.segment_step, prm, state.pairs, state.npairs, nsteps, tangent_on,
        output_layout(out, out_local), metric, growth, int(renorm_phase))
    return status, done, bad, other, rebuilds, renorm_phase


def disk_layout(state: State) -> tuple:
    """The state's disk arrays as the run loops take them: a plain tuple in the order of
    kernels/layout.py :data:`Disks` (no copies)."""
    return (state.pos, state.vel, state.force, state.diam, state.is_wall, state.inv_mass,
            state.pos_at_build, state.ncontact)


def ring_layout(state: State) -> tuple:
    """The walls and rings of the run loops, a plain tuple in the order of kernels/layout.py
    :data:`Rings`: for the drum its
    one ring (segment_theta, omega) and every wall disk in ring 0, for several rings the
    state's ring clocks."""
    if state.ring_theta is None:
        return (state.wall_radius, state.wall_phase, _drum_groups(state.wall_radius.shape[0]),
                state.center, np.array([state.segment_theta]), np.array([state.omega]))
    return (state.wall_radius, state.wall_phase, state.wall_group, state.center,
            state.ring_segment_theta, state.ring_omega)


def output_layout(out: "StepRecord", local: np.ndarray) -> tuple:
    """A record's arrays as the run loops' outputs, a plain tuple in the order of
    kernels/layout.py :data:`Outputs`, with `local` (the local exponents: (nsteps,), (nsteps, K)
    or empty)."""
    return tuple(local if name == "local" else getattr(out, name) for name in Outputs._fields)


def _drum_groups(n_wall: int) -> np.ndarray:
    """wall_group of a drum: every wall disk in ring 0."""
    out = _DRUM_GROUPS.get(n_wall)
    if out is None:
        out = _DRUM_GROUPS[n_wall] = np.zeros(n_wall, np.int64)
    return out


_DRUM_GROUPS: dict[int, np.ndarray] = {}


def _one_ring_only(state: State, what: str) -> None:
    """SimulationError when the state has several wall rings and `what` moves one only."""
    if state.n_groups > 1:
        raise SimulationError(f"{what} moves one wall ring only; this state has "
                              f"{state.n_groups} (use the Eq. (1) one-vector loop, advance)")


def _finish_call(state: State, model: ReducedModel, status: int, done: int, bad: int, other: int,
                 rebuilds: int, overlap_limit: float) -> None:
    """Advance the state's clocks by the steps done; raise SimulationError on a blow-up."""
    state.n_rebuilds += rebuilds
    state.segment_step += done
    state.step += done
    if state.ring_theta is not None:
        state.ring_theta = (state.ring_segment_theta
                            + state.ring_omega * model.dt * state.segment_step)
    else:
        state.theta = state.segment_theta + state.omega * model.dt * state.segment_step
    if status != _k.STATUS_OK:
        when = state.step + 1  # 1-based number of the failing step; it ends at t = when * dt
        seconds = model.units.to_si(when * model.dt, "time")
        if status == _k.STATUS_NAN:
            raise SimulationError(f"blow-up at step {when} (t = {seconds:.6g} s): disk {bad} "
                                  "has a non-finite position or velocity")
        raise SimulationError(
            f"blow-up at step {when} (t = {seconds:.6g} s): disks {bad} and {other} overlap by more "
            f"than {100 * overlap_limit:.0f} % of a diameter")


def _start_segment(state: State, omega) -> None:
    """A change of omega starts a new segment of constant drum angular velocity here.

    With several rings (state.ring_theta set) omega is the (G,) array of ring angular
    velocities [rad per sqrt(d_s/g)]; a change of any starts a new segment for all rings."""
    if state.ring_theta is not None:
        w = np.asarray(omega, np.float64)
        if w.shape != state.ring_theta.shape:
            raise ValueError(f"omega has shape {w.shape}: this state has {state.n_groups} wall "
                             f"rings, give one angular velocity per ring")
        if not np.array_equal(w, state.ring_omega):
            state.ring_segment_theta = state.ring_theta.copy()
            state.segment_step = 0
            state.ring_omega = w.copy()
        return
    if not isinstance(omega, (float, int)) and np.ndim(omega) != 0:
        raise ValueError("omega must be a number for a one-ring (drum) state")
    if omega != state.omega:
        state.segment_theta = state.theta
        state.segment_step = 0
        state.omega = float(omega)


_DUMMY = Tangent(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))


@dataclass
class SpectrumStepRecord(StepRecord):
    """A :class:`StepRecord` plus local exponents (K', K) [1/sqrt(d_s/g)]: ln(R_qq)/(m dt) on the
    steps that end with a QR decomposition (every m = qr_every steps), NaN on the others.  lam is
    the growth rate of vector 0 over non-rattlers (Section II.3)."""

    local: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))


def advance_k(state: State, model: ReducedModel, nsteps: int, omega: float,
              tangents: TangentSet, qr_every: int = 1,
              overlap_limit: float = OVERLAP_LIMIT,
              near_reach: float = NEAR_REACH) -> SpectrumStepRecord:
    """As :func:`advance`, with K tangent vectors re-orthonormalised by QR every qr_every steps.

    The vectors are advanced by the exact Jacobian of each step (kernels/spectrum.py) and
    orthonormalised in the reduced metric over the mobile disks' (dr, dv).  Updated in place.
    near_reach as for :func:`advance` (speed only; every result bitwise the same).  K = 1 runs on
    the one-vector loop of :func:`advance` (:func:`_advance_one_vector`), K >= 2 on
    kernels/spectrum.py :func:`run_steps_k`; local exponents in 1/sqrt(d_s/g).  A state with
    several wall rings takes omega as a (G,) array, as :func:`advance`
    (:func:`granchaos.rings.advance_schedule` drives them from a geometry's schedules).
    """
    nsteps = int(nsteps)
    if nsteps < 0:
        raise ValueError(f"nsteps = {nsteps} must be >= 0")
    _check_near_reach(near_reach)
    if int(qr_every) < 1:
        raise ValueError(f"qr_every = {qr_every} must be >= 1")
    if model.frictional:
        raise ValueError("the Lyapunov spectrum (advance_k) supports Eq. (1) only, not "
                         "model.friction = 'spring' or model.rotation = true")
    _start_segment(state, omega)
    k = tangents.k
    out = SpectrumStepRecord.empty(nsteps, local=np.empty((nsteps, k)))
    if k == 1:
        _advance_one_vector(state, model, nsteps, tangents, int(qr_every), overlap_limit,
                            near_reach, out)
        return out
    status, done, bad, other, rebuilds = run_k_vectors(
        state, packed_params(model, overlap_limit, near_reach=near_reach), nsteps, tangents,
        int(qr_every), out, si_metric(model))
    _finish_call(state, model, status, done, bad, other, rebuilds, overlap_limit)
    return out


def run_k_vectors(state: State, prm: np.ndarray, nsteps: int, tangents: TangentSet,
                  qr_every: int, out: "SpectrumStepRecord", metric: np.ndarray):
    """One call of the K-vector loop (kernels/spectrum.py :func:`run_steps_k`, any K >= 1) on
    state and tangents, updated in place (tangents.qr_phase too), filling out; returns (status,
    steps done, bad disk, other disk, rebuilds) and updates state's pair list (not its clocks:
    :func:`advance_k` does that).  The kernel's layout is (M, 2, L), the vectors of a disk
    contiguous, L = K rounded up to a multiple of the SIMD lane width: converted here, once a
    call."""
    from .kernels.spectrum import lanes_per_row, run_steps_k, token_for

    k = tangents.k
    work = []
    for a in (tangents.dpos, tangents.dvel, tangents.dforce):
        w = np.zeros(a.shape[1:] + (lanes_per_row(k),))
        w[:, :, :k] = a.transpose(1, 2, 0)
        work.append(w)
    (status, done, bad, other, state.pairs, state.npairs, rebuilds,
     tangents.qr_phase) = run_steps_k(
        disk_layout(state), tuple(work), k, token_for(k), ring_layout(state),
        state.n_mobile, state.segment_step, prm, state.pairs, state.npairs, nsteps,
        int(qr_every), int(tangents.qr_phase), output_layout(out, out.local), metric)
    for a, w in zip((tangents.dpos, tangents.dvel, tangents.dforce), work):
        a[...] = w[:, :, :k].transpose(2, 0, 1)
    return status, done, bad, other, rebuilds


def _advance_one_vector(state: State, model: ReducedModel, nsteps: int, tangents: TangentSet,
                        qr_every: int, overlap_limit: float, near_reach: float,
                        out: SpectrumStepRecord) -> None:
    """:func:`advance_k` for K = 1 on the one-vector run loop (near list, packed records, SIMD
    passes of kernels/integrate.py :func:`run_steps`): the QR of one vector is its
    renormalisation every qr_every steps, ln R_00 the log of the norm it divides by; every
    output is bitwise that of the K-vector loop (kernels/spectrum.py :func:`run_steps_k`) with
    K = 1 (tests/test_skeleton.py)."""
    prm = packed_params(model, overlap_limit, near_reach=near_reach)
    prm[_k.P_RENORM] = float(qr_every)
    rows = [np.ascontiguousarray(a[0], dtype=np.float64)
            for a in (tangents.dpos, tangents.dvel, tangents.dforce)]
    status, done, bad, other, rebuilds, tangents.qr_phase = _run_eq1(
        state, Tangent(*rows), prm, nsteps, True, out, si_metric(model), tangents.qr_phase,
        out.local.reshape(nsteps))
    for a, row in zip((tangents.dpos, tangents.dvel, tangents.dforce), rows):
        if not np.shares_memory(a, row):
            a[0] = row
    _finish_call(state, model, status, done, bad, other, rebuilds, overlap_limit)


# -- the spring/rotation model (granchaos.kernels.frictional); Eq. (1) never comes here ---------

def frictional_params(model: ReducedModel, overlap_limit: float = OVERLAP_LIMIT,
                      renormalize: bool = True, near_reach: float = NEAR_REACH) -> np.ndarray:
    """:func:`packed_params` plus (k_t, spring flag, rotation flag) for the frictional kernels."""
    if model.elastic_cap:
        raise SimulationError("coulomb_cap = 'elastic' is available for Eq. (1) only (the "
                              "frictional kernels cap with mu |F_n|)")
    prm = np.zeros(_fr.N_PARAMS)
    prm[:_k.N_PARAMS] = packed_params(model, overlap_limit, renormalize, near_reach)
    prm[_fr.P_KT] = model.kt
    prm[_fr.P_SPRING] = 1.0 if model.friction == "spring" else 0.0
    prm[_fr.P_ROT] = 1.0 if model.rotation else 0.0
    return prm


def inverse_inertia(state: State) -> np.ndarray:
    """1/I (M,) of uniform disks, I = m d^2/8 [m_s d_s^2]; 0 for walls."""
    return 8.0 * state.inv_mass / state.diam ** 2


def _ensure_frictional(state: State) -> None:
    m = state.n_disks
    if state.spin is None:
        state.spin = np.zeros(m)
    if state.torque is None:
        state.torque = np.zeros(m)
    rows = state.pairs.shape[0]
    if state.history is None:
        state.history = np.zeros((rows, 2))
    elif state.history.shape[0] < rows:
        grown = np.zeros((rows, 2))
        grown[: state.history.shape[0]] = state.history
        state.history = grown


def _refresh_frictional(state: State, model: ReducedModel) -> None:
    """Setup force call of the frictional model (as LAMMPS's setup: xi not advanced).

    A fresh pair list drops any stored history (only new states have none to lose).  With
    rotation every wall disk spins with its ring (:func:`wall_spins`)."""
    state.pairs, state.npairs = build_pairs(state.pos, state.diam, state.is_wall, model.skin,
                                            np.zeros((8 * state.n_disks, 2), np.int64))
    state.pos_at_build = state.pos.copy()
    state.ncontact = np.zeros(state.n_disks, np.int64)
    state.history = None
    _ensure_frictional(state)
    if model.rotation:
        state.spin[state.n_mobile:] = wall_spins(state)
    prm = frictional_params(model)
    _fr.accumulate_frictional(state.pos, state.vel, state.spin, _DUMMY.dpos, _DUMMY.dvel,
                              np.zeros(1), state.diam, state.pairs, state.npairs, state.history,
                              np.zeros((1, 2)), prm, state.force, state.torque, np.zeros((1, 2)),
                              np.zeros(1), state.ncontact, np.zeros(3, np.int64), False, False)


def wall_spins(state: State) -> np.ndarray:
    """The angular velocity (M - n_mobile,) [rad per sqrt(d_s/g)] of every wall disk: that of
    its ring (the drum's omega; ring g's ring_omega[g]), each wall disk a part of a rigid ring."""
    if state.ring_theta is None:
        return np.full(state.n_disks - state.n_mobile, float(state.omega))
    return state.ring_omega[state.wall_group]


def _run_frictional(state: State, model: ReducedModel, nsteps: int, tangent: Tangent | None,
                    overlap_limit: float, renormalize: bool, out: StepRecord,
                    near_reach: float = NEAR_REACH):
    _ensure_frictional(state)
    tangent_on = tangent is not None
    if tangent_on:
        if tangent.dhistory is None or tangent.dhistory.shape != state.history.shape:
            raise ValueError("the tangent does not match the state's contact list (make it with "
                             "zero_tangent or random_perturbation of this state)")
        t = tangent
    else:
        t = Tangent(_DUMMY.dpos, _DUMMY.dvel, _DUMMY.dforce, np.zeros(1), np.zeros(1),
                    np.zeros((1, 2)))
    (status, done, bad, other, state.pairs, state.npairs, rebuilds, state.history,
     dhist) = _fr.run_steps_frictional(
        disk_layout(state), (t.dpos, t.dvel, t.dforce),
        (state.spin, state.torque, inverse_inertia(state), t.dspin, t.dtorque),
        state.history, t.dhistory, ring_layout(state), state.n_mobile, state.segment_step,
        frictional_params(model, overlap_limit, renormalize, near_reach), state.pairs,
        state.npairs, nsteps, tangent_on, output_layout(out, _NO_LOCAL))
    if tangent_on:
        tangent.dhistory = dhist
    return status, done, bad, other, rebuilds
