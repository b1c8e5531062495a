"""Static friction (tangential spring with history) and disk rotation, with their exact tangent map.

Compiled with Numba; reduced units throughout (lengths d_s, masses m_s, times sqrt(d_s/g)).  This
is LAMMPS's ``pair_style granular`` with ``hooke ... damping velocity`` and ``tangential
linear_history`` (spring) or ``tangential linear_nohistory`` (viscous), term for term and in the
same order of floating-point operations (29 Sep 2021, ``src/GRANULAR/pair_granular.cpp``), written
for two dimensions (all z components are exactly zero there).  For pair (i, j), i < j:

    r = |r_i - r_j|, n = (r_i - r_j)/r, touching iff r^2 < (R_i + R_j)^2   (R = d/2)
    v = v_i - v_j,  v_n = v.n,  v_t = v - v_n n
    w = R_i omega_i + R_j omega_j,  v_tr = v_t + w (n_y, -n_x)   (relative velocity at the contact)
    delta = R_i + R_j - r,  F_n = k_n delta - gamma_n v_n,  F_c = mu |F_n|       (Coulomb limit)

Spring (``linear_history``), xi the pair's stored tangential displacement (zero at first touch):

    1. rotate into the current tangent line (only when |xi.n| k_t > 1e-10 F_c, as LAMMPS):
       xi <- (xi - (xi.n) n) |xi| / |xi - (xi.n) n|      (projection that keeps |xi|)
    2. xi <- xi + v_tr dt                                  (skipped in a setup force call)
    3. f_t = -k_t xi - gamma_t v_tr
    4. slip, if |f_t| > F_c:  xi <- -(F_c f_t/|f_t| + gamma_t v_tr)/k_t,  f_t <- f_t F_c/|f_t|
       (if |xi| = 0 there, f_t <- 0: LAMMPS's rule, reachable only in a setup call)

Viscous (``linear_nohistory``): f_t = -min(F_c, gamma_t |v_tr|) v_tr/|v_tr| (0 if v_tr = 0); with
omega = 0 this is Eq. (1) of the paper.

Force on i: F_n n + f_t (on j the opposite).  Torque (z) on i and on j alike:
-(R - delta/2) (n x f_t)_z with R = R_i resp. R_j (the lever arm to the mid-overlap point, as
LAMMPS's ``dist_to_contact``).  Breaking a contact erases xi.

Tangent map.  The directional derivative of every line above along (dr, dv, domega, dxi) is computed
next to it (d n = (dr - (n.dr) n)/r, d|F_n| = sign(F_n) dF_n, ...), in the branch the state takes
(stick, slip; projection or not).  New contacts start with dxi = 0 and opening contacts drop theirs;
see docs/friction.md for why this is the derivative of the discrete map.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import U1, U2, _flat, pair_indices
from .history import grown, remap_history
from .integrate import (NEAR_MOVE, P_DT, P_G, P_GN, P_GT, P_KN, P_MU, P_NEAR, P_OVERLAP,
                        P_RENORM, P_SKIN, STATUS_NAN, STATUS_OK, STATUS_OVERLAP, first_bad_disk,
                        first_half_step, growth_outputs, kick_factors, ring_motion,
                        ring_torques, scale_row, second_half_step, step_walls,
                        wall_rotation_lanes)
from .frictional_lanes import (accumulate_spring_jvp_lanes, accumulate_spring_lanes,
                               pair_radii, select_near_indices)
from .neighbors import build_pairs
from .spring_law import FRAME_EPSILON, SLIP, STICK, pair_contact  # noqa: F401 (re-exported)

# Packed parameters beyond kernels.integrate's first eleven (its near-list reach and Coulomb-cap
# flag unused here: config refuses model.coulomb_cap = "elastic" with friction or rotation).
P_KT, P_SPRING, P_ROT = 11, 12, 13
N_PARAMS = 14

@njit(cache=True, inline="always", error_model="numpy")
def _accumulate(pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist, prm,
                force, torque, dforce, dtorque, ncontact, branch_count, update, tangent_on,
                spring):
    """Body of :func:`accumulate_frictional`, inlined there with constant flags.  (M, 2) and
    (P, 2) arrays are indexed as flat views with unsigned indices (see kernels.contact._flat)."""
    p, v, f, pr, h = _flat(pos), _flat(vel), _flat(force), _flat(pairs), _flat(hist)
    dp, dv, df, dh = _flat(dpos), _flat(dvel), _flat(dforce), _flat(dhist)
    f[:] = 0.0
    torque[:] = 0.0
    if tangent_on:
        df[:] = 0.0
        dtorque[:] = 0.0
    ncontact[:] = 0
    branch_count[:] = 0
    kn = prm[P_KN]
    gn = prm[P_GN]
    gt = prm[P_GT]
    mu = prm[P_MU]
    kt = prm[P_KT]
    dt = prm[P_DT]
    worst = 0.0
    wi = -1
    wj = -1
    contacts = 0
    for kk in range(npairs):
        i, j, xi, xj = pair_indices(pr, kk)
        xk = U2 * np.uint64(kk)
        radi = 0.5 * diam[i]
        radj = 0.5 * diam[j]
        if tangent_on:
            drx = dp[xi] - dp[xj]
            dry = dp[xi + U1] - dp[xj + U1]
            dvx = dv[xi] - dv[xj]
            dvy = dv[xi + U1] - dv[xj + U1]
            dws = radi * domg[i] + radj * domg[j]
            dhx = dh[xk]
            dhy = dh[xk + U1]
        else:
            drx = dry = dvx = dvy = dws = dhx = dhy = 0.0
        (branch, fx, fy, tqi, tqj, hx, hy, dfx, dfy, dtqi, dtqj, dhx, dhy,
         delta) = pair_contact(
            p[xi] - p[xj], p[xi + U1] - p[xj + U1], v[xi] - v[xj], v[xi + U1] - v[xj + U1],
            radi * omg[i] + radj * omg[j], radi, radj, h[xk], h[xk + U1],
            drx, dry, dvx, dvy, dws, dhx, dhy, kn, gn, gt, mu, kt, dt, spring, update,
            tangent_on)
        h[xk] = hx
        h[xk + U1] = hy
        branch_count[np.uint64(branch)] += 1
        if tangent_on:
            dh[xk] = dhx
            dh[xk + U1] = dhy
        if branch == 0:
            continue
        f[xi] += fx
        f[xi + U1] += fy
        f[xj] -= fx
        f[xj + U1] -= fy
        torque[i] += tqi
        torque[j] += tqj
        if tangent_on:
            df[xi] += dfx
            df[xi + U1] += dfy
            df[xj] -= dfx
            df[xj + U1] -= dfy
            dtorque[i] += dtqi
            dtorque[j] += dtqj
        ncontact[i] += 1
        ncontact[j] += 1
        contacts += 1
        overlap = delta / min(diam[i], diam[j])
        if overlap > worst:
            worst = overlap
            wi = np.int64(i)
            wj = np.int64(j)
    return worst, wi, wj, contacts



@njit(cache=True, error_model="numpy")
def accumulate_frictional(pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist, prm,
                          force, torque, dforce, dtorque, ncontact, branch_count, update,
                          tangent_on):
    """Sum the pair law over the pair list: force (M, 2), torque (M,), per-disk contact counts.

    hist (P, 2) is the per-pair xi, updated in place (advanced when update, rescaled at slip,
    erased for open pairs); with tangent_on also dforce (M, 2), dtorque (M,) along
    (dpos, dvel, domg, dhist) and dhist updated in place.  omg (M,) angular velocities (zero
    without rotation).  branch_count (3,) receives the pairs open, stick, slip.  Output arrays are
    overwritten.  Returns (largest overlap / min(d_i, d_j), its i, its j, number of contacts).
    """
    spring = prm[P_SPRING] != 0.0
    every = np.arange(npairs)
    rad_i = np.empty(npairs if spring and update else 0)
    rad_j = np.empty(rad_i.shape[0])
    if spring and update:
        pair_radii(diam, pairs, every, npairs, rad_i, rad_j)
    # One loop per flag combination, the flags constants there: the compiler drops the JVP and
    # the unused friction law from the loops that do not need them.
    if tangent_on:
        if spring and update:  # the run loop's tangent step: four pairs a block in SIMD lanes
            return accumulate_spring_jvp_lanes(
                pos, vel, omg, dpos, dvel, domg, diam, pairs, every, npairs, rad_i, rad_j, hist,
                dhist,
                (prm[P_KN], prm[P_GN], prm[P_GT], prm[P_MU], prm[P_KT], prm[P_DT]), force,
                torque, dforce, dtorque, ncontact, branch_count)
        if spring:
            return _accumulate(pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist,
                               prm, force, torque, dforce, dtorque, ncontact, branch_count,
                               update, True, True)
        return _accumulate(pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist,
                           prm, force, torque, dforce, dtorque, ncontact, branch_count, update,
                           True, False)
    if spring:
        if update:  # the run loop's state-only step: four pairs a block in SIMD lanes
            return accumulate_spring_lanes(
                pos, vel, omg, diam, pairs, every, npairs, rad_i, rad_j, hist,
                (prm[P_KN], prm[P_GN], prm[P_GT], prm[P_MU], prm[P_KT], prm[P_DT]), force,
                torque, ncontact, branch_count)
        return _accumulate(pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist,
                           prm, force, torque, dforce, dtorque, ncontact, branch_count, update,
                           False, True)
    return _accumulate(pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist, prm,
                       force, torque, dforce, dtorque, ncontact, branch_count, update, False,
                       False)


@njit(cache=True, error_model="numpy")
def run_steps_frictional(disks, tangent, spins, hist, dhist, rings, n_mobile, segment_step, prm,
                         pairs, npairs, nsteps, tangent_on, out):
    """As :func:`granchaos.kernels.integrate.run_steps`, for the spring and/or rotation model,
    on every ring geometry (rings as there: G >= 1 rings, ring g at angle
    theta_start[g] + omega[g] dt (segment_step + k + 1) after step k, placed by
    :func:`~granchaos.kernels.integrate.place_rings`, so the drum's walls are bitwise those of
    the one-ring loop); writes out.speed, contacts, lam, pr, lambda_all, rattlers, max_overlap,
    speed_drum
    (the lab-frame V with G > 1, as run_steps) and the ring torques torque_0, torque_1
    [m_s g d_s]: T_g = sum over the wall disks k of ring g of (r_k - c) x F_k + T_k, the
    torque about c of the contact forces at their points of application (F_k the contact
    force and T_k the z torque on wall disk k, the lever arm R_k - delta/2 of the pair law),
    so that with rotation the mobile disks' orbital plus spin angular momentum changes by
    -(T_0 + T_1) dt per step (plus gravity's torque); torque_1 is NaN with one ring.

    Extra state: spins (:data:`~granchaos.kernels.layout.Spins`): omg, torque (M,) angular
    velocity [rad per sqrt(d_s/g)] and z torque [m_s g d_s] (used when prm[P_ROT]), inv_inertia
    (M,) = 1/I = 8/(m d^2) for mobile disks (uniform disks), 0 for walls, and the tangent's
    domg, dtorque (M,); hist (P, 2) per-pair xi [d_s] and the tangent's dhist (P, 2).  With
    rotation each wall disk spins with its ring (omg = omega[g]), as a part of one rigid body.

    One step: v += (dt/2) F/m - (dt/2) g e_y; omega += (dt/2) T/I; r += dt v; walls placed;
    list rebuilt if needed (history moved by pair key); F, T (and xi) from the new state;
    v += (dt/2) F/m - (dt/2) g e_y; omega += (dt/2) T/I.  The tangent follows the same map.

    lambda uses |du|^2 = sum over non-rattler mobile disks of |dr|^2 + |dv|^2 + (d/2)^2 domega^2
    (rotation on; the last term is the perturbation of the rim speed); dxi and the stored dF, dT
    do not enter the norm but are renormalised with the whole vector.  With the tangent, from
    the same per-disk squares sq_i of that norm: out.pr the participation ratio
    (sum sq)^2 / (n_mobile sum sq^2) and out.lambda_all the growth rate over all mobile disks
    (no rattler exclusion), as run_steps; lambda_si and lambda_sel stay NaN.

    Returns (status, steps_done, bad_disk, other_disk, pairs, npairs, n_rebuilds, hist, dhist).
    """
    pos, vel, force, diam, is_wall, inv_mass, pos_at_build, ncontact = disks
    dpos, dvel, dforce = tangent
    omg, torque, inv_inertia, domg, dtorque = spins
    wall_radius, wall_phase, wall_group, center, theta_start, omega = rings
    (out_speed, out_contacts, out_lambda, out_rattlers, out_overlap, out_pr, out_lambda_all,
     _, _, _, out_speed_drum, out_torque_0, out_torque_1) = out
    dt = prm[P_DT]
    one_ring, turning, omega_frame = ring_motion(theta_start, omega)
    ring_ct = np.empty(theta_start.shape[0])
    ring_st = np.empty(theta_start.shape[0])
    g = prm[P_G]
    skin = prm[P_SKIN]
    rotation = prm[P_ROT] != 0.0
    renormalize = prm[P_RENORM] != 0.0
    half = 0.5 * dt
    m = pos.shape[0]
    before = np.zeros(n_mobile)
    before_si = np.zeros(n_mobile)  # written by first_half_step, not read here
    # the spin term (d_i/2 domega_i)^2 of each disk's squared norm after the step (rotation and
    # tangent; else empty, and second_half_step adds no term)
    spin_sq = np.zeros(n_mobile if rotation and tangent_on else 0)
    branch_count = np.zeros(3, dtype=np.int64)
    n_rebuilds = 0
    rot_cs, rot_sc = wall_rotation_lanes(wall_phase)
    no_pack = np.zeros(0)
    if rotation:
        for i in range(n_mobile, m):
            omg[i] = omega[wall_group[i - n_mobile]]
    spring = prm[P_SPRING] != 0.0
    law = (prm[P_KN], prm[P_GN], prm[P_GT], prm[P_MU], prm[P_KT], dt)
    # The spring loops run over the near list (kernels/frictional_lanes.py
    # select_near_indices), selected at the start, after every build and when a disk may have
    # moved NEAR_MOVE reaches since the last selection.
    reach = prm[P_NEAR] * skin
    limit_near = (NEAR_MOVE * reach) ** 2
    sel = np.empty(pairs.shape[0], dtype=np.int64)
    rad_i = np.empty(pairs.shape[0])  # the radii of the selected pairs (pair_radii)
    rad_j = np.empty(pairs.shape[0])
    nsel = 0
    if spring:
        nsel = select_near_indices(pos, diam, pairs, npairs, reach, sel, hist, dhist, tangent_on)
        pair_radii(diam, pairs, sel, nsel, rad_i, rad_j)
    pos_at_near = pos.copy()
    p = pos.reshape(pos.size)
    v = vel.reshape(vel.size)
    f = force.reshape(force.size)
    dp = dpos.reshape(dpos.size)
    dv = dvel.reshape(dvel.size)
    df = dforce.reshape(dforce.size)
    pb = pos_at_build.reshape(pos_at_build.size)
    pn = pos_at_near.reshape(pos_at_near.size)
    kick = kick_factors(inv_mass, n_mobile, half)
    limit = 0.25 * skin * skin  # the Verlet list's displacement test (needs_rebuild)
    scale = 1.0  # the renormalisation of the disks' tangent rows, pending until the next pass
    for k in range(nsteps):
        # the per-disk passes of run_steps (SIMD lanes), forces and dF from the (M, 2) arrays
        moved, near_moved = first_half_step(p, v, f, pb, pn, dp, dv, no_pack, df, kick,
                                            n_mobile, half, g, dt, limit, limit_near, scale,
                                            before, before_si, 0.0, 0.0, tangent_on, False)
        if rotation:
            spin_first_half(omg, torque, domg, dtorque, diam, inv_inertia, n_mobile, half,
                            scale, before, tangent_on)
        scale = 1.0
        moved, near_moved = step_walls(k, turning, moved, near_moved, p, v, pb, pn, no_pack,
                                       n_mobile, wall_radius, rot_cs, rot_sc, wall_group,
                                       center, theta_start, omega, dt, segment_step + k + 1,
                                       ring_ct, ring_st, limit, limit_near, False)
        if moved:
            pairs, npairs, hist, dhist = rebuild_with_history(pos, diam, is_wall, skin, pairs,
                                                              npairs, hist, dhist, pos_at_build,
                                                              tangent_on)
            n_rebuilds += 1
            if sel.shape[0] < pairs.shape[0]:
                sel = np.empty(pairs.shape[0], dtype=np.int64)
                rad_i = np.empty(pairs.shape[0])
                rad_j = np.empty(pairs.shape[0])
            nsel = -1  # select again
        if spring:
            if nsel < 0 or near_moved:
                nsel = select_near_indices(pos, diam, pairs, npairs, reach, sel, hist, dhist,
                                           tangent_on)
                pair_radii(diam, pairs, sel, nsel, rad_i, rad_j)
                pos_at_near[:, :] = pos
            if tangent_on:
                worst, wi, wj, contacts = accumulate_spring_jvp_lanes(
                    pos, vel, omg, dpos, dvel, domg, diam, pairs, sel, nsel, rad_i, rad_j, hist,
                    dhist, law, force, torque, dforce, dtorque, ncontact, branch_count)
            else:
                worst, wi, wj, contacts = accumulate_spring_lanes(
                    pos, vel, omg, diam, pairs, sel, nsel, rad_i, rad_j, hist, law, force, torque,
                    ncontact, branch_count)
        else:
            worst, wi, wj, contacts = accumulate_frictional(
                pos, vel, omg, dpos, dvel, domg, diam, pairs, npairs, hist, dhist, prm, force,
                torque, dforce, dtorque, ncontact, branch_count, True, tangent_on)
        if rotation:
            spin_second_half(omg, torque, domg, dtorque, diam, inv_inertia, n_mobile, half,
                             spin_sq, tangent_on)
        v2, rattlers, num, den, total, total2, den_all, _, _, v2_drum = second_half_step(
            v, f, df, dp, dv, inv_mass, ncontact, n_mobile, half, g, before, before_si, 0.0,
            0.0, tangent_on, False, spin_sq, p, center, omega_frame)
        out_speed[k] = math.sqrt(v2)
        out_speed_drum[k] = math.sqrt(v2_drum)
        tq0, tq1 = ring_torques(p, f, no_pack, False, n_mobile, wall_group, center)
        tq0, tq1 = with_wall_spin_torques(torque, n_mobile, wall_group, tq0, tq1)
        out_torque_0[k] = tq0
        out_torque_1[k] = math.nan if one_ring else tq1
        out_contacts[k] = contacts
        out_rattlers[k] = rattlers
        out_overlap[k] = worst
        growth_outputs(k, tangent_on, num, den, total, total2, den_all, n_mobile, dt,
                       out_lambda, out_pr, out_lambda_all)
        if tangent_on and renormalize and total > 0.0:
            # the pairs' dxi now, the disks' rows in the next first pass (or before returning)
            scale = 1.0 / math.sqrt(total)
            scale_history(dhist, npairs, scale)
        if not math.isfinite(v2):
            scale_rows(dpos, dvel, dforce, domg, dtorque, n_mobile, scale)
            return (STATUS_NAN, k, first_bad_disk(pos, vel, n_mobile), -1, pairs, npairs,
                    n_rebuilds, hist, dhist)
        if worst > prm[P_OVERLAP]:
            scale_rows(dpos, dvel, dforce, domg, dtorque, n_mobile, scale)
            return STATUS_OVERLAP, k, wi, wj, pairs, npairs, n_rebuilds, hist, dhist
    scale_rows(dpos, dvel, dforce, domg, dtorque, n_mobile, scale)
    return STATUS_OK, nsteps, -1, -1, pairs, npairs, n_rebuilds, hist, dhist


@njit(cache=True)
def rebuild_with_history(pos, diam, is_wall, skin, pairs, npairs, hist, dhist, pos_at_build,
                         tangent_on):
    """Rebuild the Verlet list (kernels/neighbors.py :func:`build_pairs`) and carry each
    contact's xi (and, with the tangent, dxi) onto it by pair key
    (:func:`~granchaos.kernels.history.remap_history`; a new pair starts at zero); pos_at_build
    (M, 2) becomes pos.  hist, dhist (P, 2) [d_s] grow when the list does.  Returns (pairs,
    npairs, hist, dhist), the arrays that may be new."""
    m = pos.shape[0]
    old_n = npairs
    old_pairs = pairs[:old_n].copy()
    old_hist = hist[:old_n].copy()
    old_dhist = dhist[:old_n].copy() if tangent_on else np.zeros((0, 2))
    pairs, npairs = build_pairs(pos, diam, is_wall, skin, pairs)
    hist = grown(hist, pairs.shape[0])
    remap_history(old_pairs, old_n, old_hist, pairs, npairs, hist, m)
    if tangent_on:
        dhist = grown(dhist, pairs.shape[0])
        remap_history(old_pairs, old_n, old_dhist, pairs, npairs, dhist, m)
    pos_at_build[:, :] = pos
    return pairs, npairs, hist, dhist


@njit(cache=True, inline="always")
def with_wall_spin_torques(torque, n_mobile, wall_group, t0, t1):
    """(T_0, T_1) of :func:`~granchaos.kernels.integrate.ring_torques` (the contact forces
    applied at the wall disks' centres) plus the z torques torque[k] [m_s g d_s] on the wall
    disks k of ring 0 and ring 1, added wall disk by wall disk in disk order: the torques about
    the centre of the contact forces at their points of application."""
    for i in range(n_mobile, torque.shape[0]):
        g = wall_group[i - n_mobile]
        if g == 0:
            t0 += torque[i]
        elif g == 1:
            t1 += torque[i]
    return t0, t1


@njit(cache=True, error_model="numpy")
def spin_first_half(omg, torque, domg, dtorque, diam, inv_inertia, n_mobile, half, scale,
                    before, tangent_on):
    """The spin part of :func:`run_steps_frictional`'s first per-disk pass, after
    :func:`~granchaos.kernels.integrate.first_half_step` (which kicks and drifts r, v and dr,
    dv): omega_i += (dt/2) T_i/I_i for the mobile disks; with the tangent, first the pending
    renormalisation of domega_i and dT_i by scale (skipped when scale is 1: x * 1 is x), then
    before[i] += ((d_i/2) domega_i)^2 (completing the squared norm before the step) and
    domega_i += (dt/2) dT_i/I_i.  Arrays (M,), reduced units; updated in place."""
    for i in range(n_mobile):
        omg[i] += half * inv_inertia[i] * torque[i]
        if tangent_on:
            if scale != 1.0:
                domg[i] *= scale
                dtorque[i] *= scale
            before[i] += (0.5 * diam[i] * domg[i]) ** 2
            domg[i] += half * inv_inertia[i] * dtorque[i]


@njit(cache=True, error_model="numpy")
def spin_second_half(omg, torque, domg, dtorque, diam, inv_inertia, n_mobile, half, spin_sq,
                     tangent_on):
    """The spin part of the second per-disk pass, before
    :func:`~granchaos.kernels.integrate.second_half_step`: omega_i += (dt/2) T_i/I_i; with the
    tangent domega_i += (dt/2) dT_i/I_i and spin_sq[i] = ((d_i/2) domega_i)^2, the spin term
    second_half_step adds to disk i's squared norm (the perturbation of the rim speed)."""
    for i in range(n_mobile):
        omg[i] += half * inv_inertia[i] * torque[i]
        if tangent_on:
            domg[i] += half * inv_inertia[i] * dtorque[i]
            spin_sq[i] = (0.5 * diam[i] * domg[i]) ** 2


@njit(cache=True, inline="always")
def scale_row_frictional(dpos, dvel, dforce, domg, dtorque, i, scale):
    """Multiply disk i's tangent rows (dr, dv, dF (M, 2), domega, dT (M,)) by scale."""
    scale_row(dpos, dvel, dforce, i, scale)
    domg[i] *= scale
    dtorque[i] *= scale


@njit(cache=True)
def scale_rows(dpos, dvel, dforce, domg, dtorque, n_mobile, scale):
    """A pending renormalisation of the mobile disks' tangent rows, applied before
    :func:`run_steps_frictional` returns (nothing when scale is 1)."""
    if scale != 1.0:
        for i in range(n_mobile):
            scale_row_frictional(dpos, dvel, dforce, domg, dtorque, i, scale)


@njit(cache=True)
def scale_history(dhist, npairs, scale):
    """Multiply the pairs' dxi, dhist[:npairs] (P, 2), by scale."""
    for k in range(npairs):
        dhist[k, 0] *= scale
        dhist[k, 1] *= scale
