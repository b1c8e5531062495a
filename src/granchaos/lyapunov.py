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
"""
from __future__ import annotations

import numpy as np

from .integrate import State, StepRecord, Tangent, advance, zero_tangent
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
