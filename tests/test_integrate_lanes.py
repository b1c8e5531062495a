"""The per-disk passes of the run loop on SIMD lanes (kernels/integrate.py) against the scalar
arithmetic they replace, bit for bit: NumPy's element-wise operations (one IEEE operation each,
no fused multiply-add) for the per-disk updates, and Python sums disk by disk for the reductions.
Odd and even disk counts (the Vec4 blocks and the Vec2 last disk), with and without a pending
renormalisation, tangent on and off."""
from __future__ import annotations

import math

import numpy as np
import pytest

from granchaos.kernels.integrate import (drum_frame_speed, first_half_step, place_walls_lanes,
                                         place_walls_rotated, second_half_step,
                                         wall_rotation_lanes)
from ieee import ieee_bits

HALF, DT, G, W_R, W_V = 0.5e-3, 1e-3, 1.0, 2.5, 0.3


def bits(a):
    """IEEE 754 bits, NaNs canonical (tests/ieee.py): equal iff IEEE fixes the results equal."""
    return ieee_bits(a)


def arrays(n, n_wall, seed):
    rng = np.random.default_rng(seed)
    m = n + n_wall
    a = {k: rng.standard_normal((m, 2)) for k in ("p", "v", "f", "dp", "dv", "df")}
    a["pb"] = a["p"] + 1e-2 * rng.standard_normal((m, 2))
    a["pn"] = a["p"] + 1e-2 * rng.standard_normal((m, 2))
    a["inv_mass"] = np.concatenate([rng.uniform(0.5, 2.0, n), np.zeros(n_wall)])
    a["ncontact"] = rng.integers(0, 4, m).astype(np.int64)
    return a


def first_reference(a, n, limit, scale, tangent_on):
    r = {k: a[k].copy() for k in ("p", "v", "dp", "dv", "df")}
    w = HALF * a["inv_mass"][:n]
    v, p, f = r["v"], r["p"], a["f"]
    v[:n, 0] = v[:n, 0] + w * f[:n, 0]
    v[:n, 1] = v[:n, 1] + (w * f[:n, 1] - HALF * G)
    p[:n] = p[:n] + DT * v[:n]
    e = p[:n] - a["pb"][:n]
    moved = bool(np.any(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] > limit))
    before = np.zeros(n)
    before_si = np.zeros(n)
    if tangent_on:
        dp, dv, df = r["dp"], r["dv"], r["df"]
        if scale != 1.0:
            for x in (dp, dv, df):
                x[:n] = x[:n] * scale
        sr = dp[:n, 0] * dp[:n, 0] + dp[:n, 1] * dp[:n, 1]
        before = ((sr + dv[:n, 0] * dv[:n, 0]) + dv[:n, 1] * dv[:n, 1])
        before_si = W_R * sr + W_V * (dv[:n, 0] * dv[:n, 0] + dv[:n, 1] * dv[:n, 1])
        dv[:n] = dv[:n] + w[:, None] * df[:n]
        dp[:n] = dp[:n] + DT * dv[:n]
    return r, moved, before, before_si


