"""The compiled run loop: velocity Verlet of the state and of its tangent vector (Section II.2-II.3).

One step, in the form of LAMMPS's ``fix nve`` (F_n are the contact forces stored from the previous
step, a = F/m - g e_y for mobile disks):

    v' = v + (dt/2) a(F_n)        half kick
    r' = r + dt v'                drift
    walls placed exactly at their rigid-rotation position and velocity for t + dt
    F_{n+1} = F(r', v')           Eq. (1) from new positions and half-kicked velocities
    v'' = v' + (dt/2) a(F_{n+1})  half kick

The tangent vector (dr, dv, dF) is advanced by the Jacobian of exactly this map, with wall
perturbations zero: dv' = dv + (dt/2) dF/m, dr' = dr + dt dv', dF' = J_r dr' + J_v dv' (the JVP of
Eq. (1) evaluated in the same pair loop as the forces), dv'' = dv' + (dt/2) dF'/m.

Local growth rate (Section II.3): lambda = (1/dt) ln(|du(t)| / |du(t - dt)|), both norms over the
(dr, dv) components of mobile disks that are not rattlers at step t (rattler: 0 or 1 contacts,
wall contacts included); the whole tangent vector is then renormalised to unit norm.

Everything is in reduced units.  Disk layout: mobile disks 0..n_mobile-1, walls n_mobile..M-1.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import (DISK_RECORD, FORCE_RECORD, PAIR_TOKEN, accumulate_forces_jvp_packed,
                      accumulate_forces_w, pack_disks, pack_forces, unpack_forces)
from .neighbors import build_pairs, select_near_pairs
from .simd import vgt, vinsert, vlane, vload, vpair, vquad, vselect, vsplat, vstore

# Indices into the packed parameter vector `prm`.
P_KN, P_GN, P_GT, P_MU, P_DT, P_G, P_SKIN, P_OVERLAP, P_RENORM = 0, 1, 2, 3, 4, 5, 6, 7, 8
P_NEAR = 9  # near-list reach, in skins
P_CAP = 10  # Coulomb cap of Eq. (1): 0.0 = mu |f_n| (total normal force), 1.0 = mu k_n |delta|
N_PARAMS = 11

# How far (in near-list reaches) a disk may move before the near list is selected again: two
# disks then close a gap by at most 0.9 reach, so a pair left out keeps a gap of at least 0.1
# reach, far above the rounding of the positions, and cannot touch.  Defined here, where the
# run loop compiles it in: Numba's cache of a function is not invalidated by a change of a
# constant in another module (kernels/spectrum.py uses it through start_near_list and
# refresh_lists: after changing it, clear the Numba cache, e.g. delete
# src/granchaos/kernels/__pycache__).
NEAR_MOVE = 0.45
# A near list that must be selected again within fewer steps than this (a falling fill, an
# impact) is widened to the whole Verlet list until the next build: a selection costs what
# several steps of the narrower loop save.
NEAR_MIN_LIFE = 8

STATUS_OK = 0
STATUS_NAN = 1
STATUS_OVERLAP = 2


@njit(cache=True)
def place_walls(pos, vel, n_mobile, wall_radius, wall_phase, center, theta, omega):
    """Rigid rotation: wall k at center + R_k (cos(phi_k + theta), sin(phi_k + theta)).

    Velocities omega x r (omega > 0 counterclockwise, rad per reduced time).
    """
    place_walls_rotated(pos, vel, n_mobile, wall_radius, np.cos(wall_phase), np.sin(wall_phase),
                        center, theta, omega)


@njit(cache=True, inline="always")
def place_walls_rotated(pos, vel, n_mobile, wall_radius, cos_phase, sin_phase, center, theta,
                        omega):
    """As :func:`place_walls` with cos/sin of the wall phases precomputed (one sin/cos a step)."""
    ct = math.cos(theta)
    st = math.sin(theta)
    for k in range(wall_radius.shape[0]):
        c = cos_phase[k] * ct - sin_phase[k] * st
        s = sin_phase[k] * ct + cos_phase[k] * st
        i = n_mobile + k
        pos[i, 0] = center[0] + wall_radius[k] * c
        pos[i, 1] = center[1] + wall_radius[k] * s
        vel[i, 0] = -omega * wall_radius[k] * s
        vel[i, 1] = omega * wall_radius[k] * c


@njit(cache=True)
def wall_rotation_lanes(wall_phase):
    """The wall phases as rotation rows for :func:`place_walls_lanes`, flat (4 n_wall,) arrays:
    rot_cs[4k:4k+4] = (cos phi_k, sin phi_k, -sin phi_k, cos phi_k), so that
    (c, s) = rot_cs[4k:4k+2] cos theta + rot_cs[4k+2:4k+4] sin theta, and
    rot_sc[4k:4k+4] = (sin phi_k, cos phi_k, cos phi_k, -sin phi_k) for (s, c) likewise."""
    n_wall = wall_phase.shape[0]
    cos_phase = np.cos(wall_phase)  # as run_steps computed them before (np.cos, np.sin)
    sin_phase = np.sin(wall_phase)
    rot_cs = np.empty(4 * n_wall)
    rot_sc = np.empty(4 * n_wall)
    for k in range(n_wall):
        cp = cos_phase[k]
        sp = sin_phase[k]
        rot_cs[4 * k] = cp
        rot_cs[4 * k + 1] = sp
        rot_cs[4 * k + 2] = -sp
        rot_cs[4 * k + 3] = cp
        rot_sc[4 * k] = sp
        rot_sc[4 * k + 1] = cp
        rot_sc[4 * k + 2] = cp
        rot_sc[4 * k + 3] = -sp
    return rot_cs, rot_sc


@njit(cache=True, error_model="numpy", inline="always")
def place_walls_lanes(p, v, pb, pn, q, n_mobile, wall_radius, rot_cs, rot_sc, center, theta,
                      omega, limit, limit_near, pack):
    """:func:`place_walls_rotated` on Vec2 (x, y) lanes of the flat (2M,) views p, v, fused with
    the wall part of the two displacement tests: returns (moved, near_moved), moved True when a
    wall moved more than sqrt(limit) from its position in pb (the Verlet list's build),
    near_moved the near list's test (positions pn, :func:`first_half_disks`); with pack (the
    tangent step's records, :func:`run_steps`), each wall's (x, y, vx, vy) is also stored into
    its packed disk record, the flat (8M,) view q (kernels/contact.py :func:`pack_disks`; a
    wall's dr, dv there stay as they were packed).  Bitwise the scalar form:
    c = cos phi cos theta + (-sin phi) sin theta is cos phi cos theta - sin phi sin theta
    (a - b is a + (-b) in IEEE arithmetic), and the x velocity ((-omega) R) s is -omega R s of
    the scalar code, evaluated left to right."""
    xy = (0.0, 0.0)
    ct = math.cos(theta)
    st = math.sin(theta)
    origin = vpair(center[0], center[1])
    spin = vpair(-omega, omega)
    moved = False
    far = vsplat(0.0, xy)
    for kk in range(wall_radius.shape[0]):
        k = np.uint64(kk)
        r = 4 * k
        radius = wall_radius[k]
        cs = vload(rot_cs, r, xy) * ct + vload(rot_cs, r + np.uint64(2), xy) * st
        sc = vload(rot_sc, r, xy) * ct + vload(rot_sc, r + np.uint64(2), xy) * st
        x = 2 * (np.uint64(n_mobile) + k)
        pp = origin + radius * cs
        vel = (spin * radius) * sc
        vstore(p, x, pp)
        vstore(v, x, vel)
        if pack:
            vstore(q, 4 * x, vquad(vlane(pp, 0), vlane(pp, 1), vlane(vel, 0), vlane(vel, 1)))
        e = pp - vload(pb, x, xy)
        e2 = e * e
        if vlane(e2, 0) + vlane(e2, 1) > limit:
            moved = True
        e = pp - vload(pn, x, xy)
        e2 = e * e
        far = vselect(vgt(e2, far), e2, far)
    return moved, vlane(far, 0) + vlane(far, 1) > limit_near


@njit(cache=True, error_model="numpy")
def place_ring_walls(p, v, pb, pn, q, n_mobile, wall_radius, rot_cs, wall_group, center, ct, st,
                     omega, limit, limit_near, pack):
    """The walls of G rings (G = ct.shape[0] >= 1), each ring g turning at its own angle and
    angular velocity: wall k, of ring g = wall_group[k], at
    center + R_k (cos(phi_k + theta_g), sin(phi_k + theta_g)) with velocity
    omega[g] R_k (-sin(phi_k + theta_g), cos(phi_k + theta_g)), from ct[g] = cos theta_g,
    st[g] = sin theta_g (G,) and the phase rows rot_cs of :func:`wall_rotation_lanes`
    (rot_cs[4k] = cos phi_k, rot_cs[4k + 1] = sin phi_k).  p, v, pb, pn are flat (2M,) views
    (positions, velocities, positions at the Verlet build and at the near selection), q the
    flat (8M,) disk records (written with pack, as :func:`place_walls_lanes`).  Returns
    (moved, near_moved) with the tests of :func:`place_walls_lanes`.  Scalar code: the loop of
    the multi-ring geometries (the couette cell); the drum (G = 1) keeps
    :func:`place_walls_lanes`, so its floating-point operations are unchanged.  Not inlined:
    the drum's step keeps the code it had (one call a step costs nothing next to a step)."""
    cx = center[0]
    cy = center[1]
    moved = False
    far_x = 0.0
    far_y = 0.0
    for kk in range(wall_radius.shape[0]):
        k = np.uint64(kk)
        g = wall_group[k]
        cp = rot_cs[4 * k]
        sp = rot_cs[4 * k + np.uint64(1)]
        c = cp * ct[g] - sp * st[g]
        s = sp * ct[g] + cp * st[g]
        radius = wall_radius[k]
        w = omega[g]
        x = 2 * (np.uint64(n_mobile) + k)
        px = cx + radius * c
        py = cy + radius * s
        vx = -w * radius * s
        vy = w * radius * c
        p[x] = px
        p[x + np.uint64(1)] = py
        v[x] = vx
        v[x + np.uint64(1)] = vy
        if pack:
            r = 4 * x
            q[r] = px
            q[r + np.uint64(1)] = py
            q[r + np.uint64(2)] = vx
            q[r + np.uint64(3)] = vy
        ex = px - pb[x]
        ey = py - pb[x + np.uint64(1)]
        if ex * ex + ey * ey > limit:
            moved = True
        ex = px - pn[x]
        ey = py - pn[x + np.uint64(1)]
        far_x = max(far_x, ex * ex)
        far_y = max(far_y, ey * ey)
    return moved, far_x + far_y > limit_near


@njit(cache=True, inline="always")
def ring_motion(theta_start, omega):
    """(one_ring, turning, omega_frame) of a call's G rings (theta_start, omega (G,)): whether
    G = 1 (the drum), whether any ring turns, and the angular velocity [rad per sqrt(d_s/g)] of
    the frame in which V_drum is measured (the drum's ring; the lab frame, 0, with G > 1)."""
    one_ring = theta_start.shape[0] == 1
    turning = False
    for gg in range(theta_start.shape[0]):
        if omega[gg] != 0.0:
            turning = True
    return one_ring, turning, omega[0] if one_ring else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def place_rings(p, v, pb, pn, q, n_mobile, wall_radius, rot_cs, rot_sc, wall_group, center,
                theta_start, omega, dt, angle_step, ring_ct, ring_st, limit, limit_near, pack):
    """The walls of every ring at the end of step `angle_step` of the segment, ring g at angle
    theta_start[g] + omega[g] dt angle_step [rad]: the drum's one ring by
    :func:`place_walls_lanes`, G > 1 rings by :func:`place_ring_walls` (ring_ct, ring_st (G,)
    are its work arrays).  Flat (2M,) views p, v, pb, pn and the (8M,) records q as those
    functions take them; returns their (moved, near_moved).  The walls' part of the step for
    every run loop: one ring's angle is one expression, so the drum's walls are bitwise those
    the loops placed before."""
    if theta_start.shape[0] == 1:
        theta = theta_start[0] + omega[0] * dt * angle_step
        return place_walls_lanes(p, v, pb, pn, q, n_mobile, wall_radius, rot_cs, rot_sc,
                                 center, theta, omega[0], limit, limit_near, pack)
    for gg in range(theta_start.shape[0]):
        theta = theta_start[gg] + omega[gg] * dt * angle_step
        ring_ct[gg] = math.cos(theta)
        ring_st[gg] = math.sin(theta)
    return place_ring_walls(p, v, pb, pn, q, n_mobile, wall_radius, rot_cs, wall_group, center,
                            ring_ct, ring_st, omega, limit, limit_near, pack)


@njit(cache=True, error_model="numpy", inline="always")
def step_walls(k, turning, moved, near_moved, p, v, pb, pn, q, n_mobile, wall_radius, rot_cs,
               rot_sc, wall_group, center, theta_start, omega, dt, step, ring_ct, ring_st, limit,
               limit_near, pack):
    """The walls' part of step k (0-based) of a run loop's call, whose global step is `step`:
    :func:`place_rings` on the call's first step and on every step while a ring turns.  With
    every ring at rest the walls stay where the first step put them: each later step would write
    the same positions and velocities (theta is the same number each step), and their
    displacement test is then false (a wall that tripped it was followed by a rebuild).
    Returns the loop's (moved, near_moved), or-ed with the walls' two tests."""
    if k == 0 or turning:
        walls, walls_near = place_rings(p, v, pb, pn, q, n_mobile, wall_radius, rot_cs, rot_sc,
                                        wall_group, center, theta_start, omega, dt, step,
                                        ring_ct, ring_st, limit, limit_near, pack)
        return moved or walls, near_moved or walls_near
    return moved, near_moved


@njit(cache=True)
def place_walls_rings(pos, vel, n_mobile, wall_radius, wall_phase, wall_group, center, theta,
                      omega):
    """Put the walls of G rings at ring angles theta (G,) [rad] turning at omega (G,)
    [rad per sqrt(d_s/g)] (pos, vel (M, 2), in place): :func:`place_ring_walls` outside the run
    loop (the state's set-up)."""
    rot_cs, _ = wall_rotation_lanes(wall_phase)
    p = pos.reshape(pos.size)
    v = vel.reshape(vel.size)
    place_ring_walls(p, v, p.copy(), p.copy(), np.zeros(0), n_mobile, wall_radius, rot_cs,
                     wall_group, center, np.cos(theta), np.sin(theta), omega, math.inf,
                     math.inf, False)


@njit(cache=True)
def first_bad_disk(pos, vel, n_mobile):
    """The mobile disk where a blow-up started (-1 if none).

    A non-finite position is looked for first: after the drift only the disk whose velocity went
    bad has one, while the forces have already spread non-finite velocities to its neighbours.
    """
    for i in range(n_mobile):
        if not (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1])):
            return i
    for i in range(n_mobile):
        if not (math.isfinite(vel[i, 0]) and math.isfinite(vel[i, 1])):
            return i
    return -1


