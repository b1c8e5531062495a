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

Each n-step stretch runs in the compiled engine (:func:`granchaos.stepping.advance`); the only
Python loop is over renormalisation intervals.  Reduced units inside, SI (s, 1/s) out.
"""
from __future__ import annotations

import math

import numpy as np

from .config import Config
from .formats.finite_records import FINITE_UNITS, FiniteRecord, read_finite, write_finite  # noqa: F401
from .stepping import State, advance
from .rings import advance_schedule
from .simulation import Simulation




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


def displaced_copy(state: State, tangent, eps: float) -> State:
    """A copy of the state displaced by eps (dr, dv, dF) on the mobile disks (reduced units)."""
    out = state.copy()
    n = state.n_mobile
    out.pos[:n] += eps * tangent.dpos[:n]
    out.vel[:n] += eps * tangent.dvel[:n]
    out.force[:n] += eps * tangent.dforce[:n]
    return out


def separation_sq(copy: State, ref: State) -> np.ndarray:
    """Per mobile disk |r'_i - r_i|^2 + |v'_i - v_i|^2 (N,) [reduced]."""
    n = ref.n_mobile
    dr = copy.pos[:n] - ref.pos[:n]
    dv = copy.vel[:n] - ref.vel[:n]
    return np.sum(dr * dr, axis=1) + np.sum(dv * dv, axis=1)


def rescale_towards(copy: State, ref: State, factor: float) -> None:
    """Put the copy at ref + factor (copy - ref) in r, v and the stored forces F (mobile disks;
    the copy's clocks, pair list and walls are its own and stay)."""
    n = ref.n_mobile
    for name in ("pos", "vel", "force"):
        a = getattr(copy, name)
        b = getattr(ref, name)
        a[:n] = b[:n] + factor * (a[:n] - b[:n])


def finite_perturbation(sim: Simulation, steps: int, epsilons, every,
                        rotating: bool = True) -> list[FiniteRecord]:
    """Advance sim (its tangent initialised) by `steps` steps, with one eps-displaced copy per
    epsilon and per interval length n in `every` (an int or a list of ints, steps), each copy
    renormalised every n steps (module docstring); steps is rounded down to a whole number of
    the longest interval.  sim's state and tangent end as after sim.run(steps=...) (the
    reference trajectory is sim's own, bitwise).  A couette cell's copies turn their rings on
    the cell's schedules, as the reference (rotating is then unused).  Returns one
    FiniteRecord (SI) per n."""
    everies = sorted({check_finite_options(epsilons, n)[1] for n in np.atleast_1d(every)})
    eps = check_finite_options(epsilons, everies[0])[0]
    if sim.tangent is None or sim.tangents is not None:
        raise ValueError("finite_perturbation needs one initialised tangent vector "
                         "(sim.init_perturbation(), lyapunov.vectors = 1)")
    base = math.gcd(*everies)
    total = (int(steps) // everies[-1]) * everies[-1]
    ref = sim.state
    model = sim.model
    omega = model.omega if rotating else 0.0
    limit = sim.config.model.overlap_limit
    lam_source = _record_lambda(sim)
    groups = [_CopyGroup(n, eps, ref, sim.tangent, total // n) for n in everies]
    done = 0
    while done < total:
        part = sim._advance(base, omega, limit)
        done += base
        lam = getattr(part, lam_source)
        finite = np.isfinite(lam)
        stretch = np.array([part.lam_all.sum(), lam[finite].sum(), finite.sum()])
        speed = part.speed.sum()
        for grp in groups:
            grp.advance(model, base, omega, limit, stretch, speed, sim.cell)
            if done % grp.every == 0:
                grp.renormalise(ref)
    u = model.units
    return [grp.record(u, model.dt) for grp in groups]


class _CopyGroup:
    """The eps-displaced copies renormalised every `every` steps, and their interval records
    (reduced units until :meth:`record`)."""

    def __init__(self, every, eps, ref, tangent, intervals):
        self.every = every
        self.eps = eps
        self.copies = [displaced_copy(ref, tangent, e) for e in eps]
        self.before = [separation_sq(c, ref) for c in self.copies]
        self.k = 0
        self.lam_eps = np.full((eps.size, intervals), np.nan)
        self.lam_nr = np.full((eps.size, intervals), np.nan)
        self.sums = np.zeros((intervals, 4))  # lam_all sum, record lambda sum and count, speed
        self.span = 0.0

    def advance(self, model, steps, omega, limit, stretch, speed, cell=None):
        for c in self.copies:
            if cell is None:
                advance(c, model, steps, omega, overlap_limit=limit)
            else:  # a couette cell: every ring on its schedule, as the reference
                advance_schedule(c, model, cell, steps, overlap_limit=limit)
        self.sums[self.k, :3] += stretch
        self.sums[self.k, 3] += speed
        self.span = self.every * model.dt

    def renormalise(self, ref):
        keep = ref.ncontact[: ref.n_mobile] > 1
        for q, c in enumerate(self.copies):
            sq = separation_sq(c, ref)
            d2 = float(sq.sum())
            self.lam_eps[q, self.k] = 0.5 * math.log(d2 / self.eps[q] ** 2) / self.span
            num, den = float(sq[keep].sum()), float(self.before[q][keep].sum())
            if num > 0.0 and den > 0.0:
                self.lam_nr[q, self.k] = 0.5 * math.log(num / den) / self.span
            factor = self.eps[q] / math.sqrt(d2)
            rescale_towards(c, ref, factor)
            self.before[q] = sq * factor * factor
        self.k += 1

    def record(self, u, dt) -> FiniteRecord:
        n = self.every
        s = self.sums
        with np.errstate(invalid="ignore"):
            lam_rec = np.where(s[:, 2] > 0, s[:, 1] / np.maximum(s[:, 2], 1), np.nan)
        t = u.to_si(np.arange(1, s.shape[0] + 1) * n * dt, "time")
        return FiniteRecord(n, u.to_si(dt, "time"), self.eps, t, u.to_si(self.lam_eps, "rate"),
                            u.to_si(self.lam_nr, "rate"), u.to_si(s[:, 0] / n, "rate"),
                            u.to_si(lam_rec, "rate"), u.to_si(s[:, 3] / n, "velocity"))


def _record_lambda(sim: Simulation) -> str:
    """The StepRecord attribute that is sim's record lambda (lyapunov.growth_rate etc.)."""
    from .config import growth_source

    return growth_source(sim.config.lyapunov)


def finite_onset_run(config: Config, seed, epsilons, every,
                     progress: bool = False) -> list[FiniteRecord]:
    """The onset protocol (granchaos.protocols: fill, settle, perturb, equilibrate) with the
    finite-perturbation copies started at t = 0 of the onset record along the tangent vector
    of that moment, for ``protocol.onset_duration`` seconds.  The reference trajectory and its
    tangent lambda are bitwise those of the onset record of run_protocol("onset", config,
    seed)."""
    from .protocols import _lead_in_limit, _start_record, equilibration_time, prepare

    sim, _ = prepare(config, seed, progress)
    sim.run(equilibration_time(config), rotating=True, progress=progress, desc="equilibrate",
            overlap_limit=_lead_in_limit(config))
    _start_record(sim)
    return finite_perturbation(sim, sim.steps_for(config.protocol.onset_duration), epsilons,
                               every, rotating=True)