@pytest.mark.parametrize("n", [1, 2, 3, 7, 8, 61])
@pytest.mark.parametrize("scale", [1.0, 0.7])
@pytest.mark.parametrize("tangent_on", [True, False])
@pytest.mark.parametrize("packed", [True, False])
def test_first_half_step_is_the_scalar_pass(n, scale, tangent_on, packed):
    """The lanes pass is the scalar pass bit for bit, its forces read from the packed records
    (packed) or from the flat f and dF (not packed: fdf is then the flat dF and q is not
    written)."""
    a = arrays(n, 5, n)
    limit = 1e-4
    ref, moved_ref, before_ref, before_si_ref = first_reference(a, n, limit, scale, tangent_on)
    got = {k: a[k].copy() for k in ("p", "v", "dp", "dv")}
    kick = np.repeat(HALF * a["inv_mass"][:n], 2)
    before = np.zeros(n)
    before_si = np.zeros(n)
    m = len(a["p"])
    q0 = np.random.default_rng(n + 1).standard_normal((m, 8))
    q = q0.copy()
    fdf = np.hstack([a["f"], a["df"]]) if packed else a["df"].copy()
    fdf0 = fdf.copy()
    # without packed records the forces are f's: a packed record that differed from f would
    # show if it were read
    f = a["f"] if packed else a["f"].copy()
    moved, _ = first_half_step(*(got[k].reshape(-1) for k in ("p", "v")), f.reshape(-1),
                               a["pb"].reshape(-1), a["pn"].reshape(-1),
                               *(got[k].reshape(-1) for k in ("dp", "dv")), q.reshape(-1),
                               fdf.reshape(-1), kick, n, HALF, G, DT, limit, 1e300, scale,
                               before, before_si, W_R, W_V, tangent_on, packed)
    assert moved == moved_ref
    for k in got:
        assert np.array_equal(bits(got[k]), bits(ref[k])), k
    # with the tangent, the disk records of the mobile disks carry the new (r, v, dr, dv) (the
    # forces were read from fdf); the walls' are kept, and without the tangent all of them
    want_q = q0.copy()
    if tangent_on and packed:
        want_q[:n, 0:2] = ref["p"][:n]
        want_q[:n, 2:4] = ref["v"][:n]
        want_q[:n, 4:6] = ref["dp"][:n]
        want_q[:n, 6:8] = ref["dv"][:n]
    assert np.array_equal(bits(q), bits(want_q))
    assert np.array_equal(bits(fdf), bits(fdf0))  # read only
    if tangent_on:
        assert np.array_equal(bits(before), bits(before_ref))
        assert np.array_equal(bits(before_si), bits(before_si_ref))
    # a displacement test that no disk passes
    moved, near_moved = first_half_step(
        *(a[k].copy().reshape(-1) for k in ("p", "v", "f", "pb", "pn", "dp", "dv")),
        q.reshape(-1), fdf.reshape(-1), kick, n, HALF, G, DT, 1e300, 1e300, scale, before,
        before_si, W_R, W_V, tangent_on, packed)
    assert not moved and not near_moved


@pytest.mark.parametrize("n", [1, 2, 3, 7, 8, 61])
def test_first_half_step_near_list_test_is_a_sound_bound(n):
    """The near list's displacement test (branch free: max dx^2 + max dy^2 > limit_near) trips
    whenever a disk moved more than sqrt(limit_near) from pn, and never when even that bound
    stays below limit_near; thresholds at every disk's squared displacement and between."""
    a = arrays(n, 5, 100 + n)
    ref, _, _, _ = first_reference(a, n, 1e300, 1.0, False)
    e = ref["p"][:n] - a["pn"][:n]
    d2 = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]
    bound = np.max(e[:, 0] ** 2) + np.max(e[:, 1] ** 2)
    kick = np.repeat(HALF * a["inv_mass"][:n], 2)
    thresholds = np.concatenate([d2, np.nextafter(d2, 0), [0.5 * (d2.max() + bound)], [bound],
                                 [np.nextafter(bound, np.inf)], [0.0]])
    for limit_near in thresholds:
        moved, near_moved = first_half_step(
            *(a[k].copy().reshape(-1) for k in ("p", "v", "f", "pb", "pn")), np.zeros(2),
            np.zeros(2), np.zeros(0), np.zeros(0), kick, n, HALF, G, DT, 1e300, limit_near,
            1.0, np.zeros(n), np.zeros(n), W_R, W_V, False, True)
        assert not moved
        if d2.max() > limit_near:
            assert near_moved, limit_near
        if bound <= limit_near:
            assert not near_moved, limit_near