@njit(cache=True)
def compute_forces(pos, vel, diam, force, q, cd, md, pairs, npairs, prm, fdf, ncontact,
                   branch_count, tangent_on):
    """Contact forces of Eq. (1) from the pair list and its per-pair contact distances cd and
    smaller diameters md: with tangent_on, forces and tangent forces on the packed records of
    kernels/contact.py (disk records q (M, 8), force records fdf (M, 4), written); without,
    forces from pos, vel into force (M, 2).  prm[P_CAP] != 0 caps with the elastic normal
    force (config model.coulomb_cap = "elastic", kernels/contact.py)."""
    elastic_cap = prm[P_CAP] != 0.0
    if tangent_on:
        return accumulate_forces_jvp_packed(q, cd, md, pairs, npairs, prm[P_KN], prm[P_GN],
                                            prm[P_GT], prm[P_MU], fdf, ncontact, branch_count,
                                            PAIR_TOKEN, elastic_cap)
    return accumulate_forces_w(pos, vel, cd, md, pairs, npairs, prm[P_KN], prm[P_GN], prm[P_GT],
                               prm[P_MU], force, ncontact, PAIR_TOKEN, elastic_cap)


@njit(cache=True, inline="always", error_model="numpy")
def first_half_disks(p, v, f, pb, pn, dp, dv, q, fdf, kick, i0, n_groups, half_g, dt, limit,
                     limit_near, rescale, scale, before, before_si, w_r, w_v, tangent_on, packed,
                     token):
    """The body of :func:`first_half_step`: its pass over n_groups groups of len(token) // 2
    consecutive disks (len(token) = 4: two disks on Vec4 lanes (x_i, y_i, x_i+1, y_i+1); 2: one
    disk on Vec2 lanes (x_i, y_i); kernels/simd.py :func:`lanes_token`) from disk i0 on, half_g
    being (0, half g) in the lanes of each disk.  Returns (moved, near_moved): moved True when
    one of them moved more than sqrt(limit) from pb (the Verlet list's test), near_moved True
    when max (x - x_n)^2 + max (y - y_n)^2 over them exceeds limit_near, pn = (x_n, y_n) the
    positions at the near list's selection (kernels/neighbors.py :func:`select_near_pairs`): a
    bound on the largest squared displacement that needs no branch, so it trips whenever a disk
    has moved more than sqrt(limit_near), and at worst when one has moved sqrt(limit_near / 2).
    The lane loops over the constant number of disks of a group are unrolled by
    LLVM, so lane indices are constants.

    The loop over the groups is in here, not in the caller: Numba's inliner binds the eleven
    array arguments to new variables, with an (atomic) reference count increment and decrement
    of each every time the body is entered, which the reference-count pruner does not remove
    across the body's branches; entered once per group they made the whole step three to
    five times slower, entered once per pass they cost what the pass's own arguments do."""
    q4 = (0.0, 0.0, 0.0, 0.0)
    nd = len(token) // 2
    moved = False
    far = vsplat(0.0, token)
    for jj in range(n_groups):
        i = i0 + np.uint64(nd) * np.uint64(jj)
        x = np.uint64(2) * i
        y = np.uint64(8) * i  # disk record of i; i + d's at y + 8 d
        z = np.uint64(4) * i  # force record of i; i + d's at z + 4 d
        w = vload(kick, x, token)
        if tangent_on and packed:
            fv = vsplat(0.0, token)
            dfv = vsplat(0.0, token)
            for d in range(nd):
                g = vload(fdf, z + np.uint64(4 * d), q4)
                fv = vinsert(vinsert(fv, 2 * d, vlane(g, 0)), 2 * d + 1, vlane(g, 1))
                dfv = vinsert(vinsert(dfv, 2 * d, vlane(g, 2)), 2 * d + 1, vlane(g, 3))
        else:
            fv = vload(f, x, token)
            dfv = vload(fdf, x, token) if tangent_on else fv  # fv: not read without the tangent
        vv = vload(v, x, token) + (w * fv - half_g)
        vstore(v, x, vv)
        pp = vload(p, x, token) + dt * vv
        vstore(p, x, pp)
        e = pp - vload(pb, x, token)
        e2 = e * e
        for d in range(nd):
            if vlane(e2, 2 * d) + vlane(e2, 2 * d + 1) > limit:
                moved = True
        en = pp - vload(pn, x, token)
        en2 = en * en
        far = vselect(vgt(en2, far), en2, far)
        if tangent_on:
            dpv = vload(dp, x, token)
            dvv = vload(dv, x, token)
            if rescale:
                dpv = dpv * scale
                dvv = dvv * scale
                dfv = dfv * scale
            a = dpv * dpv
            b = dvv * dvv
            for d in range(nd):
                b0 = vlane(b, 2 * d)
                b1 = vlane(b, 2 * d + 1)
                sr = vlane(a, 2 * d) + vlane(a, 2 * d + 1)
                before[i + np.uint64(d)] = (sr + b0) + b1
                before_si[i + np.uint64(d)] = w_r * sr + w_v * (b0 + b1)
            dvv = dvv + w * dfv
            vstore(dv, x, dvv)
            dpv = dpv + dt * dvv
            vstore(dp, x, dpv)
            for d in range(nd if packed else 0):
                r = y + np.uint64(8 * d)
                vstore(q, r, vquad(vlane(pp, 2 * d), vlane(pp, 2 * d + 1), vlane(vv, 2 * d),
                                   vlane(vv, 2 * d + 1)))
                vstore(q, r + np.uint64(4), vquad(vlane(dpv, 2 * d), vlane(dpv, 2 * d + 1),
                                                  vlane(dvv, 2 * d), vlane(dvv, 2 * d + 1)))
    far_x = 0.0
    far_y = 0.0
    for d in range(nd):
        far_x = max(far_x, vlane(far, 2 * d))
        far_y = max(far_y, vlane(far, 2 * d + 1))
    return moved, far_x + far_y > limit_near


