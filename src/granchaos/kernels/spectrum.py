"""k tangent vectors advanced in one compiled pass with the state, re-orthonormalised by QR.

The run loop :func:`run_steps_k` is :func:`granchaos.kernels.integrate.run_steps` with K tangent
vectors instead of one: the same LAMMPS ``fix nve`` form of velocity Verlet for the state, the
exact Jacobian of that step for every vector (dv' = dv + (dt/2) dF/m, dr' = dr + dt dv',
dF' = J_r dr' + J_v dv', dv'' = dv' + (dt/2) dF'/m), and every ``qr_every`` steps a QR
decomposition of the K vectors (Benettin et al. 1980; Shimada & Nagashima 1979).  The local
exponents are lambda_q = ln(R_qq) / (qr_every dt) in reduced units.

Coordinates and metric.  The QR acts on the 4N components (dr_i, dv_i) of the mobile disks with
the reduced metric |du|^2 = sum_i |dr_i|^2 + |dv_i|^2 (the metric of Section II.3, without rattler
exclusion).  The stored-force perturbation dF is a linear function of (dr, dv) (the step map is
a map of (r, v) once F is slaved to them), so it is carried along with the same linear
combinations and never enters an inner product.

Tangent forces.  Each vector's tangent force is that of the one-vector engine,
:func:`granchaos.kernels.contact.pair_force_jvp`'s arithmetic, with the per-pair quantities
(n, v_n, v_t, f_n, f_t, the branch) computed once and the perturbation-dependent part applied to
the vectors of a pair in SIMD blocks (kernels/simd.py), lane by lane the same IEEE operations.
In closed form, that Jacobian is eight coefficients per pair: with n = r_ij/|r_ij|,
t = (-n_y, n_x) and the projections A = n.dr, B = t.dr, C = n.dv, D = t.dv of a pair's relative
perturbation,

    d f_ij = (aA A + aB B + aC C) n + (bA A + bB B + bC C + bD D) t

with, in the viscous branch, aA = -k_n, aB = (-gamma_n v_t - f_t)/|r|, aC = -gamma_n, bA = bC = 0,
bB = (gamma_t v_n + f_n)/|r|, bD = -gamma_t; in the Coulomb branch (c = -mu sign(f_n) sign(v_t))
the a's are the same and bA = -c k_n, bB = (f_n - c gamma_n v_t)/|r|, bC = -c gamma_n, bD = 0.

QR.  On a QR step the Gram matrix G = V^T V of the K vectors is summed in the step's last loop
over the disks, R (R^T R = G) and T = R^-1 follow from its Cholesky factorisation (K x K), and
V <- V T is applied disk by disk in the next step's first loop, fused with the half kick and
drift (or before the kernel returns): no pass of its own over the vectors.  G_00 is the vector-0
norm that loop sums for the growth rates, and T_00 = 1/sqrt(G_00) the one-vector engine's
renormalisation, so vector 0 (and with it lambda_1, lambda, PR, lambda_all, lambda_SI) is
bitwise the one-vector engine's (:func:`granchaos.kernels.integrate.run_steps`) for every K,
and column q depends on columns 0..q only.  The Cholesky QR of a near-orthonormal set (every
step, or every few) is accurate to rounding; should the vectors become close to dependent (a
pivot keeping less than :data:`CHOLESKY_TOL` of its column's norm, e.g. with a very large
qr_every), the step falls back to modified Gram-Schmidt with reorthogonalisation from that
column on (:func:`qr_fallback`).  The vector set's initial orthonormalisation
(:func:`qr_orthonormalize`, (K, M, 2) arrays) is modified Gram-Schmidt.

Everything is in reduced units.  Disk layout: mobile disks 0..n_mobile-1, walls n_mobile..M-1.
The Python API's tangent arrays are (K, M, 2) (:class:`granchaos.stepping.TangentSet`);
:func:`run_steps_k` works on (M, 2, L) copies (see the section "The run loop" below).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import (U1, U2, VISCOUS, frame_force, pair_frame, pair_indices,
                      tangent_force)
from .integrate import (P_CAP, P_DT, P_G, P_GN, P_GT, P_KN, P_MU, P_NEAR, P_OVERLAP,
                        P_SKIN, STATUS_NAN, STATUS_OK, STATUS_OVERLAP, drum_frame_term,
                        first_bad_disk, growth_rate, participation_ratio, refresh_lists,
                        ring_motion, start_near_list, step_walls, wall_rotation_lanes)
from .simd import lanes_token, vload, vstore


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


# ---------------------------------------------------------------------------------------------
# The run loop.  Internal layout: dpos, dvel, dforce (M, 2, L) C-contiguous, with L the number K
# of vectors rounded up to 1, 2, 4, 8 or a multiple of 4 (:func:`lanes_per_row`; the extra
# vectors are zero and stay zero): flat index (2 i + c) L + q for component c of disk i in
# vector q, so that the values a pair or a disk needs are contiguous.  Every loop over the
# vectors runs over blocks of W = min(L, 4) of them as one SIMD value (kernels/simd.py).  W, and
# L up to 8, are compile-time constants read from the type of the `token` argument
# (:func:`token_for`): the kernel compiles once per (W, L) and its loops over blocks unroll.
# ---------------------------------------------------------------------------------------------

# Index arithmetic is unsigned throughout (Numba types uint64 +- an int literal as int64, whose
# indexing carries the negative-index wrap-around; U1, U2 come from kernels/contact.py).
U0 = np.uint64(0)

CHOLESKY_TOL = 0.5
"""A QR step uses the Cholesky factor of the Gram matrix while every pivot keeps more than this
fraction of its column's squared norm (R_qq^2 > tol G_qq); from the first column that does not
(vectors close to dependent, e.g. with a large qr_every) it falls back to modified Gram-Schmidt
with reorthogonalisation (:func:`qr_fallback`)."""


def lanes_per_row(k: int) -> int:
    """L for k vectors: 1, 2, 4 or 8 (the smallest that holds k), 4 ceil(k / 4) beyond 8."""
    return next((n for n in (1, 2, 4, 8) if k <= n), -(-k // 4) * 4)


def token_for(k: int) -> tuple:
    """The `token` argument of the kernels for k vectors: its length (part of its Numba type) is
    L for L <= 8 (L then a compile-time constant, the loops over blocks unrolled), 16 beyond
    (L read from the arrays at run time); the lane width is min(len(token), 4)."""
    n = lanes_per_row(k)
    return lanes_token(n if n <= 8 else 16)


@njit(cache=True, inline="always")
def lane_layout(token, nl):
    """(lane width W, vectors per row L) as unsigned indices from the token (see
    :func:`token_for`) and the run-time L."""
    n = np.uint64(len(token))
    return min(n, np.uint64(4)), (n if n <= np.uint64(8) else np.uint64(nl))


@njit(cache=True, error_model="numpy")
def accumulate_forces_lanes(pos, vel, dp, dv, df, token, diam, pairs, npairs, kn, gamma_n,
                            gamma_t, mu, force, ncontact, elastic_cap=False):
    """Contact forces (M, 2) and the tangent forces df of the vectors (dp, dv), flat (2 M L,)
    views of the (M, 2, L) layout, in blocks of W lanes (:func:`lane_layout`).

    The arithmetic is that of :func:`granchaos.kernels.contact.accumulate_forces_jvp`, from the
    same functions (contact.pair_frame once per pair, contact.tangent_force lane by lane), so
    every vector's tangent force is bitwise the one-vector engine's for that vector.  Returns as
    :func:`granchaos.kernels.contact.accumulate_forces`.  elastic_cap: Eq. (1)'s Coulomb limit
    mu k_n |delta| (config model.coulomb_cap = "elastic").
    """
    width, nl = lane_layout(token, dp.size // pos.size)
    p = pos.reshape(pos.size)
    v = vel.reshape(vel.size)
    f = force.reshape(force.size)
    pr = pairs.reshape(pairs.size)
    f[:] = 0.0
    df[:] = 0.0
    ncontact[:] = 0
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    for k in range(npairs):
        i, j, xi, xj = pair_indices(pr, k)
        dist, delta, nx, ny, vn, vt, fn, ft, c_ft, branch = pair_frame(
            p[xi] - p[xj], p[xi + U1] - p[xj + U1], v[xi] - v[xj], v[xi + U1] - v[xj + U1],
            0.5 * (diam[i] + diam[j]), kn, gamma_n, gamma_t, mu, elastic_cap)
        if branch == 0:
            continue
        viscous = branch == VISCOUS
        fx, fy = frame_force(nx, ny, fn, ft)
        f[xi] += fx
        f[xi + U1] += fy
        f[xj] -= fx
        f[xj + U1] -= fy
        bi = xi * nl
        bj = xj * nl
        for o in range(U0, nl, width):
            xi_ = bi + o
            xj_ = bj + o
            yi_ = xi_ + nl
            yj_ = xj_ + nl
            dfx, dfy = tangent_force(
                vload(dp, xi_, token) - vload(dp, xj_, token),
                vload(dp, yi_, token) - vload(dp, yj_, token),
                vload(dv, xi_, token) - vload(dv, xj_, token),
                vload(dv, yi_, token) - vload(dv, yj_, token),
                dist, nx, ny, vn, vt, fn, ft, c_ft, viscous, kn, gamma_n, elastic_cap)
            vstore(df, xi_, vload(df, xi_, token) + dfx)
            vstore(df, yi_, vload(df, yi_, token) + dfy)
            vstore(df, xj_, vload(df, xj_, token) - dfx)
            vstore(df, yj_, vload(df, yj_, token) - dfy)
        ncontact[i] += 1
        ncontact[j] += 1
        contacts += 1
        overlap = -delta / min(diam[i], diam[j])
        if overlap > worst:
            worst = overlap
            wi = np.int64(i)
            wj = np.int64(j)
    return worst, wi, wj, contacts


@njit(cache=True, inline="always")
def gram_update(gram, dp, dv, bx, by, nvec, nl, token):
    """gram[s, q] += (dr, dv)_s . (dr, dv)_q of one disk, for s < nvec and q from the block of s
    on (gram (L, L) flat; entries left of the diagonal in a block are summed but unused), the
    per-disk term ((x_s x_q + y_s y_q) + u_s u_q) + w_s w_q as the vector-0 norm."""
    width = lane_layout(token, nl)[0]
    for s in range(np.uint64(nvec)):
        pxs = dp[bx + s]
        pys = dp[by + s]
        vxs = dv[bx + s]
        vys = dv[by + s]
        row = s * nl
        for o in range(s - s % width, nl, width):
            vstore(gram, row + o, vload(gram, row + o, token)
                   + (((pxs * vload(dp, bx + o, token) + pys * vload(dp, by + o, token))
                       + vxs * vload(dv, bx + o, token)) + vys * vload(dv, by + o, token)))


@njit(cache=True, inline="always")
def transform_disk(dp, dv, df, bx, by, nvec, tmat, nl, token):
    """One disk's six components of the vectors replaced by V T (T = tmat (L, L) flat, upper
    triangular, zero beyond the vectors): in block o..o+W-1, column q = sum_s v_s T[s, q] over
    s = 0, 1, .. up to the end of the block (T[s, q] = 0 for s > q, so no term but the sign of
    an exact zero depends on K).  Blocks are done last to first, each reading old values only."""
    width = lane_layout(token, nl)[0]
    nblk = nl // width
    for b in range(nblk):
        o = (nblk - U1 - b) * width
        nsrc = min(o + width, np.uint64(nvec))
        t = vload(tmat, o, token)
        r0 = dp[bx] * t
        r1 = dp[by] * t
        r2 = dv[bx] * t
        r3 = dv[by] * t
        r4 = df[bx] * t
        r5 = df[by] * t
        for s in range(U1, nsrc):
            t = vload(tmat, s * nl + o, token)
            r0 = r0 + dp[bx + s] * t
            r1 = r1 + dp[by + s] * t
            r2 = r2 + dv[bx + s] * t
            r3 = r3 + dv[by + s] * t
            r4 = r4 + df[bx + s] * t
            r5 = r5 + df[by + s] * t
        vstore(dp, bx + o, r0)
        vstore(dp, by + o, r1)
        vstore(dv, bx + o, r2)
        vstore(dv, by + o, r3)
        vstore(df, bx + o, r4)
        vstore(df, by + o, r5)


@njit(cache=True)
def transform_all(dp, dv, df, n_mobile, nvec, tmat, nl, token):
    """:func:`transform_disk` for every mobile disk."""
    for ii in range(n_mobile):
        bx = U2 * np.uint64(ii) * nl
        transform_disk(dp, dv, df, bx, bx + nl, nvec, tmat, nl, token)


@njit(cache=True)
def cholesky_inverse(gram, nvec, nl, rmat, tmat, log_r, tol):
    """R (upper, R^T R = G) of the Gram matrix gram (L, L) flat (upper triangle used), its
    inverse T (zero below the diagonal and beyond the vectors) and ln R_qq, column by column
    (column q uses columns 0..q only).  Stops at the first column whose pivot keeps no more than
    tol of G_qq (or is not finite) and returns it; returns nvec when all pass."""
    tmat[:] = 0.0
    for q in range(nvec):
        for s in range(q):
            r = gram[s * nl + q]
            for t in range(s):
                r -= rmat[t * nl + s] * rmat[t * nl + q]
            rmat[s * nl + q] = r / rmat[s * nl + s]
        d = gram[q * nl + q]
        for s in range(q):
            d -= rmat[s * nl + q] ** 2
        if not (d > tol * gram[q * nl + q] and d < math.inf):
            return q
        rqq = math.sqrt(d)
        rmat[q * nl + q] = rqq
        log_r[q] = math.log(rqq)
        inv = 1.0 / rqq
        tmat[q * nl + q] = inv
        for s in range(q):
            r = 0.0
            for t in range(s, q):
                r += tmat[s * nl + t] * rmat[t * nl + q]
            tmat[s * nl + q] = -r * inv
    return nvec


@njit(cache=True, error_model="numpy")
def qr_fallback(dp, dv, df, n_mobile, q0, nvec, nl, tmat, log_r, token):
    """Finish a QR step whose Cholesky pivot failed at column q0: columns below q0 are
    transformed by T (T's columns from q0 on set to the identity, so those columns are kept),
    then columns q0.. are orthogonalised by modified Gram-Schmidt against all previous ones,
    twice, and normalised (a zero or dependent column gives ln R_qq = -inf and stays zero)."""
    for q in range(q0, nvec):
        for s in range(q):
            tmat[s * nl + q] = 0.0
        tmat[q * nl + q] = 1.0
    transform_all(dp, dv, df, n_mobile, nvec, tmat, nl, token)
    for qq in range(q0, nvec):
        q = np.uint64(qq)
        for _ in range(2):
            for ss in range(qq):
                s = np.uint64(ss)
                r = 0.0
                for ii in range(n_mobile):
                    bx = U2 * np.uint64(ii) * nl
                    by = bx + nl
                    r += (((dp[bx + q] * dp[bx + s] + dp[by + q] * dp[by + s])
                           + dv[bx + q] * dv[bx + s]) + dv[by + q] * dv[by + s])
                for ii in range(n_mobile):
                    bx = U2 * np.uint64(ii) * nl
                    by = bx + nl
                    dp[bx + q] -= r * dp[bx + s]
                    dp[by + q] -= r * dp[by + s]
                    dv[bx + q] -= r * dv[bx + s]
                    dv[by + q] -= r * dv[by + s]
                    df[bx + q] -= r * df[bx + s]
                    df[by + q] -= r * df[by + s]
        sq = 0.0
        for ii in range(n_mobile):
            bx = U2 * np.uint64(ii) * nl
            by = bx + nl
            sq += ((dp[bx + q] ** 2 + dp[by + q] ** 2) + dv[bx + q] ** 2) + dv[by + q] ** 2
        norm = math.sqrt(sq)
        log_r[qq] = math.log(norm) if norm > 0.0 else -math.inf
        inv = 1.0 / norm if norm > 0.0 else 0.0
        for ii in range(n_mobile):
            bx = U2 * np.uint64(ii) * nl
            by = bx + nl
            dp[bx + q] *= inv
            dp[by + q] *= inv
            dv[bx + q] *= inv
            dv[by + q] *= inv
            df[bx + q] *= inv
            df[by + q] *= inv


@njit(cache=True, error_model="numpy")
def run_steps_k(disks, tangents, nvec, token, rings, n_mobile, segment_step, prm, pairs, npairs,
                nsteps, qr_every, qr_phase, out, metric):
    """Advance the state and nvec = K tangent vectors by nsteps; QR every qr_every steps.

    disks, rings, out: the named structures of kernels/layout.py, as
    :func:`granchaos.kernels.integrate.run_steps` takes them (out.local (nsteps, K)); tangents
    (:data:`~granchaos.kernels.layout.TangentRows`): dpos, dvel, dforce (M, 2, L) C-contiguous,
    L = :func:`lanes_per_row` (K), token = :func:`token_for` (K) (vector q of disk i at
    [i, :, q]; wall rows and vectors q >= K zero).
    Walls: G rings, wall_group (M - n_mobile,) int64, theta_start and omega (G,) [rad, rad per
    sqrt(d_s/g)] as :func:`granchaos.kernels.integrate.run_steps`; the drum (G = 1) places its
    ring and several rings (the couette cell) with
    :func:`~granchaos.kernels.integrate.place_rings`, as the one-vector loop.
    The last QR step's V T is applied before returning.  Other arguments as
    :func:`granchaos.kernels.integrate.run_steps`; qr_phase is the number of steps since the
    last QR when the call starts (so a run split into calls orthonormalises on the same steps;
    one that has reached qr_every, after a change of qr_every, QRs at the first step).
    Outputs (nsteps,) as run_steps, with out_lambda the growth rate of vector 0 over the
    non-rattlers (Section II.3's lambda, reduced units), and out_local (nsteps, K) the local
    exponents ln(R_qq) / (qr_every dt) on the steps that end with a QR, NaN on the others.
    metric, out_pr, out_lambda_all, out_lambda_si: as run_steps, for vector 0.

    QR: on a QR step the Gram matrix G = V^T V of the vectors is summed in the second half-kick
    loop (G_00 is the norm of vector 0 that loop sums anyway), R and T = R^-1 follow from its
    Cholesky factorisation, and V is replaced by V T disk by disk in the next step's first loop
    (or before returning).  Vector 0 is only normalised, as run_steps renormalises, so with
    qr_every = 1 it is bitwise run_steps' vector for every K (and lambda_1 does not depend on
    K); column q depends on columns 0..q only.  See :data:`CHOLESKY_TOL` for the fallback.

    The pair loop runs over the near list of :func:`granchaos.kernels.integrate.run_steps`
    (the Verlet pairs within prm[P_NEAR] skins of contact, in the list's order; bitwise the loop
    over the whole list), selected again after every build and when a disk (its largest
    squared displacement, as a running maximum) or a wall may have moved NEAR_MOVE reaches.

    Returns (status, steps_done, bad_disk, other_disk, pairs, npairs, n_rebuilds, qr_phase).
    """
    pos, vel, force, diam, is_wall, inv_mass, pos_at_build, ncontact = disks
    dpos, dvel, dforce = tangents
    wall_radius, wall_phase, wall_group, center, theta_start, omega = rings
    (out_speed, out_contacts, out_lambda, out_rattlers, out_overlap, out_pr, out_lambda_all,
     out_lambda_si, _, out_local, out_speed_drum, _, _) = out
    dt = prm[P_DT]
    one_ring, turning, omega_frame = ring_motion(theta_start, omega)
    frame = turning and one_ring  # V_drum differs from V only while the drum turns
    rot_cs, rot_sc = wall_rotation_lanes(wall_phase)
    ring_ct = np.empty(theta_start.shape[0])
    ring_st = np.empty(theta_start.shape[0])
    no_pack = np.zeros(0)
    g = prm[P_G]
    skin = prm[P_SKIN]
    limit = 0.25 * skin * skin
    reach = prm[P_NEAR] * skin
    near, cd, md, nnear, pos_at_near, limit_near = start_near_list(pos, diam, pairs, npairs, reach)
    pn = pos_at_near.reshape(pos_at_near.size)
    wide = False
    selected_at = 0
    half = 0.5 * dt
    m2 = pos.size
    width, nl = lane_layout(token, dpos.shape[2])
    before = np.zeros(n_mobile)
    before_si = np.zeros(n_mobile)
    w_r = metric[0]
    w_v = metric[1]
    gram = np.zeros(nl * nl)
    rmat = np.zeros(nl * nl)
    tmat = np.zeros(nl * nl)
    log_r = np.zeros(nvec)
    n_rebuilds = 0
    p = pos.reshape(m2)
    v = vel.reshape(m2)
    f = force.reshape(m2)
    pb = pos_at_build.reshape(m2)
    dp = dpos.reshape(dpos.size)
    dv = dvel.reshape(dvel.size)
    df = dforce.reshape(dforce.size)
    rate = 1.0 / (qr_every * dt)
    pending = False  # V T not yet applied (done in the next step's first loop)
    for k in range(nsteps):
        qr_now = qr_phase + 1 >= qr_every
        moved = False
        far = 0.0
        for ii in range(n_mobile):
            i = np.uint64(ii)
            x = U2 * i
            w = half * inv_mass[i]
            v[x] += w * f[x]
            v[x + U1] += w * f[x + U1] - half * g
            p[x] += dt * v[x]
            p[x + U1] += dt * v[x + U1]
            ex = p[x] - pb[x]
            ey = p[x + U1] - pb[x + U1]
            if ex * ex + ey * ey > limit:
                moved = True
            ex = p[x] - pn[x]
            ey = p[x + U1] - pn[x + U1]
            far = max(far, ex * ex + ey * ey)
            bx = x * nl
            by = bx + nl
            if pending:
                transform_disk(dp, dv, df, bx, by, nvec, tmat, nl, token)
            before[i] = dp[bx] ** 2 + dp[by] ** 2 + dv[bx] ** 2 + dv[by] ** 2
            before_si[i] = (w_r * (dp[bx] ** 2 + dp[by] ** 2)
                            + w_v * (dv[bx] ** 2 + dv[by] ** 2))
            for o in range(U0, nl, width):
                ux = vload(dv, bx + o, token) + w * vload(df, bx + o, token)
                uy = vload(dv, by + o, token) + w * vload(df, by + o, token)
                vstore(dv, bx + o, ux)
                vstore(dv, by + o, uy)
                vstore(dp, bx + o, vload(dp, bx + o, token) + dt * ux)
                vstore(dp, by + o, vload(dp, by + o, token) + dt * uy)
        pending = False
        near_moved = far > limit_near
        moved, near_moved = step_walls(k, turning, moved, near_moved, p, v, pb, pn, no_pack,
                                       n_mobile, wall_radius, rot_cs, rot_sc, wall_group,
                                       center, theta_start, omega, dt, segment_step + k + 1,
                                       ring_ct, ring_st, limit, limit_near, False)
        if moved or near_moved:
            (pairs, npairs, near, cd, md, nnear, limit_near, wide,
             selected_at) = refresh_lists(pos, diam, is_wall, skin, reach, pairs, npairs,
                                          pos_at_build, near, cd, md, pos_at_near, moved, k,
                                          selected_at, wide)
            if moved:
                n_rebuilds += 1
        worst, wi, wj, contacts = accumulate_forces_lanes(pos, vel, dp, dv, df, token, diam,
                                                          near, nnear, prm[P_KN], prm[P_GN],
                                                          prm[P_GT], prm[P_MU], force, ncontact,
                                                          prm[P_CAP] != 0.0)
        gram_now = qr_now and nvec > 1
        if gram_now:
            gram[:] = 0.0
        v2 = 0.0
        v2_drum = 0.0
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
            x = U2 * i
            w = half * inv_mass[i]
            v[x] += w * f[x]
            v[x + U1] += w * f[x + U1] - half * g
            v2 += v[x] ** 2 + v[x + U1] ** 2
            if frame:
                v2_drum += drum_frame_term(v[x], v[x + U1], pos[ii, 0], pos[ii, 1], omega_frame,
                                           center[0], center[1])
            if ncontact[i] <= 1:
                rattlers += 1
            bx = x * nl
            by = bx + nl
            for o in range(U0, nl, width):
                vstore(dv, bx + o, vload(dv, bx + o, token) + w * vload(df, bx + o, token))
                vstore(dv, by + o, vload(dv, by + o, token) + w * vload(df, by + o, token))
            sq = dp[bx] ** 2 + dp[by] ** 2 + dv[bx] ** 2 + dv[by] ** 2
            total += sq
            total2 += sq * sq
            den_all += before[i]
            if ncontact[i] > 1:
                num += sq
                den += before[i]
                num_si += (w_r * (dp[bx] ** 2 + dp[by] ** 2)
                           + w_v * (dv[bx] ** 2 + dv[by] ** 2))
                den_si += before_si[i]
            if gram_now:
                gram_update(gram, dp, dv, bx, by, nvec, nl, token)
        out_speed[k] = math.sqrt(v2)
        out_speed_drum[k] = math.sqrt(v2_drum if frame else v2)
        out_contacts[k] = contacts
        out_rattlers[k] = rattlers
        out_overlap[k] = worst
        out_lambda[k] = growth_rate(num, den, dt)
        out_pr[k] = participation_ratio(total, total2, n_mobile)
        out_lambda_all[k] = growth_rate(total, den_all, dt)
        out_lambda_si[k] = growth_rate(num_si, den_si, dt)
        if qr_now:
            gram[0] = total  # the same sum (kept separate so that K = 1 needs no Gram pass)
            q0 = cholesky_inverse(gram, nvec, nl, rmat, tmat, log_r, CHOLESKY_TOL)
            if q0 < nvec:
                qr_fallback(dp, dv, df, n_mobile, q0, nvec, nl, tmat, log_r, token)
            else:
                pending = True
            for q in range(nvec):
                out_local[k, q] = log_r[q] * rate
            qr_phase = 0
        else:
            qr_phase += 1
            for q in range(nvec):
                out_local[k, q] = math.nan
        if not math.isfinite(v2):
            if pending:
                transform_all(dp, dv, df, n_mobile, nvec, tmat, nl, token)
            return (STATUS_NAN, k, first_bad_disk(pos, vel, n_mobile), -1, pairs, npairs,
                    n_rebuilds, qr_phase)
        if worst > prm[P_OVERLAP]:
            if pending:
                transform_all(dp, dv, df, n_mobile, nvec, tmat, nl, token)
            return STATUS_OVERLAP, k, wi, wj, pairs, npairs, n_rebuilds, qr_phase
    if pending:
        transform_all(dp, dv, df, n_mobile, nvec, tmat, nl, token)
    return STATUS_OK, nsteps, -1, -1, pairs, npairs, n_rebuilds, qr_phase
