"""Lyapunov machinery of Section II.3: perturbation vectors, the step-level tangent map, growth rates.

The perturbation du = ({dr_i}, {dv_i}) has 4N components over the N mobile disks, stored in the
same (N, 2) layout as positions and velocities (walls are prescribed and carry none).  It is
advanced by the exact Jacobian of the engine's velocity-Verlet step (see
:mod:`granchaos.kernels.integrate`) in the same compiled pass as the state.

Metric.  Norms |du| are taken in reduced units, positions in d_s and velocities in sqrt(g d_s):
|du|^2 = sum_i |dr_i|^2 + |dv_i|^2.  Local (finite-time) exponents depend on this choice of metric;
the global exponent (the long-time limit) does not.  The local exponent is reported in 1/s.
With ``model.rotation`` the tangent also carries d omega_i and the metric adds (d_i/2)^2 d omega_i^2
(the rim-speed perturbation); with ``model.friction = "spring"`` it carries d xi per contact,
which is renormalised with the vector but not part of the norm (docs/friction.md).

Growth rate (Section II.3): lambda(t) = (1/dt) ln(|du(t)| / |du(t - dt)|), both norms restricted to
the mobile disks that are not rattlers at step t (a rattler has 0 or 1 contacts, wall contacts
included); the whole vector is renormalised to unit norm after every step, so it can neither
overflow nor underflow.

Spectrum (beyond the paper): :func:`lyapunov_spectrum` advances k vectors with the same exact
tangent map and re-orthonormalises them by QR every ``qr_every`` steps; the local exponents are
ln(R_qq) / (qr_every dt) in the same reduced metric over all mobile disks (no rattler exclusion).
Vector 0 starts as the paper's perturbation, so lambda_1 is the full-norm counterpart of the
paper's lambda(t); both are recorded (docs/lyapunov.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .stepping import (CHUNK_STEPS, State, StepRecord, Tangent, TangentSet, advance, advance_k,
                        zero_tangent)
from .seeds import child_seed
from .units import ReducedModel


def random_perturbation(state: State, rng: np.random.Generator, fraction: float = 0.1) -> Tangent:
    """The paper's initial perturbation: each of the 4N components is non-zero with probability
    `fraction` (0.1 in the paper), with a value uniform in [-1, 1]; then normalised to |du| = 1.

    The stored-force perturbation starts at zero: the perturbation is applied to the positions and
    velocities of the state as stored, and the tangent of the force follows from the next step.
    Returns a Tangent with (M, 2) arrays whose wall rows are zero (reduced units).
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction = {fraction} must lie in (0, 1]")
    n = state.n_mobile
    tangent = zero_tangent(state)
    while True:
        comps = rng.uniform(-1.0, 1.0, size=(n, 4)) * (rng.random((n, 4)) < fraction)
        if np.any(comps):
            break
    tangent.dpos[:n] = comps[:, :2]
    tangent.dvel[:n] = comps[:, 2:]
    norm = perturbation_norm(tangent, n)
    tangent.dpos /= norm
    tangent.dvel /= norm
    return tangent


def perturbation_norm(tangent: Tangent, n_mobile: int, include=None) -> float:
    """|du| over mobile disks (or the subset where the boolean mask `include` (N,) is True)."""
    sq = np.sum(tangent.dpos[:n_mobile] ** 2 + tangent.dvel[:n_mobile] ** 2, axis=1)
    if include is not None:
        sq = sq[np.asarray(include, bool)]
    return float(np.sqrt(sq.sum()))


def disk_weights(tangent: Tangent, n_mobile: int) -> np.ndarray:
    """w_i = (|dr_i|^2 + |dv_i|^2) / sum_j (...) over the mobile disks (N,) [1], reduced metric;
    they sum to 1 (all NaN for a zero vector)."""
    sq = np.sum(tangent.dpos[:n_mobile] ** 2 + tangent.dvel[:n_mobile] ** 2, axis=1)
    total = sq.sum()
    return sq / total if total > 0 else np.full(n_mobile, np.nan)


def participation_ratio(weights: np.ndarray) -> float:
    """PR = (sum w_i)^2 / (N sum w_i^2) [1]: 1 for uniform weights, 1/N for one disk."""
    w = np.asarray(weights, float)
    return float(w.sum() ** 2 / (w.size * np.sum(w * w)))


def localisation(state: State, tangent: Tangent) -> dict:
    """Where the (first) tangent vector lives at this step: "weights" w_i (N,) [1], and the
    Spearman rank correlations of w_i with the disk speed |v_i| ("spearman_speed") and with the
    disk's number of contacts, walls included ("spearman_contacts") (NaN when undefined)."""
    from scipy.stats import spearmanr

    n = state.n_mobile
    w = disk_weights(tangent, n)
    speed = np.hypot(state.vel[:n, 0], state.vel[:n, 1])
    contacts = state.ncontact[:n].astype(float)

    def rho(a, b):
        if not (np.all(np.isfinite(a)) and np.ptp(a) > 0 and np.ptp(b) > 0):
            return float("nan")
        return float(spearmanr(a, b).statistic)

    return {"weights": w, "spearman_speed": rho(w, speed), "spearman_contacts": rho(w, contacts)}


def rattler_mask(state: State) -> np.ndarray:
    """Mobile disks (N,) bool with 0 or 1 contacts (walls included) at the state's last step."""
    return state.ncontact[: state.n_mobile] <= 1