@njit(cache=True)
def kick_factors(inv_mass, n_mobile, half):
    """(2 n_mobile,): kick[2 i] = kick[2 i + 1] = half * inv_mass[i], the half-kick factor of
    mobile disk i in both lanes of its (x, y), as :func:`first_half_step` loads it."""
    kick = np.empty(2 * n_mobile)
    for ii in range(n_mobile):
        kick[2 * ii] = half * inv_mass[ii]
        kick[2 * ii + 1] = half * inv_mass[ii]
    return kick


@njit(cache=True, error_model="numpy")
def first_half_step(p, v, f, pb, pn, dp, dv, q, fdf, kick, n_mobile, half, g, dt, limit,
                    limit_near, scale, before, before_si, w_r, w_v, tangent_on, packed):
    """The first per-disk pass of :func:`run_steps` on flat views: half kick and drift of the
    mobile disks and their two displacement tests (returned: (moved, near_moved) of
    :func:`first_half_disks`, from the positions pb at the Verlet list's build and pn at the
    near list's selection); with the tangent, the pending renormalisation by scale, the squared
    norms before the step (before, before_si) and the tangent's half kick and drift.

    p, v, f, pb, dp, dv are flat (2M,) views of (M, 2) arrays (updated: p, v, dp, dv).  With the
    tangent and packed, the forces come from the packed records of kernels/contact.py instead of
    f: fdf, the flat (4M,) view of the force records (M, 4) = (fx, fy, dfx, dfy) of the last pair
    loop, and each mobile disk's new (x, y, vx, vy, dx, dy, dvx, dvy) is stored into q, the flat
    (8M,) view of the disk records (M, 8), for the pair loop (:func:`run_steps`); with the
    tangent and not packed, from f and fdf the flat (2M,) view of dF (M, 2), q not written
    (kernels/frictional.py :func:`~granchaos.kernels.frictional.run_steps_frictional`).  fdf is
    read only: the renormalised dF is not stored back, the pair loop overwrites it.

    One body, :func:`first_half_disks`, for two disks a block on Vec4 lanes
    (x_i, y_i, x_i+1, y_i+1) and for an odd last disk on Vec2 lanes; each lane is the scalar IEEE
    operation (w f_x - 0.0 is w f_x bitwise, so the gravity term rides in the y lanes) and w is
    loaded from kick[2 i] = kick[2 i + 1] = half * inv_mass[i]."""
    xy = (0.0, 0.0)
    xyxy = (0.0, 0.0, 0.0, 0.0)
    half_g = vpair(0.0, half * g)
    half_g4 = vinsert(vinsert(vsplat(0.0, xyxy), 1, half * g), 3, half * g)
    rescale = scale != 1.0
    moved, near_moved = first_half_disks(p, v, f, pb, pn, dp, dv, q, fdf, kick, np.uint64(0),
                                         n_mobile // 2, half_g4, dt, limit, limit_near, rescale,
                                         scale, before, before_si, w_r, w_v, tangent_on,
                                         packed, xyxy)
    if n_mobile % 2 == 1:
        last, last_near = first_half_disks(p, v, f, pb, pn, dp, dv, q, fdf, kick,
                                           np.uint64(n_mobile - 1), 1, half_g, dt, limit,
                                           limit_near, rescale, scale, before, before_si, w_r,
                                           w_v, tangent_on, packed, xy)
        moved = moved or last
        near_moved = near_moved or last_near
    return moved, near_moved


