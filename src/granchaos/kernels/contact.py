"""Eq. (1) of the paper for one pair of disks, and its tangent map; compiled with Numba.

All quantities are in reduced units.  In two dimensions the unit normal n = r_ij/|r_ij| and the unit
tangent t = (-n_y, n_x) span the plane, so Eq. (1) reads, with v = v_i - v_j, v_n = v.n, v_t = v.t:

    f_n = -k_n delta - gamma_n v_n                          (signed normal force, n direction)
    f_t = -gamma_t v_t             if gamma_t |v_t| <= mu |f_n|   (viscous branch)
    f_t = -mu |f_n| sign(v_t)      otherwise                      (Coulomb branch)
    f_ij = f_n n + f_t t    for delta = |r_ij| - (d_i + d_j)/2 <= 0, else 0.

|f_n| is the magnitude of the whole normal force (elastic + viscous, not clamped), and f_t = 0 at
v_t = 0, as Eq. (1) demands.  With ``elastic_cap`` (config ``model.coulomb_cap = "elastic"``) the
Coulomb limit is mu |f_e| with the elastic normal force f_e = -k_n delta alone (both the branch
test and the Coulomb force): write f_c for the force that caps (f_n by default, f_e with
elastic_cap).  The tangent map uses dn = a t, dt = -a n with a = (t.dr)/|r|:

    d f_ij = (d f_n - a f_t) n + (d f_t + a f_n) t,
    d f_n = -k_n (n.dr) - gamma_n (n.dv + a v_t),      d v_t = t.dv - a v_n,
    d f_t = -gamma_t d v_t  (viscous),   -mu sign(f_c) sign(v_t) d f_c  (Coulomb),
    d f_c = d f_n,  or  d f_e = -k_n (n.dr)  with elastic_cap.

The default (elastic_cap False) selects f_n itself, so its results are bitwise those from before
the option existed (f_n is computed as (-k_n delta) - gamma_n v_n either way).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .simd import (many, mcount, mlane, vabs, vgt, vinsert, vlane, vle, vload, vload_lanes,
                   vpair, vquad, vselect, vsplat, vsqrt, vstore, where)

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
def pair_frame(rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu, elastic_cap=False):
    """The per-pair quantities of Eq. (1) that its force and its tangent map share.

    rx, ry = r_i - r_j; vx, vy = v_i - v_j; contact_distance = (d_i + d_j)/2.  Returns
    (dist, delta, nx, ny, vn, vt, fn, ft, c_ft, branch): |r_ij|, the overlap delta, the unit
    normal, the normal and tangential relative speeds, the normal and tangential forces of the
    module docstring, the slope c_ft of d f_t (d f_t = c_ft d v_t in the viscous branch, c_ft d f_n
    in the Coulomb branch; d f_e with elastic_cap) and the branch, 0 (no contact: only dist and
    delta are meaningful), VISCOUS or COULOMB.  elastic_cap: the Coulomb limit is mu |k_n delta|
    (module docstring).
    """
    dist = math.sqrt(rx * rx + ry * ry)
    delta = dist - contact_distance
    if delta > 0.0:
        return dist, delta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0
    nx = rx / dist
    ny = ry / dist
    vn = vx * nx + vy * ny
    vt = -vx * ny + vy * nx
    fe = -kn * delta
    fn = fe - gamma_n * vn
    fc = fe if elastic_cap else fn
    cap = mu * abs(fc)
    if gamma_t * abs(vt) <= cap:
        return dist, delta, nx, ny, vn, vt, fn, -gamma_t * vt, -gamma_t, VISCOUS
    sign_vt = 1.0 if vt > 0.0 else -1.0
    sign_fc = 1.0 if fc > 0.0 else -1.0
    ft = -cap if vt > 0.0 else cap  # = -cap sign(v_t), bitwise
    return dist, delta, nx, ny, vn, vt, fn, ft, -mu * sign_fc * sign_vt, COULOMB


@njit(cache=True, inline="always")
def pair_frame_lanes(rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu,
                     elastic_cap=False):
    """:func:`pair_frame` for W pairs at once, one pair per SIMD lane (kernels/simd.py).

    Both branches are computed in every lane and selected, each lane by exactly the IEEE
    operations of :func:`pair_frame`.  Returns (dist, delta, nx, ny, vn, vt, fn, ft, contact,
    viscous, fc): contact and viscous are masks, fc the force that caps (fn, or the elastic
    -k_n delta with elastic_cap) (contact = not delta > 0, as the scalar
    test; viscous = the branch test, meaningful in contact lanes).  Lanes out of contact hold
    whatever the arithmetic gives (inf or NaN from a zero distance, silently: error_model numpy).
    """
    dist = vsqrt(rx * rx + ry * ry)
    delta = dist - contact_distance
    contact = ~vgt(delta, 0.0)
    nx = rx / dist
    ny = ry / dist
    vn = vx * nx + vy * ny
    vt = -vx * ny + vy * nx
    fe = -kn * delta
    fn = fe - gamma_n * vn
    fc = fe if elastic_cap else fn
    cap = mu * vabs(fc)
    viscous = vle(gamma_t * vabs(vt), cap)
    ft = vselect(viscous, -gamma_t * vt, vselect(vgt(vt, 0.0), -cap, cap))
    return dist, delta, nx, ny, vn, vt, fn, ft, contact, viscous, fc


@njit(cache=True, inline="always")
def frame_force(nx, ny, fn, ft):
    """The pair force f_n n + f_t t on disk i, as (fx, fy)."""
    return fn * nx - ft * ny, fn * ny + ft * nx


@njit(cache=True, inline="always")
def tangent_force(drx, dry, dvx, dvy, dist, nx, ny, vn, vt, fn, ft, c_ft, viscous, kn, gamma_n,
                  elastic_cap=False):
    """Directional derivative (dfx, dfy) of the pair force along (dr_ij, dv_ij) (module
    docstring), from the quantities of :func:`pair_frame` (viscous: its branch is VISCOUS).
    Written with + - * /, unary minus and simd.where only, so dr, dv may be SIMD lanes of several
    tangent vectors (kernels/simd.py), or all arguments lanes of several pairs (viscous then a
    mask, :func:`pair_frame_lanes`), each lane computed by exactly the scalar IEEE operations.
    elastic_cap: the Coulomb branch's d f_t is c_ft d f_e, d f_e = -k_n (n.dr)."""
    a = (-drx * ny + dry * nx) / dist
    d_delta = drx * nx + dry * ny
    d_vn = dvx * nx + dvy * ny + a * vt
    d_vt = -dvx * ny + dvy * nx - a * vn
    d_fe = -kn * d_delta
    d_fn = d_fe - gamma_n * d_vn
    d_ft = c_ft * where(viscous, d_vt, d_fe if elastic_cap else d_fn)
    d_normal = d_fn - a * ft
    d_tangent = d_ft + a * fn
    return d_normal * nx - d_tangent * ny, d_normal * ny + d_tangent * nx


