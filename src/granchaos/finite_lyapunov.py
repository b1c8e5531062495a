"""Finite-perturbation (two-trajectory, Benettin) growth rates beside the tangent lambda.

A copy of the drum is displaced from the reference trajectory by eps du, du the reference's
tangent vector at the start (unit reduced norm over the mobile disks), and every n steps the
separation is measured and scaled back to eps:

    D_k = |u'(t_k) - u(t_k)|   (reduced metric: sum_i |r'_i - r_i|^2 + |v'_i - v_i|^2 over the
                                mobile disks, r in d_s, v in sqrt(g d_s))
    lambda_eps(t_k) = ln(D_k / eps) / (n dt)
    u'(t_k) <- u(t_k) + (eps / D_k) (u'(t_k) - u(t_k))

The state of the step map is (r, v, F) -- velocity Verlet carries the stored contact forces F
from one step to the next (kernels/integrate.py) -- so the copy is displaced by eps (dr, dv, dF)
and its stored-force difference is scaled with the rest: as eps -> 0, lambda_eps tends to the
growth of the tangent vector over the same n steps (the tangent's lambda over all mobile disks,
``lam_all``, averaged over the interval, is exactly ln(|du(t_k)| / |du(t_k - n dt)|) / (n dt)).
It differs from it where the map is not differentiable: Eq. (1)'s damping force jumps when a
contact closes or opens (-gamma_n v_n at delta = 0), and the Coulomb cap switches branch; the exact
derivative of the discrete map leaves these jumps out, a finite perturbation feels each one whose
switching step the eps-displaced copy crosses at a different step than the reference.

lambda_eps restricted to the non-rattlers (the paper's exclusion) is recorded too:
ln(D_S(t_k) / D_S(t_k - n dt)) / (n dt), both norms over the reference's non-rattlers S at t_k
(for n = 1 the paper's definition applied to the finite separation).

With static friction or rotation the copies also carry the spins, stored torques and every
contact's xi (the reference's xi taken onto a copy's own pair list by pair key when it is
rescaled), and D_k is that model's norm: |dr|^2 + |dv|^2 + (d/2)^2 |domega|^2 (the last term
with rotation), the norm of its lambda and lam_all.

Each n-step stretch runs in the compiled engine (:func:`granchaos.stepping.advance`); the only
Python loop is over renormalisation intervals.  Reduced units inside, SI (s, 1/s) out.
"""
from __future__ import annotations

import math

import numpy as np
from tqdm.auto import tqdm

from .config import Config
from .kernels.history import remap_history
from .kernels.separation import add_spin_rows, rescale_rows, rescale_values, separation_rows
from .formats.finite_records import FINITE_UNITS, FiniteRecord, read_finite, write_finite  # noqa: F401
from .rings import advance_on
from .simulation import Simulation
from .stepping import State


def check_finite_options(epsilons, every: int) -> tuple[np.ndarray, int]:
    """Validated (epsilons (E,) float64, every): each eps finite and in (0, 1), every >= 1.
    ValueError names the bad one."""
    eps = np.atleast_1d(np.asarray(epsilons, dtype=np.float64))
    if eps.ndim != 1 or eps.size == 0:
        raise ValueError("epsilons must be a non-empty list of numbers")
    for e in eps:
        if not (math.isfinite(e) and 0.0 < e < 1.0):
            raise ValueError(f"epsilon = {float(e)!r} must lie in (0, 1) (reduced units)")
    if isinstance(every, bool) or int(every) != every or int(every) < 1:
        raise ValueError(f"every = {every!r} must be an integer >= 1 (steps)")
    return eps, int(every)


_DISK_ROWS = ("pos", "vel", "force")
_SPIN_ROWS = ("spin", "torque")  # the spring/rotation model's per-disk state beyond (r, v, F)


def _frictional(state: State) -> bool:
    """Whether the state carries the spring/rotation model's spins, torques and history."""
    return state.history is not None