@njit(cache=True, error_model="numpy")
def second_half_step(v, f, fdf, dp, dv, inv_mass, ncontact, n_mobile, half, g, before,
                     before_si, w_r, w_v, tangent_on, packed, spin_sq, p, center, omega):
    """The second per-disk pass of :func:`run_steps`, on Vec2 (x, y) lanes: the half kick of v
    (and dv; flat (2M,) views, updated; dp read) and the reductions of the step, each summed disk
    by disk in disk order: returns (V^2, rattlers, num, den, total, total2, den_all, num_si,
    den_si, V_drum^2).  The forces come from f (flat (2M,)), with the tangent and packed from
    the force records fdf (flat (4M,) view of (M, 4) = (fx, fy, dfx, dfy),
    :func:`first_half_step`), with the tangent and not packed from f and fdf the flat (2M,) dF.
    With spin_sq of length M (else length 0), disk i's squared norm is
    |dr_i|^2 + |dv_i|^2 + spin_sq[i], the last term added after the others (the spin term of
    the frictional norm, kernels/frictional.py :func:`spin_second_half`).
    V_drum^2 = sum_i |v_i - omega z x (r_i - c)|^2 (p the flat positions, center c), bitwise
    :func:`drum_frame_speed` squared; V^2 itself with the drum at rest (omega = 0)."""
    xy = (0.0, 0.0)
    half_g = vpair(0.0, half * g)
    v2 = 0.0
    rattlers = 0
    num = 0.0
    den = 0.0
    total = 0.0
    total2 = 0.0
    den_all = 0.0
    num_si = 0.0
    den_si = 0.0
    turning = omega != 0.0
    spin = spin_sq.shape[0] > 0
    cx = center[0]
    cy = center[1]
    v2_drum = 0.0
    for ii in range(n_mobile):
        i = np.uint64(ii)
        x = 2 * i
        z = np.uint64(4) * i
        w = half * inv_mass[i]
        fv = vload(fdf, z, xy) if tangent_on and packed else vload(f, x, xy)
        vv = vload(v, x, xy) + (w * fv - half_g)
        vstore(v, x, vv)
        q = vv * vv
        v2 += vlane(q, 0) + vlane(q, 1)
        if turning:
            v2_drum += drum_frame_term(vlane(vv, 0), vlane(vv, 1), p[x], p[x + np.uint64(1)],
                                       omega, cx, cy)
        nc = ncontact[i]
        if nc <= 1:
            rattlers += 1
        if tangent_on:
            dfv = vload(fdf, z + np.uint64(2), xy) if packed else vload(fdf, x, xy)
            dvv = vload(dv, x, xy) + w * dfv
            vstore(dv, x, dvv)
            dpv = vload(dp, x, xy)
            a = dpv * dpv
            b = dvv * dvv
            b0 = vlane(b, 0)
            b1 = vlane(b, 1)
            sr = vlane(a, 0) + vlane(a, 1)
            sq = (sr + b0) + b1
            if spin:
                sq += spin_sq[i]
            bi = before[i]
            total += sq
            total2 += sq * sq
            den_all += bi
            if nc > 1:
                num += sq
                den += bi
                num_si += w_r * sr + w_v * (b0 + b1)
                den_si += before_si[i]
    if not turning:
        v2_drum = v2
    return v2, rattlers, num, den, total, total2, den_all, num_si, den_si, v2_drum


