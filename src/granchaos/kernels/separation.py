"""The per-disk arithmetic of the finite-perturbation copies (granchaos.finite_lyapunov):
the separation of a copy from the reference and its rescaling back towards it.

Each value is the IEEE operations of the NumPy expressions these replace, in their order
(``np.sum(dr * dr, axis=1) + np.sum(dv * dv, axis=1)``, a row sum of two being one addition;
``b + f (a - b)``), so results are bitwise those; what is saved is NumPy's per-call overhead on
(N, 2) arrays, paid eight or sixteen times per renormalisation.  Reduced units.
"""
from __future__ import annotations

from numba import njit


@njit(cache=True)
def separation_rows(cpos, cvel, rpos, rvel, n, out):
    """out[i] = (dx^2 + dy^2) + (dvx^2 + dvy^2) for the mobile disks i < n of a copy (cpos, cvel
    (M, 2)) against the reference (rpos, rvel): the squared separation per disk [reduced]."""
    for i in range(n):
        dx = cpos[i, 0] - rpos[i, 0]
        dy = cpos[i, 1] - rpos[i, 1]
        ex = cvel[i, 0] - rvel[i, 0]
        ey = cvel[i, 1] - rvel[i, 1]
        out[i] = (dx * dx + dy * dy) + (ex * ex + ey * ey)


@njit(cache=True)
def add_spin_rows(cspin, rspin, weight, n, out):
    """out[i] += weight[i] (omega'_i - omega_i)^2 for i < n: the rim-speed term of the rotating
    model's norm (weight = (d_i/2)^2 [d_s^2])."""
    for i in range(n):
        dw = cspin[i] - rspin[i]
        out[i] = out[i] + weight[i] * dw * dw


@njit(cache=True)
def rescale_rows(a, b, n, factor):
    """a[i, :] = b[i, :] + factor (a[i, :] - b[i, :]) for the rows i < n of (M, 2) arrays, in
    place: a copy's positions, velocities or stored forces put back towards the reference's."""
    for i in range(n):
        a[i, 0] = b[i, 0] + factor * (a[i, 0] - b[i, 0])
        a[i, 1] = b[i, 1] + factor * (a[i, 1] - b[i, 1])


@njit(cache=True)
def rescale_values(a, b, n, factor):
    """a[i] = b[i] + factor (a[i] - b[i]) for i < n of (M,) arrays, in place (spins, torques)."""
    for i in range(n):
        a[i] = b[i] + factor * (a[i] - b[i])