def displaced_copy(state: State, tangent, eps: float) -> State:
    """A copy of the state displaced by eps (dr, dv, dF) on the mobile disks, and with the
    spring/rotation model by eps (domega, dT) and eps dxi on every pair (reduced units)."""
    out = state.copy()
    n = state.n_mobile
    out.pos[:n] += eps * tangent.dpos[:n]
    out.vel[:n] += eps * tangent.dvel[:n]
    out.force[:n] += eps * tangent.dforce[:n]
    if _frictional(state):
        out.spin[:n] += eps * tangent.dspin[:n]
        out.torque[:n] += eps * tangent.dtorque[:n]
        out.history[: state.npairs] += eps * tangent.dhistory[: state.npairs]
    return out


def spin_weights(state: State, rotation: bool) -> np.ndarray | None:
    """(d_i/2)^2 (N,) [d_s^2] of the mobile disks when they rotate (the rim-speed term of the
    spring/rotation model's norm, kernels/frictional.py), else None."""
    return (0.5 * state.diam[: state.n_mobile]) ** 2 if rotation else None


def separation_sq(copy: State, ref: State, spin_weight: np.ndarray | None = None) -> np.ndarray:
    """Per mobile disk |r'_i - r_i|^2 + |v'_i - v_i|^2 (+ spin_weight_i (omega'_i - omega_i)^2,
    the metric of the rotating model's lambda) (N,) [reduced]."""
    n = ref.n_mobile
    sq = np.empty(n)
    separation_rows(copy.pos, copy.vel, ref.pos, ref.vel, n, sq)
    if spin_weight is not None:
        add_spin_rows(copy.spin, ref.spin, spin_weight, n, sq)
    return sq


def rescale_towards(copy: State, ref: State, factor: float) -> None:
    """Put the copy at ref + factor (copy - ref) in r, v and the stored forces F (mobile disks),
    and with the spring/rotation model in omega, the stored torques T and every pair's xi (the
    reference's xi taken by pair key onto the copy's own list: the two lists are rebuilt on
    different steps).  The copy's clocks, pair list and walls are its own and stay."""
    n = ref.n_mobile
    for name in _DISK_ROWS:
        rescale_rows(getattr(copy, name), getattr(ref, name), n, factor)
    if _frictional(copy):
        for name in _SPIN_ROWS:
            rescale_values(getattr(copy, name), getattr(ref, name), n, factor)
        ref_xi = np.zeros((copy.npairs, 2))
        remap_history(ref.pairs, ref.npairs, ref.history, copy.pairs, copy.npairs, ref_xi,
                      ref.n_disks)
        rescale_rows(copy.history, ref_xi, copy.npairs, factor)


