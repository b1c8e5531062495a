"""Eq. (1) of the paper for one pair of disks, and its tangent map; compiled with Numba.

All quantities are in reduced units.  In two dimensions the unit normal n = r_ij/|r_ij| and the unit
tangent t = (-n_y, n_x) span the plane, so Eq. (1) reads, with v = v_i - v_j, v_n = v.n, v_t = v.t:

    f_n = -k_n delta - gamma_n v_n                          (signed normal force, n direction)
    f_t = -gamma_t v_t             if gamma_t |v_t| <= mu |f_n|   (viscous branch)
    f_t = -mu |f_n| sign(v_t)      otherwise                      (Coulomb branch)
    f_ij = f_n n + f_t t    for delta = |r_ij| - (d_i + d_j)/2 <= 0, else 0.

|f_n| is the magnitude of the whole normal force (elastic + viscous, not clamped), and f_t = 0 at
v_t = 0, as Eq. (1) demands.  The tangent map uses dn = a t, dt = -a n with a = (t.dr)/|r|:

    d f_ij = (d f_n - a f_t) n + (d f_t + a f_n) t,
    d f_n = -k_n (n.dr) - gamma_n (n.dv + a v_t),      d v_t = t.dv - a v_n,
    d f_t = -gamma_t d v_t  (viscous),   -mu sign(f_n) sign(v_t) d f_n  (Coulomb).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

VISCOUS = 1
COULOMB = 2

# Unsigned index constants.  Numba types uint64 op int (an int literal is int64) as int64, and
# indexing with an int64 carries the negative-index wrap-around; uint64 op uint64 stays uint64.
U1 = np.uint64(1)
U2 = np.uint64(2)


@njit(cache=True, inline="always")
def pair_indices(pairs_flat, kk):
    """Disks (i, j) of Verlet pair kk and their x offsets (2 i, 2 j) into flat (2M,) arrays, all
    uint64 (see :func:`_flat` for why the index arithmetic must stay unsigned)."""
    k = np.uint64(kk)
    i = np.uint64(pairs_flat[U2 * k])
    j = np.uint64(pairs_flat[U2 * k + U1])
    return i, j, U2 * i, U2 * j


@njit(cache=True, inline="always")
def pair_frame(rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu):
    """The per-pair quantities of Eq. (1) that its force and its tangent map share.

    rx, ry = r_i - r_j; vx, vy = v_i - v_j; contact_distance = (d_i + d_j)/2.  Returns
    (dist, delta, nx, ny, vn, vt, fn, ft, c_ft, branch): |r_ij|, the overlap delta, the unit
    normal, the normal and tangential relative speeds, the normal and tangential forces of the
    module docstring, the slope c_ft of d f_t (d f_t = c_ft d v_t in the viscous branch, c_ft d f_n
    in the Coulomb branch) and the branch, 0 (no contact: only dist and delta are meaningful),
    VISCOUS or COULOMB.
    """
    dist = math.sqrt(rx * rx + ry * ry)
    delta = dist - contact_distance
    if delta > 0.0:
        return dist, delta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0
    nx = rx / dist
    ny = ry / dist
    vn = vx * nx + vy * ny
    vt = -vx * ny + vy * nx
    fn = -kn * delta - gamma_n * vn
    cap = mu * abs(fn)
    if gamma_t * abs(vt) <= cap:
        return dist, delta, nx, ny, vn, vt, fn, -gamma_t * vt, -gamma_t, VISCOUS
    sign_vt = 1.0 if vt > 0.0 else -1.0
    sign_fn = 1.0 if fn > 0.0 else -1.0
    ft = -cap if vt > 0.0 else cap  # = -cap sign(v_t), bitwise
    return dist, delta, nx, ny, vn, vt, fn, ft, -mu * sign_fn * sign_vt, COULOMB


@njit(cache=True, inline="always")
def frame_force(nx, ny, fn, ft):
    """The pair force f_n n + f_t t on disk i, as (fx, fy)."""
    return fn * nx - ft * ny, fn * ny + ft * nx


@njit(cache=True, inline="always")
def tangent_force(drx, dry, dvx, dvy, dist, nx, ny, vn, vt, fn, ft, c_ft, viscous, kn, gamma_n):
    """Directional derivative (dfx, dfy) of the pair force along (dr_ij, dv_ij) (module
    docstring), from the quantities of :func:`pair_frame` (viscous: its branch is VISCOUS).
    Written with + - * / and unary minus only, so dr, dv may be SIMD lanes of several tangent
    vectors (kernels/simd.py), each lane computed by exactly the scalar IEEE operations."""
    a = (-drx * ny + dry * nx) / dist
    d_delta = drx * nx + dry * ny
    d_vn = dvx * nx + dvy * ny + a * vt
    d_vt = -dvx * ny + dvy * nx - a * vn
    d_fn = -kn * d_delta - gamma_n * d_vn
    d_ft = c_ft * d_vt if viscous else c_ft * d_fn
    d_normal = d_fn - a * ft
    d_tangent = d_ft + a * fn
    return d_normal * nx - d_tangent * ny, d_normal * ny + d_tangent * nx


@njit(cache=True, inline="always")
def pair_force(rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu):
    """Force (fx, fy) of Eq. (1) on disk i from disk j, the overlap delta and the branch.

    rx, ry = r_i - r_j; vx, vy = v_i - v_j; contact_distance = (d_i + d_j)/2.  Returns
    (fx, fy, delta, branch) with branch 0 (no contact), VISCOUS or COULOMB.
    """
    # written out rather than from pair_frame: measured 5-7 % faster in the state-only pair loop
    # (same values bitwise; LLVM keeps the branches instead of selects)
    dist = math.sqrt(rx * rx + ry * ry)
    delta = dist - contact_distance
    if delta > 0.0:
        return 0.0, 0.0, delta, 0
    nx = rx / dist
    ny = ry / dist
    vn = vx * nx + vy * ny
    vt = -vx * ny + vy * nx
    fn = -kn * delta - gamma_n * vn
    cap = mu * abs(fn)
    if gamma_t * abs(vt) <= cap:
        ft = -gamma_t * vt
        branch = VISCOUS
    else:
        ft = -cap if vt > 0.0 else cap
        branch = COULOMB
    return fn * nx - ft * ny, fn * ny + ft * nx, delta, branch


@njit(cache=True, inline="always")
def pair_force_jvp(rx, ry, vx, vy, drx, dry, dvx, dvy, contact_distance, kn, gamma_n, gamma_t, mu):
    """Eq. (1) force on i and its directional derivative along (dr_ij, dv_ij).

    Returns (fx, fy, dfx, dfy, delta, branch); see the module docstring for the formulae.
    """
    dist, delta, nx, ny, vn, vt, fn, ft, c_ft, branch = pair_frame(
        rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu)
    if branch == 0:
        return 0.0, 0.0, 0.0, 0.0, delta, 0
    fx, fy = frame_force(nx, ny, fn, ft)
    dfx, dfy = tangent_force(drx, dry, dvx, dvy, dist, nx, ny, vn, vt, fn, ft, c_ft,
                             branch == VISCOUS, kn, gamma_n)
    return fx, fy, dfx, dfy, delta, branch


@njit(cache=True, error_model="numpy")
def accumulate_forces(pos, vel, diam, pairs, npairs, kn, gamma_n, gamma_t, mu, force, ncontact):
    """Sum Eq. (1) over the pair list into force (M, 2) and per-disk contact counts ncontact (M,).

    Each pair is computed once and applied to both disks (Newton's third law).  Arrays are
    overwritten.  Returns (largest overlap -delta/min(d_i, d_j), its disk i, its disk j, number of
    contacts).  See :func:`_flat` for the indexing.
    """
    p, v, f, pr = _flat(pos), _flat(vel), _flat(force), _flat(pairs)
    f[:] = 0.0
    ncontact[:] = 0
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    for kk in range(npairs):
        i, j, xi, xj = pair_indices(pr, kk)
        fx, fy, delta, branch = pair_force(
            p[xi] - p[xj], p[xi + U1] - p[xj + U1], v[xi] - v[xj], v[xi + U1] - v[xj + U1],
            0.5 * (diam[i] + diam[j]), kn, gamma_n, gamma_t, mu)
        if branch == 0:
            continue
        f[xi] += fx
        f[xi + U1] += fy
        f[xj] -= fx
        f[xj + U1] -= fy
        ncontact[i] += 1
        ncontact[j] += 1
        contacts += 1
        overlap = -delta / min(diam[i], diam[j])
        if overlap > worst:
            worst = overlap
            wi = np.int64(i)
            wj = np.int64(j)
    return worst, wi, wj, contacts


@njit(cache=True, error_model="numpy")
def accumulate_forces_jvp(pos, vel, dpos, dvel, diam, pairs, npairs, kn, gamma_n, gamma_t, mu,
                          force, dforce, ncontact, branch_count):
    """As :func:`accumulate_forces`, plus the tangent force dforce (M, 2) along (dpos, dvel).

    branch_count (3,) receives the number of pairs out of contact, viscous and Coulomb.
    """
    p, v, dp, dv, pr = _flat(pos), _flat(vel), _flat(dpos), _flat(dvel), _flat(pairs)
    f, df = _flat(force), _flat(dforce)
    f[:] = 0.0
    df[:] = 0.0
    ncontact[:] = 0
    n_open = 0
    n_viscous = 0
    n_coulomb = 0
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    for kk in range(npairs):
        i, j, xi, xj = pair_indices(pr, kk)
        fx, fy, dfx, dfy, delta, branch = pair_force_jvp(
            p[xi] - p[xj], p[xi + U1] - p[xj + U1], v[xi] - v[xj], v[xi + U1] - v[xj + U1],
            dp[xi] - dp[xj], dp[xi + U1] - dp[xj + U1], dv[xi] - dv[xj], dv[xi + U1] - dv[xj + U1],
            0.5 * (diam[i] + diam[j]), kn, gamma_n, gamma_t, mu)
        if branch == 0:
            n_open += 1
            continue
        if branch == VISCOUS:
            n_viscous += 1
        else:
            n_coulomb += 1
        f[xi] += fx
        f[xi + U1] += fy
        f[xj] -= fx
        f[xj + U1] -= fy
        df[xi] += dfx
        df[xi + U1] += dfy
        df[xj] -= dfx
        df[xj + U1] -= dfy
        ncontact[i] += 1
        ncontact[j] += 1
        contacts += 1
        overlap = -delta / min(diam[i], diam[j])
        if overlap > worst:
            worst = overlap
            wi = np.int64(i)
            wj = np.int64(j)
    branch_count[0] = n_open
    branch_count[1] = n_viscous
    branch_count[2] = n_coulomb
    return worst, wi, wj, contacts


@njit(cache=True, inline="always")
def _flat(a):
    """A C-contiguous (M, 2) array as a flat (2M,) view.

    The pair loops index flat views with unsigned indices: Numba then emits neither the
    negative-index wrap-around nor the stride arithmetic of 2-D indexing (about 10 % of the
    loop).  The arithmetic is unchanged, so results are bitwise those of 2-D indexing.  The
    index arithmetic must stay uint64 throughout (:data:`U1`, :data:`U2`): ``2 * i`` or
    ``i + 1`` with i uint64 is int64 in Numba, and a pair index loaded from memory is not known
    to be non-negative, so the wrap-around would come back (about 12 % of the pair loop).
    """
    return a.reshape(a.size)