@njit(cache=True, error_model="numpy")
def run_steps(disks, tangent, rings, n_mobile, segment_step, prm, pairs, npairs, nsteps,
              tangent_on, out, metric, growth, renorm_phase):
    """Advance state (and tangent when tangent_on) by nsteps; record per-step observables.

    Arguments, tuples of arrays in the orders of kernels/layout.py: disks
    (:data:`~granchaos.kernels.layout.Disks`: pos, vel, force (M, 2), updated in place, diam,
    is_wall, inv_mass, pos_at_build, ncontact), tangent
    (:data:`~granchaos.kernels.layout.TangentRows`: dpos, dvel, dforce (M, 2), updated in place;
    (1, 2) placeholders without the tangent), rings (:data:`~granchaos.kernels.layout.Rings`:
    wall_radius, wall_phase, wall_group, center, theta_start, omega), out
    (:data:`~granchaos.kernels.layout.Outputs`, the per-step outputs below); pairs, npairs the
    Verlet list (P, 2) int64 and its length; prm the packed parameters (P_*).
    Rings: theta_start, omega (G,) float64 [rad, rad per sqrt(d_s/g)],
    G >= 1; ring g's angle at the end of this call's step k is
    theta_start[g] + omega[g] * dt * (segment_step + k + 1), omega constant over the call, and
    wall disk k sits at angle wall_phase[k] + theta_{wall_group[k]}.  With G = 1 (the drum) the
    walls are placed by :func:`place_walls_lanes` exactly as before the rings (bit for bit);
    with G > 1 by :func:`place_ring_walls`, and out_speed_drum is then the lab-frame V (no one
    frame turns with all rings).
    Outputs (nsteps,): global speed V = sqrt(sum |v_i|^2) over mobile disks, number of contacts,
    lambda (NaN when the tangent is off or no non-rattler carries perturbation), rattler count,
    largest overlap -delta / min(d_i, d_j) of any pair; out_speed_drum the global speed in the
    drum's rotating frame (:func:`drum_frame_speed`, summed in the second half kick's pass);
    out_torque_0, out_torque_1 the z-torques [m_s g d_s] about center exerted by the mobile disks
    on the wall disks of ring 0 and ring 1 (:func:`ring_torques`, from the step's contact forces;
    out_torque_1 NaN with one ring); ncontact (M,) int64 holds the last step's per-disk contact
    counts.  The run stops early on a
    non-finite speed or an overlap beyond prm[P_OVERLAP] times the smaller diameter of a pair.

    Localisation and metric variants of the tangent vector (all NaN when the tangent is off), from
    the squared per-disk norms sq_i = |dr_i|^2 + |dv_i|^2 of the same loop: out_pr the participation
    ratio (sum sq)^2 / (n_mobile sum sq^2) over all mobile disks; out_lambda_all the growth rate
    of the norm over all mobile disks (no rattler exclusion); out_lambda_si the growth rate over
    the non-rattlers with the metric metric[0] |dr_i|^2 + metric[1] |dv_i|^2 (metric = (d_s^2,
    (g d_s)) in m^2 and m^2/s^2: the norm of the perturbation in SI units).  These are additions:
    every other output is bitwise that of the loop without them.

    Selected growth rate and rattler projection (tangent only; :func:`start_selection`): growth
    (4,) = (exclusion code, w_r, w_v, project).  With a non-zero exclusion code (SEL_NON_RATTLERS,
    SEL_NONE, SEL_NO_WALL_CONTACTS) out_lambda_sel is the growth rate with the metric
    w_r |dr_i|^2 + w_v |dv_i|^2 over that set of mobile disks (:func:`selected_sums`), else NaN.
    With project != 0 the rattlers' rows of (dr, dv, dF) are set to zero after every step
    (:func:`project_out_rattlers`) and the vector is renormalised by its norm over the
    non-rattlers (out_pr and out_lambda_all are those of the vector before the projection).
    growth = (0, 0, 0, 0) leaves every other output bitwise as without it.

    Renormalisation schedule: the tangent is renormalised to unit norm over all mobile disks
    (its (dr, dv); dF with it) on the steps where renorm_phase + 1 >= n, n = int(prm[P_RENORM])
    (0: never; 1: every step, the paper's engine), renorm_phase counting the steps since the
    last renormalisation (0 after one).  With out_local of length nsteps (else length 0, not
    written), out_local[k] = ln |du| / (n dt) on those steps (|du| the norm divided by, before
    it; reduced units), NaN on the others: with n = qr_every this is the spectrum kernel's
    (kernels/spectrum.py :func:`run_steps_k`) K = 1 QR, R_00 = |du|, bit for bit.

    The per-disk passes (:func:`first_half_step`, :func:`second_half_step`,
    :func:`place_walls_lanes`) index flat (2M,) views with unsigned indices and put a disk's
    (x, y) in SIMD lanes (kernels/simd.py), and the Verlet-list test of :func:`needs_rebuild` is
    evaluated inside the drift and the wall placement instead of in a pass of its own; each lane
    is the scalar IEEE operation and every sum adds one disk at a time in disk order, so results
    are bitwise those of the plain (M, 2) form (tests/test_integrate_lanes.py).

    With the tangent, packed working records (kernels/contact.py :data:`DISK_RECORD`): the JVP
    pair loop reads each disk's (r, v, dr, dv) from one disk record q (M, 8), written by the drift
    (mobile disks) and the wall placement (walls; their dr, dv, never changed in a call, are
    those packed at its start: zero as the tangent is set up), and writes (F, dF) into one
    force record fdf (M, 4), which the two half kicks read.  pos, vel, dpos, dvel stay the
    state (the list build, the displacement test and the second kick use them); force and
    dforce are filled from fdf before every return.  Only the memory layout differs: every
    result is bitwise that of the (M, 2) arrays.  The state-only step keeps force (M, 2) and
    the (M, 2) pair loop (packed it measured slower, benchmarks/README.md).  Both pair loops
    read each pair's contact distance cd = (d_i + d_j)/2 and smaller diameter
    md = min(d_i, d_j), written with every near-list selection.

    The pair loops run over the near list (kernels/neighbors.py
    :func:`select_near_pairs`): the Verlet pairs within prm[P_NEAR] skins of contact, selected at
    the start of the call, after every list build, and whenever the branch-free bound of the
    first pass (:func:`first_half_disks`) or of the wall placement says that a disk may have
    moved NEAR_MOVE reaches since the last selection (:func:`start_near_list`,
    :func:`refresh_lists`); a list that lasts fewer than NEAR_MIN_LIFE steps is widened to the
    whole Verlet list until the next build.  It holds every pair in contact, in the Verlet
    list's order, so every sum adds the same terms in the same order: all results are bitwise
    those of the loop over the whole list, for any reach, while a settled pile's loop visits
    about 13 % fewer pairs.  The Verlet list itself, its builds and its displacement test
    do not depend on the near list.

    Returns (status, steps_done, bad_disk, other_disk, pairs, npairs, n_rebuilds,
    renorm_phase).
    """
    pos, vel, force, diam, is_wall, inv_mass, pos_at_build, ncontact = disks
    dpos, dvel, dforce = tangent
    wall_radius, wall_phase, wall_group, center, theta_start, omega = rings
    (out_speed, out_contacts, out_lambda, out_rattlers, out_overlap, out_pr, out_lambda_all,
     out_lambda_si, out_lambda_sel, out_local, out_speed_drum, out_torque_0, out_torque_1) = out
    dt = prm[P_DT]
    g = prm[P_G]
    skin = prm[P_SKIN]
    limit = 0.25 * skin * skin
    reach = prm[P_NEAR] * skin
    near, cd, md, nnear, pos_at_near, limit_near = start_near_list(pos, diam, pairs, npairs, reach)
    pn = pos_at_near.reshape(pos_at_near.size)
    wide = False  # the near list widened to the whole Verlet list (NEAR_MIN_LIFE)
    selected_at = 0
    renorm_every = int(prm[P_RENORM])
    rate = 1.0 / (renorm_every * dt) if renorm_every > 0 else math.nan
    record_local = out_local.shape[0] > 0
    half = 0.5 * dt
    before = np.zeros(n_mobile)
    before_si = np.zeros(n_mobile)
    w_r = metric[0]
    w_v = metric[1]
    branch_count = np.zeros(3, dtype=np.int64)
    n_rebuilds = 0
    rot_cs, rot_sc = wall_rotation_lanes(wall_phase)
    one_ring, turning, omega_frame = ring_motion(theta_start, omega)
    ring_ct = np.empty(theta_start.shape[0])
    ring_st = np.empty(theta_start.shape[0])
    p = pos.reshape(pos.size)
    v = vel.reshape(vel.size)
    pb = pos_at_build.reshape(pos_at_build.size)
    dp = dpos.reshape(dpos.size)
    dv = dvel.reshape(dvel.size)
    f = force.reshape(force.size)
    # The packed records of the tangent step; empty, never read or written, without the tangent
    # (dpos, dvel, dforce may then be (1, 2) placeholders).
    m = pos.shape[0] if tangent_on else 0
    q = np.zeros((m, DISK_RECORD))
    fdf = np.zeros((m, FORCE_RECORD))
    if tangent_on:
        pack_disks(pos, vel, dpos, dvel, q)
        pack_forces(force, dforce, fdf)
    qf = q.reshape(q.size)
    ff = fdf.reshape(fdf.size)
    kick = kick_factors(inv_mass, n_mobile, half)
    # Renormalisation is applied lazily, fused into the next step's first pass.
    scale = 1.0
    sel, project, before_sel, nwall = start_selection(growth, n_mobile, pos.shape[0], tangent_on)
    no_spin = np.zeros(0)
    for k in range(nsteps):
        if sel != SEL_OFF:
            selected_norms_before(dp, dv, scale, n_mobile, growth[1], growth[2], before_sel)
        moved, near_moved = first_half_step(p, v, f, pb, pn, dp, dv, qf, ff, kick, n_mobile, half,
                                            g, dt, limit, limit_near, scale, before, before_si,
                                            w_r, w_v, tangent_on, True)
        scale = 1.0
        moved, near_moved = step_walls(k, turning, moved, near_moved, p, v, pb, pn, qf,
                                       n_mobile, wall_radius, rot_cs, rot_sc, wall_group,
                                       center, theta_start, omega, dt, segment_step + k + 1,
                                       ring_ct, ring_st, limit, limit_near, tangent_on)
        if moved or near_moved:
            (pairs, npairs, near, cd, md, nnear, limit_near, wide,
             selected_at) = refresh_lists(pos, diam, is_wall, skin, reach, pairs, npairs,
                                          pos_at_build, near, cd, md, pos_at_near, moved, k,
                                          selected_at, wide)
            if moved:
                n_rebuilds += 1
        worst, wi, wj, contacts = compute_forces(pos, vel, diam, force, q, cd, md, near, nnear,
                                                 prm, fdf, ncontact, branch_count, tangent_on)
        if sel == SEL_NO_WALL_CONTACTS:
            count_wall_contacts(pos, cd, near, nnear, n_mobile, nwall)
        (v2, rattlers, num, den, total, total2, den_all, num_si, den_si,
         v2_drum) = second_half_step(v, f, ff, dp, dv, inv_mass, ncontact, n_mobile, half, g,
                                     before, before_si, w_r, w_v, tangent_on, True, no_spin,
                                     p, center, omega_frame)
        if sel != SEL_OFF:
            num_sel, den_sel = selected_sums(dp, dv, ncontact, nwall, n_mobile, growth[1],
                                             growth[2], sel, before_sel)
            out_lambda_sel[k] = growth_rate(num_sel, den_sel, dt)
        else:
            out_lambda_sel[k] = math.nan
        # the norm the vector is renormalised by: after the projection, its non-rattler part
        norm2 = project_out_rattlers(dp, dv, ff, ncontact, n_mobile) if project else total
        out_speed[k] = math.sqrt(v2)
        out_speed_drum[k] = math.sqrt(v2_drum)
        tq0, tq1 = ring_torques(p, f, ff, tangent_on, n_mobile, wall_group, center)
        out_torque_0[k] = tq0
        out_torque_1[k] = math.nan if one_ring else tq1
        out_contacts[k] = contacts
        out_rattlers[k] = rattlers
        out_overlap[k] = worst
        growth_outputs(k, tangent_on, num, den, total, total2, den_all, n_mobile, dt,
                       out_lambda, out_pr, out_lambda_all)
        out_lambda_si[k] = growth_rate(num_si, den_si, dt) if tangent_on else math.nan
        renorm_now = renorm_every > 0 and renorm_phase + 1 >= renorm_every
        if renorm_now:
            renorm_phase = 0
            if norm2 > 0.0:
                scale = 1.0 / math.sqrt(norm2)
        else:
            renorm_phase += 1
        if record_local:
            out_local[k] = local_exponent(norm2, rate) if renorm_now else math.nan
        if not math.isfinite(v2):
            finish_tangent(fdf, force, dpos, dvel, dforce, n_mobile, scale, tangent_on)
            return (STATUS_NAN, k, first_bad_disk(pos, vel, n_mobile), -1, pairs, npairs,
                    n_rebuilds, renorm_phase)
        if worst > prm[P_OVERLAP]:
            finish_tangent(fdf, force, dpos, dvel, dforce, n_mobile, scale, tangent_on)
            return STATUS_OVERLAP, k, wi, wj, pairs, npairs, n_rebuilds, renorm_phase
    finish_tangent(fdf, force, dpos, dvel, dforce, n_mobile, scale, tangent_on)
    return STATUS_OK, nsteps, -1, -1, pairs, npairs, n_rebuilds, renorm_phase


