"""k tangent vectors advanced in one compiled pass with the state, re-orthonormalised by QR.

The run loop :func:`run_steps_k` is :func:`granchaos.kernels.integrate.run_steps` with K tangent
vectors instead of one: the same LAMMPS ``fix nve`` form of velocity Verlet for the state, the
exact Jacobian of that step for every vector (dv' = dv + (dt/2) dF/m, dr' = dr + dt dv',
dF' = J_r dr' + J_v dv', dv'' = dv' + (dt/2) dF'/m), and every ``qr_every`` steps a QR
decomposition of the K vectors by modified Gram-Schmidt (Benettin et al. 1980; Shimada & Nagashima
1979).  The local exponents are lambda_q = ln(R_qq) / (qr_every dt) in reduced units.

Coordinates and metric.  The QR acts on the 4N components (dr_i, dv_i) of the mobile disks with
the reduced metric |du|^2 = sum_i |dr_i|^2 + |dv_i|^2 (the metric of Section II.3, without rattler
exclusion).  The stored-force perturbation dF is a linear function of (dr, dv) (the step map is
a map of (r, v) once F is slaved to them), so it is carried along with the same linear
combinations and never enters an inner product.

Pair Jacobian.  With n = r_ij/|r_ij|, t = (-n_y, n_x) and the projections A = n.dr, B = t.dr,
C = n.dv, D = t.dv of a pair's relative perturbation, the JVP of Eq. (1) (kernels/contact.py) is

    d f_ij = (aA A + aB B + aC C) n + (bA A + bB B + bC C + bD D) t

with, in the viscous branch, aA = -k_n, aB = (-gamma_n v_t - f_t)/|r|, aC = -gamma_n, bA = bC = 0,
bB = (gamma_t v_n + f_n)/|r|, bD = -gamma_t; in the Coulomb branch (c = -mu sign(f_n) sign(v_t))
the a's are the same and bA = -c k_n, bB = (f_n - c gamma_n v_t)/|r|, bC = -c gamma_n, bD = 0.
These eight numbers are computed once per pair and applied to the K vectors.

Everything is in reduced units.  Disk layout: mobile disks 0..n_mobile-1, walls n_mobile..M-1.
Tangent arrays are (K, M, 2), one (M, 2) vector per row, wall rows zero.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import VISCOUS, COULOMB
from .integrate import (P_DT, P_G, P_GN, P_GT, P_KN, P_MU, P_OVERLAP, P_SKIN, STATUS_NAN,
                        STATUS_OK, STATUS_OVERLAP, first_bad_disk, growth_rate,
                        participation_ratio, place_walls_rotated, walls_moved)
from .neighbors import build_pairs


@njit(cache=True, inline="always", error_model="numpy")
def pair_linearization(rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu, coef):
    """Eq. (1) force on i from j and the coefficients of its Jacobian (see module docstring).

    coef (10,) receives (n_x, n_y, aA, aB, aC, bA, bB, bC, bD, unused).  Returns
    (fx, fy, delta, branch) as :func:`granchaos.kernels.contact.pair_force`.
    """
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
    coef[0] = nx
    coef[1] = ny
    coef[2] = -kn
    coef[4] = -gamma_n
    if gamma_t * abs(vt) <= cap:
        ft = -gamma_t * vt
        branch = VISCOUS
        coef[5] = 0.0
        coef[6] = (gamma_t * vn + fn) / dist
        coef[7] = 0.0
        coef[8] = -gamma_t
    else:
        sign_vt = 1.0 if vt > 0.0 else -1.0
        sign_fn = 1.0 if fn > 0.0 else -1.0
        ft = -cap * sign_vt
        branch = COULOMB
        c = -mu * sign_fn * sign_vt
        coef[5] = -c * kn
        coef[6] = (fn - c * gamma_n * vt) / dist
        coef[7] = -c * gamma_n
        coef[8] = 0.0
    coef[3] = (-gamma_n * vt - ft) / dist
    return fn * nx - ft * ny, fn * ny + ft * nx, delta, branch


@njit(cache=True, inline="always")
def apply_linearization(coef, drx, dry, dvx, dvy):
    """The tangent force (dfx, dfy) of one pair along its relative perturbation (dr, dv)."""
    nx = coef[0]
    ny = coef[1]
    a_ = drx * nx + dry * ny
    b_ = -drx * ny + dry * nx
    c_ = dvx * nx + dvy * ny
    d_ = -dvx * ny + dvy * nx
    d_normal = coef[2] * a_ + coef[3] * b_ + coef[4] * c_
    d_tangent = coef[5] * a_ + coef[6] * b_ + coef[7] * c_ + coef[8] * d_
    return d_normal * nx - d_tangent * ny, d_normal * ny + d_tangent * nx


@njit(cache=True, error_model="numpy")
def accumulate_forces_k(pos, vel, dpos, dvel, diam, pairs, npairs, kn, gamma_n, gamma_t, mu,
                        force, dforce, ncontact):
    """Contact forces (M, 2) and the tangent forces dforce (K, M, 2) of K vectors (K, M, 2).

    Returns (largest overlap, its disk i, its disk j, number of contacts), as
    :func:`granchaos.kernels.contact.accumulate_forces`.
    """
    nvec = dpos.shape[0]
    p = pos.reshape(pos.size)
    v = vel.reshape(vel.size)
    f = force.reshape(force.size)
    pr = pairs.reshape(pairs.size)
    m2 = pos.size
    dp = dpos.reshape(nvec, m2)
    dv = dvel.reshape(nvec, m2)
    df = dforce.reshape(nvec, m2)
    f[:] = 0.0
    df[:, :] = 0.0
    ncontact[:] = 0
    coef = np.zeros(10)
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    for k in range(npairs):
        i = np.uint64(pr[2 * k])
        j = np.uint64(pr[2 * k + 1])
        xi = 2 * i
        xj = 2 * j
        fx, fy, delta, branch = pair_linearization(
            p[xi] - p[xj], p[xi + 1] - p[xj + 1], v[xi] - v[xj], v[xi + 1] - v[xj + 1],
            0.5 * (diam[i] + diam[j]), kn, gamma_n, gamma_t, mu, coef)
        if branch == 0:
            continue
        f[xi] += fx
        f[xi + 1] += fy
        f[xj] -= fx
        f[xj + 1] -= fy
        for q in range(nvec):
            dfx, dfy = apply_linearization(coef, dp[q, xi] - dp[q, xj],
                                           dp[q, xi + 1] - dp[q, xj + 1],
                                           dv[q, xi] - dv[q, xj], dv[q, xi + 1] - dv[q, xj + 1])
            df[q, xi] += dfx
            df[q, xi + 1] += dfy
            df[q, xj] -= dfx
            df[q, xj + 1] -= dfy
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
def qr_orthonormalize(dpos, dvel, dforce, n_mobile, log_r):
    """Modified Gram-Schmidt on the K vectors' (dr, dv) components of the mobile disks.

    dforce is transformed with the same coefficients.  log_r (K,) receives ln R_qq (ln 0 = -inf
    when a vector is dependent on the previous ones or zero; it is then left at zero).
    """
    nvec = dpos.shape[0]
    m2 = dpos.shape[1] * 2
    n2 = 2 * n_mobile
    dp = dpos.reshape(nvec, m2)
    dv = dvel.reshape(nvec, m2)
    df = dforce.reshape(nvec, m2)
    for q in range(nvec):
        for s in range(q):
            r = 0.0
            for c in range(n2):
                r += dp[q, c] * dp[s, c] + dv[q, c] * dv[s, c]
            for c in range(n2):
                dp[q, c] -= r * dp[s, c]
                dv[q, c] -= r * dv[s, c]
                df[q, c] -= r * df[s, c]
        sq = 0.0
        for c in range(n2):
            sq += dp[q, c] * dp[q, c] + dv[q, c] * dv[q, c]
        norm = math.sqrt(sq)
        log_r[q] = math.log(norm) if norm > 0.0 else -math.inf
        if norm > 0.0:
            inv = 1.0 / norm
            for c in range(n2):
                dp[q, c] *= inv
                dv[q, c] *= inv
                df[q, c] *= inv


@njit(cache=True, error_model="numpy")
def run_steps_k(pos, vel, force, dpos, dvel, dforce, diam, is_wall, inv_mass, n_mobile,
                wall_radius, wall_phase, center, theta_start, omega, segment_step, prm,
                pairs, npairs, pos_at_build, nsteps, qr_every, qr_phase,
                out_speed, out_contacts, out_lambda, out_rattlers, out_overlap, out_local,
                ncontact, metric, out_pr, out_lambda_all, out_lambda_si):
    """Advance the state and K tangent vectors (K, M, 2) by nsteps; QR every qr_every steps.

    Arguments as :func:`granchaos.kernels.integrate.run_steps`; qr_phase is the number of steps
    since the last QR when the call starts (so a run split into calls orthonormalises on the same
    steps).  Outputs (nsteps,) as run_steps, with out_lambda the growth rate of vector 0 over
    the non-rattlers (Section II.3's lambda, reduced units), and out_local (nsteps, K) the local
    exponents ln(R_qq) / (qr_every dt) on the steps that end with a QR, NaN on the others.
    metric, out_pr, out_lambda_all, out_lambda_si: as run_steps, for vector 0.

    Returns (status, steps_done, bad_disk, other_disk, pairs, npairs, n_rebuilds, qr_phase).
    """
    dt = prm[P_DT]
    g = prm[P_G]
    skin = prm[P_SKIN]
    limit = 0.25 * skin * skin
    half = 0.5 * dt
    nvec = dpos.shape[0]
    m2 = pos.size
    before = np.zeros(n_mobile)
    before_si = np.zeros(n_mobile)
    w_r = metric[0]
    w_v = metric[1]
    log_r = np.zeros(nvec)
    n_rebuilds = 0
    cos_phase = np.cos(wall_phase)
    sin_phase = np.sin(wall_phase)
    p = pos.reshape(m2)
    v = vel.reshape(m2)
    f = force.reshape(m2)
    pb = pos_at_build.reshape(m2)
    dp = dpos.reshape(nvec, m2)
    dv = dvel.reshape(nvec, m2)
    df = dforce.reshape(nvec, m2)
    n_wall = wall_radius.shape[0]
    rate = 1.0 / (qr_every * dt)
    for k in range(nsteps):
        moved = False
        for ii in range(n_mobile):
            i = np.uint64(ii)
            x = 2 * i
            w = half * inv_mass[i]
            v[x] += w * f[x]
            v[x + 1] += w * f[x + 1] - half * g
            p[x] += dt * v[x]
            p[x + 1] += dt * v[x + 1]
            ex = p[x] - pb[x]
            ey = p[x + 1] - pb[x + 1]
            if ex * ex + ey * ey > limit:
                moved = True
            before[i] = dp[0, x] ** 2 + dp[0, x + 1] ** 2 + dv[0, x] ** 2 + dv[0, x + 1] ** 2
            before_si[i] = (w_r * (dp[0, x] ** 2 + dp[0, x + 1] ** 2)
                            + w_v * (dv[0, x] ** 2 + dv[0, x + 1] ** 2))
            for q in range(nvec):
                dv[q, x] += w * df[q, x]
                dv[q, x + 1] += w * df[q, x + 1]
                dp[q, x] += dt * dv[q, x]
                dp[q, x + 1] += dt * dv[q, x + 1]
        theta = theta_start + omega * dt * (segment_step + k + 1)
        place_walls_rotated(pos, vel, n_mobile, wall_radius, cos_phase, sin_phase, center, theta,
                            omega)
        if not moved:
            moved = walls_moved(p, pb, n_mobile, n_wall, limit)
        if moved:
            pairs, npairs = build_pairs(pos, diam, is_wall, skin, pairs)
            pos_at_build[:, :] = pos
            n_rebuilds += 1
        worst, wi, wj, contacts = accumulate_forces_k(pos, vel, dpos, dvel, diam, pairs, npairs,
                                                      prm[P_KN], prm[P_GN], prm[P_GT], prm[P_MU],
                                                      force, dforce, ncontact)
        v2 = 0.0
        rattlers = 0
        num = 0.0
        den = 0.0
        total = 0.0
        total2 = 0.0
        den_all = 0.0
        num_si = 0.0
        den_si = 0.0
        for ii in range(n_mobile):
            i = np.uint64(ii)
            x = 2 * i
            w = half * inv_mass[i]
            v[x] += w * f[x]
            v[x + 1] += w * f[x + 1] - half * g
            v2 += v[x] ** 2 + v[x + 1] ** 2
            if ncontact[i] <= 1:
                rattlers += 1
            for q in range(nvec):
                dv[q, x] += w * df[q, x]
                dv[q, x + 1] += w * df[q, x + 1]
            sq = dp[0, x] ** 2 + dp[0, x + 1] ** 2 + dv[0, x] ** 2 + dv[0, x + 1] ** 2
            total += sq
            total2 += sq * sq
            den_all += before[i]
            if ncontact[i] > 1:
                num += sq
                den += before[i]
                num_si += (w_r * (dp[0, x] ** 2 + dp[0, x + 1] ** 2)
                           + w_v * (dv[0, x] ** 2 + dv[0, x + 1] ** 2))
                den_si += before_si[i]
        out_speed[k] = math.sqrt(v2)
        out_contacts[k] = contacts
        out_rattlers[k] = rattlers
        out_overlap[k] = worst
        out_lambda[k] = growth_rate(num, den, dt)
        out_pr[k] = participation_ratio(total, total2, n_mobile)
        out_lambda_all[k] = growth_rate(total, den_all, dt)
        out_lambda_si[k] = growth_rate(num_si, den_si, dt)
        qr_phase += 1
        if qr_phase == qr_every:
            qr_orthonormalize(dpos, dvel, dforce, n_mobile, log_r)
            for q in range(nvec):
                out_local[k, q] = log_r[q] * rate
            qr_phase = 0
        else:
            for q in range(nvec):
                out_local[k, q] = math.nan
        if not math.isfinite(v2):
            return (STATUS_NAN, k, first_bad_disk(pos, vel, n_mobile), -1, pairs, npairs,
                    n_rebuilds, qr_phase)
        if worst > prm[P_OVERLAP]:
            return STATUS_OVERLAP, k, wi, wj, pairs, npairs, n_rebuilds, qr_phase
    return STATUS_OK, nsteps, -1, -1, pairs, npairs, n_rebuilds, qr_phase