@pytest.mark.parametrize("omega", [0.0, -0.0173])
@pytest.mark.parametrize("n", [1, 2, 3, 8, 61])
@pytest.mark.parametrize("tangent_on", [True, False])
@pytest.mark.parametrize("packed, spin", [(True, False), (False, False), (False, True)])
def test_second_half_step_sums_disk_by_disk(n, tangent_on, omega, packed, spin):
    """Every sum disk by disk in disk order, the forces from the packed records or from the flat
    f and dF, the spin term added to each disk's squared norm after |dr|^2 + |dv|^2."""
    a = arrays(n, 4, 100 + n)
    rng = np.random.default_rng(n)
    before = rng.random(n)
    before_si = rng.random(n)
    spin_sq = rng.random(n) if spin else np.zeros(0)
    v, dv = a["v"].copy(), a["dv"].copy()
    dp, f, df, nc = a["dp"], a["f"], a["df"], a["ncontact"]
    v2 = num = den = total = total2 = den_all = num_si = den_si = 0.0
    rattlers = 0
    for i in range(n):
        w = HALF * a["inv_mass"][i]
        v[i, 0] = v[i, 0] + w * f[i, 0]
        v[i, 1] = v[i, 1] + (w * f[i, 1] - HALF * G)
        v2 += v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1]
        rattlers += int(nc[i] <= 1)
        if tangent_on:
            dv[i] = dv[i] + w * df[i]
            sr = dp[i, 0] * dp[i, 0] + dp[i, 1] * dp[i, 1]
            sv = dv[i, 0] * dv[i, 0] + dv[i, 1] * dv[i, 1]
            sq = (sr + dv[i, 0] * dv[i, 0]) + dv[i, 1] * dv[i, 1]
            if spin:
                sq = sq + spin_sq[i]
            total += sq
            total2 += sq * sq
            den_all += before[i]
            if nc[i] > 1:
                num += sq
                den += before[i]
                num_si += W_R * sr + W_V * sv
                den_si += before_si[i]
    center = np.array([0.4, -0.7])
    pos = a["p"]
    v2_drum = 0.0
    for i in range(n):  # the drum-frame speed: disk by disk, after the kick
        ux = v[i, 0] + omega * (pos[i, 1] - center[1])
        uy = v[i, 1] - omega * (pos[i, 0] - center[0])
        v2_drum += ux * ux + uy * uy
    if omega == 0.0:
        v2_drum = v2
    gv, gdv = a["v"].copy(), a["dv"].copy()
    fdf = np.hstack([f, df]) if packed else df.copy()
    got = second_half_step(gv.reshape(-1), f.reshape(-1), fdf.reshape(-1), dp.reshape(-1),
                           gdv.reshape(-1),
                           a["inv_mass"], nc, n, HALF, G, before, before_si, W_R, W_V,
                           tangent_on, packed, spin_sq, np.ascontiguousarray(pos).reshape(-1),
                           center, omega)
    want = (v2, rattlers, num, den, total, total2, den_all, num_si, den_si, v2_drum)
    assert got[1] == rattlers
    assert np.array_equal(bits([got[i] for i in (0, 2, 3, 4, 5, 6, 7, 8, 9)]),
                          bits([want[i] for i in (0, 2, 3, 4, 5, 6, 7, 8, 9)]))
    # the separate pass of the spectrum and frictional loops gives the same bits
    assert math.sqrt(got[9]) == drum_frame_speed(pos, v, n, center, omega, v2)
    assert np.array_equal(bits(gv), bits(v)) and np.array_equal(bits(gdv), bits(dv))


@pytest.mark.parametrize("theta", [0.0, 0.3, -2.2, 1e3])
def test_place_walls_lanes_is_place_walls_rotated(theta):
    n, n_wall = 7, 9
    a = arrays(n, n_wall, 5)
    rng = np.random.default_rng(7)
    radius = rng.uniform(10, 20, n_wall)
    phase = rng.uniform(0, 2 * np.pi, n_wall)
    center = np.array([0.25, -1.5])
    omega = 0.0371
    pos, vel = a["p"].copy(), a["v"].copy()
    place_walls_rotated(pos, vel, n, radius, np.cos(phase), np.sin(phase), center, theta, omega)
    rot_cs, rot_sc = wall_rotation_lanes(phase)
    q0 = rng.standard_normal((n + n_wall, 8))
    want_q = q0.copy()
    want_q[n:, 0:2] = pos[n:]
    want_q[n:, 2:4] = vel[n:]
    for limit in (1e300, 0.0):
        pb = pos.copy() if limit else a["pb"]
        for pack in (True, False):
            p, v, q = a["p"].copy(), a["v"].copy(), q0.copy()
            moved, near_moved = place_walls_lanes(p.reshape(-1), v.reshape(-1), pb.reshape(-1),
                                                  pb.reshape(-1), q.reshape(-1), n, radius,
                                                  rot_cs, rot_sc, center, theta, omega, limit,
                                                  2.0 * limit, pack)
            assert np.array_equal(bits(p), bits(pos)) and np.array_equal(bits(v), bits(vel))
            # with pack, the walls' disk records get their (r, v); their (dr, dv) and the mobile
            # disks' stay; without, no record is written
            assert np.array_equal(bits(q), bits(want_q if pack else q0))
            assert moved == bool(np.any(np.sum((pos[n:] - pb[n:]) ** 2, axis=1) > limit))
            # the near test, against the same positions: its bound is at most twice the largest
            # squared displacement, so with twice the limit it trips only if the exact test does
            assert near_moved == (limit == 0.0)