@njit(cache=True, error_model="numpy")
def ring_torques(p, f, ff, tangent_on, n_mobile, wall_group, center):
    """(T_0, T_1): the z-torques [m_s g d_s] about center (2,) [d_s] of the contact forces on
    the wall disks of ring 0 and of ring 1 (wall_group (M - n_mobile,) int64), each force
    applied at its wall disk's centre: T_g = sum_{k in g} (x_k - c_x) F_y,k - (y_k - c_y) F_x,k,
    summed wall disk by wall disk in disk order.  Walls never touch walls (the pair list has no
    wall-wall pair), so F_k is the force the mobile disks exert on wall disk k.  p: flat (2M,)
    positions; the forces are read from the force records ff (flat (4M,), (fx, fy, dfx, dfy))
    with the tangent, else from f (flat (2M,)).  Reads only: every other result of the loop
    is unchanged.  Rings g >= 2 are not summed."""
    cx = center[0]
    cy = center[1]
    t0 = 0.0
    t1 = 0.0
    m = p.shape[0] // 2
    for i in range(n_mobile, m):
        if tangent_on:
            fx = ff[4 * i]
            fy = ff[4 * i + 1]
        else:
            fx = f[2 * i]
            fy = f[2 * i + 1]
        tau = (p[2 * i] - cx) * fy - (p[2 * i + 1] - cy) * fx
        g = wall_group[i - n_mobile]
        if g == 0:
            t0 += tau
        elif g == 1:
            t1 += tau
    return t0, t1