def tangent_step(state: State, tangent: Tangent, model: ReducedModel, omega: float | None = None,
                 nsteps: int = 1, renormalize: bool = False) -> tuple[State, Tangent, StepRecord]:
    """The step-level tangent map: (state, du) -> (state', du') after nsteps engine steps.

    Returns new objects (inputs are not modified) and the per-step record.  With renormalize False
    (default) du' is exactly the Jacobian of the nsteps-step map applied to du; with True it is
    rescaled to unit norm after every step, as in production runs.  omega [rad per sqrt(d_s/g)]
    defaults to the state's current drum angular velocity.
    """
    s = state.copy()
    t = tangent.copy()
    rec = advance(s, model, nsteps, s.omega if omega is None else omega, t, renormalize=renormalize)
    return s, t, rec


# ---------------------------------------------------------------------------------------------
# k vectors: the local Lyapunov spectrum by QR re-orthonormalisation
# ---------------------------------------------------------------------------------------------


def random_tangent_set(state: State, rng: np.random.Generator, k: int,
                       fraction: float = 0.1) -> TangentSet:
    """k orthonormal tangent vectors: vector 0 is the paper's perturbation (drawn first from rng,
    so it equals :func:`random_perturbation` with the same generator), vectors 1..k-1 are
    Gaussian; then orthonormalised by QR in the reduced metric (arrays (k, M, 2), reduced units).
    """
    from .kernels.spectrum import qr_orthonormalize

    k = int(k)
    n = state.n_mobile
    if not 1 <= k <= 4 * n:
        raise ValueError(f"vectors = {k} must lie in 1..4N = {4 * n}")
    first = random_perturbation(state, rng, fraction)
    shape = (k,) + state.pos.shape
    out = TangentSet(np.zeros(shape), np.zeros(shape), np.zeros(shape))
    out.dpos[0], out.dvel[0] = first.dpos, first.dvel
    if k > 1:
        out.dpos[1:, :n] = rng.standard_normal((k - 1, n, 2))
        out.dvel[1:, :n] = rng.standard_normal((k - 1, n, 2))
    qr_orthonormalize(out.dpos, out.dvel, out.dforce, n, np.zeros(k))
    return out


def basis_tangent_set(state: State) -> TangentSet:
    """All 4N unit vectors of the mobile disks' (dr, dv), in the order dr_0x, dr_0y, dv_0x,
    dv_0y, dr_1x, ... (arrays (4N, M, 2)): the full spectrum from the identity."""
    n = state.n_mobile
    shape = (4 * n,) + state.pos.shape
    out = TangentSet(np.zeros(shape), np.zeros(shape), np.zeros(shape))
    for i in range(n):
        for c in range(2):
            out.dpos[4 * i + c, i, c] = 1.0
            out.dvel[4 * i + 2 + c, i, c] = 1.0
    return out


@dataclass
class Spectrum:
    """Local Lyapunov spectrum of a run, SI units.

    t (K,) [s] end time of each step; local (K, k) [1/s] the local exponents ln(R_qq)/(m dt) on
    the steps that end with a QR decomposition (every m = qr_every steps; NaN on the others);
    lam (K,) [1/s] the paper's growth rate of vector 0 over non-rattlers (Section II.3);
    V (K,) [m/s] the global speed.  :attr:`exponents` are the time averages over the run.
    """

    t: np.ndarray
    local: np.ndarray
    lam: np.ndarray
    V: np.ndarray
    qr_every: int

    @property
    def exponents(self) -> np.ndarray:
        """Time averages of the local exponents over the run, (k,) [1/s]."""
        return np.nanmean(self.local, axis=0)

    def running_average(self) -> np.ndarray:
        """Running time averages of the local exponents, (K, k) [1/s] (NaN before the first QR)."""
        finite = np.isfinite(self.local)
        sums = np.cumsum(np.where(finite, self.local, 0.0), axis=0)
        counts = np.cumsum(finite, axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def lyapunov_spectrum(sim, k: int | None = None, duration: float | None = None, *,
                      steps: int | None = None, rotating: bool = True, qr_every: int = 1,
                      tangents: TangentSet | None = None) -> tuple[Spectrum, TangentSet]:
    """The local Lyapunov spectrum of a :class:`granchaos.Simulation` over `duration` [s] (or
    `steps`), the drum turning or at rest (in the manner of ChaosTools.jl's lyapunovspectrum).

    Starts from `tangents` if given (continued in place), else from k vectors drawn by
    :func:`random_tangent_set` from child 1 of the simulation's seed (vector 0 is then the
    paper's perturbation of :meth:`Simulation.init_perturbation`).  The state advances in place.
    Returns the Spectrum (SI) and the tangent set, ready to continue.
    """
    if (duration is None) == (steps is None):
        raise ValueError("give exactly one of duration (s) or steps")
    n = sim.steps_for(duration) if steps is None else int(steps)
    if n < 0:
        raise ValueError(f"steps = {n} must be >= 0")
    if tangents is None:
        if k is None:
            raise ValueError("give the number of vectors k or a TangentSet")
        if sim.seed is None:
            raise ValueError("this simulation has no seed; pass tangents=")
        rng = np.random.default_rng(child_seed(sim.seed, 1))
        tangents = random_tangent_set(sim.state, rng, k, sim.config.protocol.perturbation_fraction)
    model = sim.model
    u = model.units
    omega = model.omega if rotating else 0.0
    local = np.empty((n, tangents.k))
    lam = np.empty(n)
    speed = np.empty(n)
    done = 0
    while done < n:
        m = min(CHUNK_STEPS, n - done)
        part = advance_k(sim.state, model, m, omega, tangents, qr_every,
                         overlap_limit=sim.config.model.overlap_limit)
        local[done:done + m] = part.local
        lam[done:done + m] = part.lam
        speed[done:done + m] = part.speed
        done += m
    t = u.to_si(np.arange(1, n + 1) * model.dt, "time")
    return Spectrum(t, u.to_si(local, "rate"), u.to_si(lam, "rate"), u.to_si(speed, "velocity"),
                    int(qr_every)), tangents