def finite_perturbation(sim: Simulation, steps: int, epsilons, every,
                        rotating: bool = True) -> list[FiniteRecord]:
    """Advance sim (its tangent initialised) by `steps` steps, with one eps-displaced copy per
    epsilon and per interval length n in `every` (an int or a list of ints, steps), each copy
    renormalised every n steps (module docstring); steps is rounded down to a whole number of
    the longest interval.  sim's state and tangent end as after sim.run(steps=...) (the
    reference trajectory is sim's own, bitwise).  A couette cell's copies turn their rings on
    the cell's schedules, as the reference (rotating is then unused).  Returns one
    FiniteRecord (SI) per n."""
    riders = FinitePerturbations(sim, epsilons, every)
    longest = max(g.every for g in riders.groups)
    riders.run((int(steps) // longest) * longest, rotating)
    return riders.records()


class FinitePerturbations:
    """The eps-displaced copies riding on sim's trajectory from now on (module docstring): one
    group of copies per interval length n, started along sim's tangent vector of this moment.

    :meth:`run` advances the reference (sim's state and tangent, bitwise as ``sim.run``) and
    every copy, renormalising each group every n steps, across calls (so a record of several
    segments, rotating and stopped, is one series); :meth:`records` gives the completed
    intervals."""

    def __init__(self, sim: Simulation, epsilons, every):
        everies = sorted({check_finite_options(epsilons, n)[1] for n in np.atleast_1d(every)})
        eps = check_finite_options(epsilons, everies[0])[0]
        if sim.tangent is None or sim.tangents is not None:
            raise ValueError("finite perturbations need one initialised tangent vector "
                             "(sim.init_perturbation(), lyapunov.vectors = 1)")
        self.sim = sim
        self.lam_source = _record_lambda(sim)
        weight = spin_weights(sim.state, sim.model.rotation)
        self.groups = [_CopyGroup(n, eps, sim.state, sim.tangent, weight) for n in everies]

    def run(self, steps: int, rotating: bool = True, progress: bool = False,
            desc: str = "finite") -> None:
        """Advance the reference and the copies by `steps` steps, the drum turning or at rest
        (a cell: its rings on their schedules): the reference in one compiled call per stretch
        up to the next renormalisation of any group, each group's copies in one call per
        stretch up to their own renormalisation (or the end of this call), as a copy is needed
        only there.  On the drum a split of a call changes no bit (so neither does a group's
        company); a cell's call restarts its ring segments at the schedule's exact angles, so
        there its copies differ by rounding from copies advanced in other calls."""
        sim = self.sim
        omega = sim.model.omega if rotating else 0.0
        limit = sim.config.model.overlap_limit
        done, steps = 0, int(steps)
        with tqdm(total=steps, desc=desc, unit="step", disable=not progress, leave=False) as bar:
            while done < steps:
                k = min(steps - done, min(g.every - g.phase for g in self.groups))
                part = sim._advance(k, omega, limit)
                lam = getattr(part, self.lam_source)
                finite = np.isfinite(lam)
                stretch = np.array([part.lam_all.sum(), lam[finite].sum(), finite.sum(),
                                    part.speed.sum()])
                for grp in self.groups:
                    grp.advance(sim, k, omega, limit, stretch)
                    if grp.phase == grp.every:
                        grp.renormalise(sim, limit)
                done += k
                bar.update(k)
        for grp in self.groups:
            grp.catch_up(sim, limit)

    def records(self) -> list[FiniteRecord]:
        """One FiniteRecord (SI) per interval length n, of the intervals completed so far."""
        return [grp.record(self.sim.model.units, self.sim.model.dt) for grp in self.groups]


class _CopyGroup:
    """The eps-displaced copies renormalised every `every` steps, and their interval records
    (reduced units until :meth:`record`)."""

    def __init__(self, every, eps, ref, tangent, spin_weight=None):
        self.every = every
        self.eps = eps
        self.spin_weight = spin_weight
        self.copies = [displaced_copy(ref, tangent, e) for e in eps]
        self.before = [separation_sq(c, ref, spin_weight) for c in self.copies]
        self.phase = 0  # steps since the last renormalisation
        self.pending = 0  # steps the reference is ahead of the copies
        self.pending_omega = 0.0  # the drum's angular velocity over those steps
        self.sums = np.zeros(4)  # this interval's lam_all sum, record lambda sum and count, speed
        self.rows = []  # per completed interval: (lam_eps (E,), lam_nr (E,), sums (4,))

    def advance(self, sim, steps, omega, limit, stretch):
        """Count `steps` steps of the reference at omega (and its interval sums `stretch`); the
        copies follow in :meth:`catch_up`."""
        if self.pending and omega != self.pending_omega:
            self.catch_up(sim, limit)
        self.pending += steps
        self.pending_omega = omega
        self.sums += stretch
        self.phase += steps

    def catch_up(self, sim, limit):
        """Advance every copy by the steps the reference is ahead, in one call each."""
        if self.pending:
            for c in self.copies:
                advance_on(c, sim.model, sim.cell, self.pending, self.pending_omega,
                           overlap_limit=limit)
            self.pending = 0

    def renormalise(self, sim, limit):
        self.catch_up(sim, limit)
        ref, dt = sim.state, sim.model.dt
        span = self.every * dt
        keep = ref.ncontact[: ref.n_mobile] > 1
        lam_eps = np.full(self.eps.size, np.nan)
        lam_nr = np.full(self.eps.size, np.nan)
        for q, c in enumerate(self.copies):
            sq = separation_sq(c, ref, self.spin_weight)
            d2 = float(sq.sum())
            lam_eps[q] = 0.5 * math.log(d2 / self.eps[q] ** 2) / span
            num, den = float(sq[keep].sum()), float(self.before[q][keep].sum())
            if num > 0.0 and den > 0.0:
                lam_nr[q] = 0.5 * math.log(num / den) / span
            factor = self.eps[q] / math.sqrt(d2)
            rescale_towards(c, ref, factor)
            self.before[q] = sq * factor * factor
        self.rows.append((lam_eps, lam_nr, self.sums))
        self.sums = np.zeros(4)
        self.phase = 0

    def record(self, u, dt) -> FiniteRecord:
        n, e = self.every, self.eps.size
        k = len(self.rows)
        lam_eps = np.array([r[0] for r in self.rows]).T.reshape(e, k)
        lam_nr = np.array([r[1] for r in self.rows]).T.reshape(e, k)
        s = np.array([r[2] for r in self.rows]).reshape(k, 4)
        with np.errstate(invalid="ignore"):
            lam_rec = np.where(s[:, 2] > 0, s[:, 1] / np.maximum(s[:, 2], 1), np.nan)
        t = u.to_si(np.arange(1, k + 1) * n * dt, "time")
        return FiniteRecord(n, u.to_si(dt, "time"), self.eps, t, u.to_si(lam_eps, "rate"),
                            u.to_si(lam_nr, "rate"), u.to_si(s[:, 0] / n, "rate"),
                            u.to_si(lam_rec, "rate"), u.to_si(s[:, 3] / n, "velocity"))


def _record_lambda(sim: Simulation) -> str:
    """The StepRecord attribute that is sim's record lambda (lyapunov.growth_rate etc.)."""
    from .config import growth_source

    return growth_source(sim.config.lyapunov)


def finite_protocol_run(config: Config, seed, epsilons, every, kind: str = "onset",
                        progress: bool = False, result=None) -> dict[str, list[FiniteRecord]]:
    """Run protocol `kind` (a registered name: "onset", "decay", "pair", ...) from its fill
    with finite-perturbation copies on each of its records: started at t = 0 of the record
    along the tangent vector of that moment and carried through the record's segments
    (rotating and stopped).  The reference trajectory and its tangent lambda are bitwise those
    of run_protocol(kind, config, seed); a RunResult given as `result` receives the run's
    snapshots and stop times (its records stay empty).  Returns {record name: one FiniteRecord
    (SI) per interval length n}."""
    from .protocols import RunResult, get_protocol, prepare, run_schedule

    riders: dict[str, FinitePerturbations] = {}

    def ride(sim, segment, seconds, progress):
        if segment.record not in riders:
            riders[segment.record] = FinitePerturbations(sim, epsilons, every)
        riders[segment.record].run(sim.steps_for(seconds), segment.rotating, progress,
                                   segment.label)

    protocol = get_protocol(kind)
    sim, _ = prepare(config, seed, progress)
    run_schedule(protocol, sim, RunResult() if result is None else result, progress,
                 run_recorded=ride)
    return {name: riders[name].records() for name in protocol.record_names}


def finite_onset_run(config: Config, seed, epsilons, every,
                     progress: bool = False) -> list[FiniteRecord]:
    """:func:`finite_protocol_run` of the onset protocol: the onset record's FiniteRecords."""
    return finite_protocol_run(config, seed, epsilons, every, "onset", progress)["onset"]