@njit(cache=True, inline="always")
def drum_frame_term(vx, vy, x, y, omega, cx, cy):
    """|v - omega z x (r - c)|^2 of one disk at r = (x, y) with velocity v = (vx, vy): its
    squared speed in the frame turning with the drum (angular velocity omega about c), the one
    definition every loop sums disk by disk in disk order."""
    ux = vx + omega * (y - cy)
    uy = vy - omega * (x - cx)
    return ux * ux + uy * uy


@njit(cache=True, error_model="numpy")
def drum_frame_speed(pos, vel, n_mobile, center, omega, v2):
    """V_drum = sqrt(sum_i |v_i - omega z x (r_i - c)|^2) over the mobile disks: the global speed
    in the frame that turns with the drum (angular velocity omega about center c), reduced
    units; pos, vel (M, 2).  With the drum at rest it is sqrt(v2), v2 = sum_i |v_i|^2 the
    lab-frame sum of the same step, bit for bit V.  The run loops sum :func:`drum_frame_term`
    in their last per-disk pass; this is the same sum, for tests and analysis."""
    if omega == 0.0:
        return math.sqrt(v2)
    s = 0.0
    for i in range(n_mobile):
        s += drum_frame_term(vel[i, 0], vel[i, 1], pos[i, 0], pos[i, 1], omega, center[0],
                             center[1])
    return math.sqrt(s)


@njit(cache=True)
def start_near_list(pos, diam, pairs, npairs, reach):
    """The near list at the start of a run call: buffers near (P, 2), cd, md (P,) sized like
    the Verlet buffer pairs (P, 2), filled by kernels/neighbors.py :func:`select_near_pairs`
    (reach in reduced units); returns (near, cd, md, nnear, pos_at_near, limit_near), the
    positions of the selection and the squared move that trips the next one.  Shared by
    :func:`run_steps` and kernels/spectrum.py."""
    near = np.empty_like(pairs)
    cd = np.zeros(near.shape[0])
    md = np.zeros(near.shape[0])
    nnear = select_near_pairs(pos, diam, pairs, npairs, reach, near, cd, md)
    return near, cd, md, nnear, pos.copy(), (NEAR_MOVE * reach) ** 2


@njit(cache=True)
def refresh_lists(pos, diam, is_wall, skin, reach, pairs, npairs, pos_at_build, near, cd, md,
                  pos_at_near, rebuild, k, selected_at, wide):
    """Step k's list upkeep, called when a displacement test tripped: with rebuild, a new
    Verlet list from pos (pos_at_build updated, the near arrays grown to its buffer); then the
    near list selected again (kernels/neighbors.py :func:`select_near_pairs`; reach in reduced
    units), widened to the whole Verlet list (reach = skin) when the last selection lasted
    fewer than NEAR_MIN_LIFE steps, until the next build.  Returns (pairs, npairs, near, cd, md,
    nnear, limit_near, wide, selected_at), limit_near the squared move that trips the next
    selection.  Shared by :func:`run_steps` and kernels/spectrum.py."""
    if rebuild:
        pairs, npairs = build_pairs(pos, diam, is_wall, skin, pairs)
        pos_at_build[:, :] = pos
        if near.shape[0] < npairs:
            near = np.empty_like(pairs)
            cd = np.zeros(near.shape[0])
            md = np.zeros(near.shape[0])
        wide = False
    elif k - selected_at < NEAR_MIN_LIFE:
        wide = True
    span = skin if wide else reach
    nnear = select_near_pairs(pos, diam, pairs, npairs, span, near, cd, md)
    pos_at_near[:, :] = pos
    return pairs, npairs, near, cd, md, nnear, (NEAR_MOVE * span) ** 2, wide, k


@njit(cache=True, inline="always")
def scale_row(dpos, dvel, dforce, i, scale):
    """Multiply row i of the tangent vector (dr, dv, dF) by scale."""
    dpos[i, 0] *= scale
    dpos[i, 1] *= scale
    dvel[i, 0] *= scale
    dvel[i, 1] *= scale
    dforce[i, 0] *= scale
    dforce[i, 1] *= scale


@njit(cache=True)
def finish_scaling(dpos, dvel, dforce, n_mobile, scale, tangent_on):
    """Apply a pending renormalisation so the tangent leaves the kernel at unit norm."""
    if tangent_on and scale != 1.0:
        for i in range(n_mobile):
            scale_row(dpos, dvel, dforce, i, scale)


@njit(cache=True)
def finish_tangent(fdf, force, dpos, dvel, dforce, n_mobile, scale, tangent_on):
    """Before :func:`run_steps` returns, with the tangent: the forces and tangent forces out of
    the force records fdf (M, 4) into force, dforce (M, 2), then the pending renormalisation
    (:func:`finish_scaling`)."""
    if tangent_on:
        unpack_forces(fdf, force, dforce)
    finish_scaling(dpos, dvel, dforce, n_mobile, scale, tangent_on)