@njit(cache=True, inline="always")
def pair_force(rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu, elastic_cap=False):
    """Force (fx, fy) of Eq. (1) on disk i from disk j, the overlap delta and the branch
    (elastic_cap: Coulomb limit mu |k_n delta|, module docstring).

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
    fe = -kn * delta
    fn = fe - gamma_n * vn
    cap = mu * abs(fe if elastic_cap else fn)
    if gamma_t * abs(vt) <= cap:
        ft = -gamma_t * vt
        branch = VISCOUS
    else:
        ft = -cap if vt > 0.0 else cap
        branch = COULOMB
    return fn * nx - ft * ny, fn * ny + ft * nx, delta, branch


@njit(cache=True, inline="always")
def pair_force_jvp(rx, ry, vx, vy, drx, dry, dvx, dvy, contact_distance, kn, gamma_n, gamma_t, mu,
                   elastic_cap=False):
    """Eq. (1) force on i and its directional derivative along (dr_ij, dv_ij) (elastic_cap:
    Coulomb limit mu |k_n delta|).

    Returns (fx, fy, dfx, dfy, delta, branch); see the module docstring for the formulae.
    """
    dist, delta, nx, ny, vn, vt, fn, ft, c_ft, branch = pair_frame(
        rx, ry, vx, vy, contact_distance, kn, gamma_n, gamma_t, mu, elastic_cap)
    if branch == 0:
        return 0.0, 0.0, 0.0, 0.0, delta, 0
    fx, fy = frame_force(nx, ny, fn, ft)
    dfx, dfy = tangent_force(drx, dry, dvx, dvy, dist, nx, ny, vn, vt, fn, ft, c_ft,
                             branch == VISCOUS, kn, gamma_n, elastic_cap)
    return fx, fy, dfx, dfy, delta, branch


@njit(cache=True, inline="always")
def _largest_overlap(pr, k0, better, overlap, worst, wi, wj):
    """The running largest overlap over the lanes of a block flagged by ``better`` (contacts
    whose overlap exceeds the running maximum at the block's start), in pair order: the first
    maximum wins, as in the scalar loop."""
    for lane in range(len(better)):
        if mlane(better, lane):
            o = vlane(overlap, lane)
            if o > worst:
                i, j, _, _ = pair_indices(pr, k0 + lane)
                worst = o
                wi = np.int64(i)
                wj = np.int64(j)
    return worst, wi, wj


# Pairs per SIMD block of the two pair loops (kernels/simd.py; 2, 4 or 8), as a token whose
# length is W at compile time.
PAIR_LANES = 4
PAIR_TOKEN = (0.0,) * PAIR_LANES
_XY = (0.0, 0.0)  # token of a 2-lane (x, y) load
_Q4 = (0.0, 0.0, 0.0, 0.0)  # token of a 4-lane load (half a disk record, a force record)

# Packed per-disk records of the JVP pair loop: one disk's inputs and outputs are
# contiguous, so a pair gathers its inputs with four <4 x double> loads and scatters its outputs
# with two <4 x double> read-modify-writes (instead of eight and four <2 x double> ones from the
# (M, 2) arrays).  The state-only loop keeps the (M, 2) arrays: packed it measured no faster, and
# the whole state step slower (benchmarks/README.md).
DISK_RECORD = 8   # q[i] = (x, y, vx, vy, dx, dy, dvx, dvy): r_i, v_i and the tangent dr_i, dv_i
FORCE_RECORD = 4  # g[i] = (fx, fy, dfx, dfy): the Eq. (1) force on disk i and its tangent
U4 = np.uint64(4)
U8 = np.uint64(8)


@njit(cache=True)
def pack_disks(pos, vel, dpos, dvel, q):
    """q (M, 8) = [pos, vel, dpos, dvel] row by row, from four (M, 2) arrays (reduced units);
    exact copies."""
    q[:, 0:2] = pos
    q[:, 2:4] = vel
    q[:, 4:6] = dpos
    q[:, 6:8] = dvel


@njit(cache=True)
def pack_forces(force, dforce, g):
    """g (M, 4) = [force, dforce] row by row, from two (M, 2) arrays; exact copies."""
    g[:, 0:2] = force
    g[:, 2:4] = dforce


@njit(cache=True)
def unpack_forces(g, force, dforce):
    """force (M, 2) = g[:, :2] and dforce (M, 2) = g[:, 2:]; exact copies, the inverse of
    :func:`pack_forces`."""
    force[:, :] = g[:, 0:2]
    dforce[:, :] = g[:, 2:4]


@njit(cache=True)
def pair_contact_distances(diam, pairs, npairs, cd, md):
    """Per Verlet pair k < npairs of the list pairs (P, 2): cd[k] = (d_i + d_j)/2, the contact
    distance of Eq. (1), and md[k] = min(d_i, d_j), the scale of the overlap statistic (reduced
    units; cd, md (>= npairs,) float64).  The same IEEE operations as the pair loops evaluated
    per pair before, so the loops give bitwise the same results; recompute after every rebuild."""
    for k in range(npairs):
        i = pairs[k, 0]
        j = pairs[k, 1]
        cd[k] = 0.5 * (diam[i] + diam[j])
        md[k] = min(diam[i], diam[j])


@njit(cache=True)
def contact_distance_arrays(diam, pairs, npairs):
    """Fresh (len(pairs),) arrays cd, md filled by :func:`pair_contact_distances`."""
    cd = np.zeros(pairs.shape[0])
    md = np.zeros(pairs.shape[0])
    pair_contact_distances(diam, pairs, npairs, cd, md)
    return cd, md


@njit(cache=True, error_model="numpy")
def accumulate_forces(pos, vel, diam, pairs, npairs, kn, gamma_n, gamma_t, mu, force, ncontact,
                      elastic_cap=False):
    """Sum Eq. (1) over the pair list into force (M, 2) and per-disk contact counts ncontact (M,).

    Each pair is computed once and applied to both disks (Newton's third law).  Arrays are
    overwritten.  Returns (largest overlap -delta/min(d_i, d_j), its disk i, its disk j, number of
    contacts).  See :func:`_flat` for the indexing and :func:`accumulate_forces_w` for the SIMD.
    """
    cd, md = contact_distance_arrays(diam, pairs, npairs)
    return accumulate_forces_w(pos, vel, cd, md, pairs, npairs, kn, gamma_n, gamma_t, mu, force,
                               ncontact, PAIR_TOKEN, elastic_cap)


@njit(cache=True, error_model="numpy")
def accumulate_forces_w(pos, vel, cd, md, pairs, npairs, kn, gamma_n, gamma_t, mu, force,
                        ncontact, token, elastic_cap=False):
    """:func:`accumulate_forces` with the pairs' contact distances cd and smaller diameters md
    given ((>= npairs,), :func:`pair_contact_distances`), W = len(token) pairs at a time in SIMD
    lanes.

    The inputs of W pairs are gathered straight into lanes, Eq. (1) is evaluated for all of them
    (:func:`pair_frame_lanes`), and the forces are then added pair by pair in pair order, as the
    scalar loop does (so every sum is bitwise the scalar one); the npairs % W last pairs run
    through the scalar :func:`pair_force`.
    """
    p, v, f, pr = _flat(pos), _flat(vel), _flat(force), _flat(pairs)
    f[:] = 0.0
    ncontact[:] = 0
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    w = len(token)
    nblock = npairs // w
    for b in range(nblock):
        k0 = b * w
        rx = vsplat(0.0, token)
        ry = rx
        vx = rx
        vy = rx
        for lane in range(w):
            i, j, xi, xj = pair_indices(pr, k0 + lane)
            r = vload(p, xi, _XY) - vload(p, xj, _XY)
            u = vload(v, xi, _XY) - vload(v, xj, _XY)
            rx = vinsert(rx, lane, vlane(r, 0))
            ry = vinsert(ry, lane, vlane(r, 1))
            vx = vinsert(vx, lane, vlane(u, 0))
            vy = vinsert(vy, lane, vlane(u, 1))
        kb = np.uint64(k0)
        dist, delta, nx, ny, vn, vt, fn, ft, contact, viscous, _ = pair_frame_lanes(
            rx, ry, vx, vy, vload_lanes(cd, kb, token), kn, gamma_n, gamma_t, mu, elastic_cap)
        fx, fy = frame_force(nx, ny, fn, ft)
        overlap = -delta / vload_lanes(md, kb, token)
        better = contact & vgt(overlap, worst)  # worst only grows within the block
        for lane in range(w):
            if mlane(contact, lane):
                i, j, xi, xj = pair_indices(pr, k0 + lane)
                fxy = vpair(vlane(fx, lane), vlane(fy, lane))
                vstore(f, xi, vload(f, xi, _XY) + fxy)
                vstore(f, xj, vload(f, xj, _XY) - fxy)
                ncontact[i] += 1
                ncontact[j] += 1
        if many(better):
            worst, wi, wj = _largest_overlap(pr, k0, better, overlap, worst, wi, wj)
        contacts += mcount(contact)
    for kk in range(nblock * w, npairs):
        i, j, xi, xj = pair_indices(pr, kk)
        fx, fy, delta, branch = pair_force(
            p[xi] - p[xj], p[xi + U1] - p[xj + U1], v[xi] - v[xj], v[xi + U1] - v[xj + U1],
            cd[kk], kn, gamma_n, gamma_t, mu, elastic_cap)
        if branch == 0:
            continue
        f[xi] += fx
        f[xi + U1] += fy
        f[xj] -= fx
        f[xj + U1] -= fy
        ncontact[i] += 1
        ncontact[j] += 1
        contacts += 1
        overlap = -delta / md[kk]
        if overlap > worst:
            worst = overlap
            wi = np.int64(i)
            wj = np.int64(j)
    return worst, wi, wj, contacts


@njit(cache=True, error_model="numpy")
def accumulate_forces_jvp(pos, vel, dpos, dvel, diam, pairs, npairs, kn, gamma_n, gamma_t, mu,
                          force, dforce, ncontact, branch_count, elastic_cap=False):
    """As :func:`accumulate_forces`, plus the tangent force dforce (M, 2) along (dpos, dvel)
    ((M, 2) each): the JVP of Eq. (1) of the paper (reduced units).

    branch_count (3,) receives the number of pairs out of contact, viscous and Coulomb.
    """
    return accumulate_forces_jvp_w(pos, vel, dpos, dvel, diam, pairs, npairs, kn, gamma_n,
                                   gamma_t, mu, force, dforce, ncontact, branch_count, PAIR_TOKEN,
                                   elastic_cap)


@njit(cache=True, error_model="numpy")
def accumulate_forces_jvp_w(pos, vel, dpos, dvel, diam, pairs, npairs, kn, gamma_n, gamma_t, mu,
                            force, dforce, ncontact, branch_count, token, elastic_cap=False):
    """:func:`accumulate_forces_jvp` with W = len(token) pairs at a time in SIMD lanes: packs
    the inputs into temporary records, runs :func:`accumulate_forces_jvp_packed` and copies its
    force record back into force and dforce."""
    m = pos.shape[0]
    q = np.empty((m, DISK_RECORD))
    pack_disks(pos, vel, dpos, dvel, q)
    cd, md = contact_distance_arrays(diam, pairs, npairs)
    g = np.empty((m, FORCE_RECORD))
    stats = accumulate_forces_jvp_packed(q, cd, md, pairs, npairs, kn, gamma_n, gamma_t, mu, g,
                                         ncontact, branch_count, token, elastic_cap)
    unpack_forces(g, force, dforce)
    return stats


@njit(cache=True, error_model="numpy")
def accumulate_forces_jvp_packed(q, cd, md, pairs, npairs, kn, gamma_n, gamma_t, mu, g, ncontact,
                                 branch_count, token, elastic_cap=False):
    """Eq. (1) of the paper and its JVP summed over the first npairs Verlet pairs, on packed
    records (reduced units): q (M, 8) disk records (x, y, vx, vy, dx, dy, dvx, dvy)
    (:func:`pack_disks`), cd, md (>= npairs,) the pair contact distances (d_i + d_j)/2 and
    smaller diameters (:func:`pair_contact_distances`), pairs (P, 2) int64; overwrites g (M, 4)
    = (fx, fy, dfx, dfy) per disk (the force and its directional derivative along (dr, dv)),
    ncontact (M,) int64 and branch_count (3,) (pairs out of contact, viscous, Coulomb).  Returns
    (largest overlap -delta/min(d_i, d_j), its disk i, its disk j, number of contacts).

    W = len(token) pairs at a time in SIMD lanes, as :func:`accumulate_forces_w`: a pair's
    inputs are two <4 x double> differences of its disks' records, inserted into the W-lane
    inputs of :func:`pair_frame_lanes` / :func:`tangent_force`; its outputs, one <4 x double>
    (fx, fy, dfx, dfy), are added to g[i] and subtracted from g[j] pair by pair in pair order
    (each lane the scalar addition), so every sum is bitwise the scalar one; the npairs % W last
    pairs run through the scalar :func:`pair_force_jvp`.  elastic_cap: the Coulomb limit
    mu |k_n delta| (module docstring).
    """
    qf, gf, pr = _flat(q), _flat(g), _flat(pairs)
    gf[:] = 0.0
    ncontact[:] = 0
    n_open = 0
    n_viscous = 0
    n_coulomb = 0
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    w = len(token)
    nblock = npairs // w
    for b in range(nblock):
        k0 = b * w
        rx = vsplat(0.0, token)
        ry = rx
        vx = rx
        vy = rx
        drx = rx
        dry = rx
        dvx = rx
        dvy = rx
        for lane in range(w):
            i, j, _, _ = pair_indices(pr, k0 + lane)
            a = vload(qf, U8 * i, _Q4) - vload(qf, U8 * j, _Q4)
            c = vload(qf, U8 * i + U4, _Q4) - vload(qf, U8 * j + U4, _Q4)
            rx = vinsert(rx, lane, vlane(a, 0))
            ry = vinsert(ry, lane, vlane(a, 1))
            vx = vinsert(vx, lane, vlane(a, 2))
            vy = vinsert(vy, lane, vlane(a, 3))
            drx = vinsert(drx, lane, vlane(c, 0))
            dry = vinsert(dry, lane, vlane(c, 1))
            dvx = vinsert(dvx, lane, vlane(c, 2))
            dvy = vinsert(dvy, lane, vlane(c, 3))
        kb = np.uint64(k0)
        dist, delta, nx, ny, vn, vt, fn, ft, contact, viscous, fc = pair_frame_lanes(
            rx, ry, vx, vy, vload_lanes(cd, kb, token), kn, gamma_n, gamma_t, mu, elastic_cap)
        one = vsplat(1.0, token)
        sign_vt = vselect(vgt(vt, 0.0), one, -one)
        sign_fc = vselect(vgt(fc, 0.0), one, -one)
        c_ft = vselect(viscous, vsplat(-gamma_t, token), -mu * sign_fc * sign_vt)
        fx, fy = frame_force(nx, ny, fn, ft)
        dfx, dfy = tangent_force(drx, dry, dvx, dvy, dist, nx, ny, vn, vt, fn, ft, c_ft,
                                 viscous, kn, gamma_n, elastic_cap)
        overlap = -delta / vload_lanes(md, kb, token)
        better = contact & vgt(overlap, worst)  # worst only grows within the block
        for lane in range(w):
            if mlane(contact, lane):
                i, j, _, _ = pair_indices(pr, k0 + lane)
                val = vquad(vlane(fx, lane), vlane(fy, lane), vlane(dfx, lane), vlane(dfy, lane))
                vstore(gf, U4 * i, vload(gf, U4 * i, _Q4) + val)
                vstore(gf, U4 * j, vload(gf, U4 * j, _Q4) - val)
                ncontact[i] += 1
                ncontact[j] += 1
        if many(better):
            worst, wi, wj = _largest_overlap(pr, k0, better, overlap, worst, wi, wj)
        nc = mcount(contact)
        nv = mcount(contact & viscous)
        contacts += nc
        n_open += w - nc
        n_viscous += nv
        n_coulomb += nc - nv
    for kk in range(nblock * w, npairs):
        i, j, _, _ = pair_indices(pr, kk)
        a = vload(qf, U8 * i, _Q4) - vload(qf, U8 * j, _Q4)
        c = vload(qf, U8 * i + U4, _Q4) - vload(qf, U8 * j + U4, _Q4)
        fx, fy, dfx, dfy, delta, branch = pair_force_jvp(
            vlane(a, 0), vlane(a, 1), vlane(a, 2), vlane(a, 3),
            vlane(c, 0), vlane(c, 1), vlane(c, 2), vlane(c, 3),
            cd[kk], kn, gamma_n, gamma_t, mu, elastic_cap)
        if branch == 0:
            n_open += 1
            continue
        if branch == VISCOUS:
            n_viscous += 1
        else:
            n_coulomb += 1
        val = vquad(fx, fy, dfx, dfy)
        vstore(gf, U4 * i, vload(gf, U4 * i, _Q4) + val)
        vstore(gf, U4 * j, vload(gf, U4 * j, _Q4) - val)
        ncontact[i] += 1
        ncontact[j] += 1
        contacts += 1
        overlap = -delta / md[kk]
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