# Exclusion codes of the selected growth rate (growth[0] of :func:`run_steps`).
SEL_OFF = 0
SEL_NON_RATTLERS = 1  # mobile disks with more than one contact (walls included) at this step
SEL_NONE = 2  # every mobile disk
SEL_NO_WALL_CONTACTS = 3  # mobile disks with more than one contact with other mobile disks


@njit(cache=True)
def start_selection(growth, n_mobile, n_disks, tangent_on):
    """Unpack growth (4,) of :func:`run_steps`: returns (exclusion code, project, before_sel
    (n_mobile,) scratch for the squared norms before a step, nwall (n_disks,) int64 scratch for
    the wall-contact counts); code SEL_OFF and project False without the tangent."""
    sel = int(growth[0]) if tangent_on else SEL_OFF
    project = tangent_on and growth[3] != 0.0
    before_sel = np.zeros(n_mobile if sel != SEL_OFF else 0)
    nwall = np.zeros(n_disks if sel == SEL_NO_WALL_CONTACTS else 0, np.int64)
    return sel, project, before_sel, nwall


@njit(cache=True)
def selected_norms_before(dp, dv, scale, n_mobile, w_r, w_v, before_sel):
    """before_sel[i] = w_r |dr_i|^2 + w_v |dv_i|^2 of the tangent as the step starts (flat (2M,)
    views dp, dv times the pending renormalisation scale, as :func:`first_half_step` applies it)."""
    for i in range(n_mobile):
        x = 2 * i
        ax = dp[x] * scale
        ay = dp[x + 1] * scale
        bx = dv[x] * scale
        by = dv[x + 1] * scale
        before_sel[i] = w_r * (ax * ax + ay * ay) + w_v * (bx * bx + by * by)


@njit(cache=True)
def count_wall_contacts(pos, cd, near, nnear, n_mobile, nwall):
    """nwall[i] = number of wall disks touching mobile disk i, over the near list near (P, 2)
    with contact distances cd (the pair loop's list, which holds every contact), by the pair
    loop's own test: in contact unless |r_i - r_j| - cd > 0 (kernels/contact.py)."""
    nwall[:] = 0
    for kk in range(nnear):
        i = near[kk, 0]
        j = near[kk, 1]
        if i >= n_mobile and j >= n_mobile:
            continue
        if i < n_mobile and j < n_mobile:
            continue
        rx = pos[i, 0] - pos[j, 0]
        ry = pos[i, 1] - pos[j, 1]
        if not (math.sqrt(rx * rx + ry * ry) - cd[kk] > 0.0):
            nwall[min(i, j)] += 1


@njit(cache=True)
def selected_sums(dp, dv, ncontact, nwall, n_mobile, w_r, w_v, sel, before_sel):
    """(num, den) of the selected growth rate: the sums of w_r |dr_i|^2 + w_v |dv_i|^2 after the
    step (flat views dp, dv) and of before_sel[i] over the mobile disks i of the exclusion code
    sel (SEL_NON_RATTLERS: ncontact[i] > 1; SEL_NONE: all; SEL_NO_WALL_CONTACTS:
    ncontact[i] - nwall[i] > 1), the set taken at this step for both norms."""
    num = 0.0
    den = 0.0
    for i in range(n_mobile):
        if sel == SEL_NON_RATTLERS and ncontact[i] <= 1:
            continue
        if sel == SEL_NO_WALL_CONTACTS and ncontact[i] - nwall[i] <= 1:
            continue
        x = 2 * i
        num += (w_r * (dp[x] * dp[x] + dp[x + 1] * dp[x + 1])
                + w_v * (dv[x] * dv[x] + dv[x + 1] * dv[x + 1]))
        den += before_sel[i]
    return num, den


@njit(cache=True)
def project_out_rattlers(dp, dv, fdf_flat, ncontact, n_mobile):
    """Zero the rattlers' (ncontact <= 1) rows of the tangent: dr, dv (flat (2M,) views) and the
    stored tangent force dF (lanes 2, 3 of each force record, flat (4M,) view).  Returns the
    squared reduced norm of the projected vector over the mobile disks (the renormalisation's)."""
    total = 0.0
    for i in range(n_mobile):
        x = 2 * i
        if ncontact[i] <= 1:
            dp[x] = 0.0
            dp[x + 1] = 0.0
            dv[x] = 0.0
            dv[x + 1] = 0.0
            fdf_flat[4 * i + 2] = 0.0
            fdf_flat[4 * i + 3] = 0.0
        else:
            total += ((dp[x] * dp[x] + dp[x + 1] * dp[x + 1]) + dv[x] * dv[x]) + dv[x + 1] * dv[x + 1]
    return total


@njit(cache=True, inline="always")
def growth_rate(num, den, dt):
    """lambda = (1/dt) ln(|du(t)| / |du(t - dt)|) from the squared norms num, den (reduced
    units); NaN when either norm is zero (no non-rattler carries perturbation)."""
    if den > 0.0 and num > 0.0:
        return 0.5 * math.log(num / den) / dt
    return math.nan


@njit(cache=True, inline="always")
def growth_outputs(k, tangent_on, num, den, total, total2, den_all, n_mobile, dt, out_lambda,
                   out_pr, out_lambda_all):
    """Step k's lambda (the non-rattlers' squared norms num, den after and before the step),
    participation ratio and all-disk growth rate (total, total2 = sum sq_i, sum sq_i^2 after,
    den_all = sum before over all n_mobile disks) into the outputs; NaN without the tangent.
    Reduced units; every one-vector loop's reductions of the step."""
    if tangent_on:
        out_lambda[k] = growth_rate(num, den, dt)
        out_pr[k] = participation_ratio(total, total2, n_mobile)
        out_lambda_all[k] = growth_rate(total, den_all, dt)
    else:
        out_lambda[k] = math.nan
        out_pr[k] = math.nan
        out_lambda_all[k] = math.nan


@njit(cache=True, inline="always")
def local_exponent(total, rate):
    """ln |du| * rate from the squared norm total = |du|^2 (rate = 1 / (n dt), reduced units):
    the K = 1 local exponent, computed as kernels/spectrum.py's ln R_00 (ln sqrt(G_00)); -inf
    for a zero vector."""
    if total > 0.0:
        return math.log(math.sqrt(total)) * rate
    return -math.inf * rate


@njit(cache=True, inline="always")
def participation_ratio(total, total2, n):
    """PR = (sum_i w_i)^2 / (n sum_i w_i^2) from total = sum sq_i and total2 = sum sq_i^2 (the
    weights w_i = sq_i / total need not be formed: PR is scale free); NaN for a zero vector.
    1 when all n disks carry the same weight, 1/n when one disk carries all of it."""
    if total2 > 0.0:
        return total * total / (n * total2)
    return math.nan
