"""model.coulomb_cap (issue 26 item 4): Eq. (1)'s Coulomb limit with the whole normal force,
mu |f_n| (the default, "total"), or with its elastic part alone, mu k_n |delta| ("elastic").

Reduced units.  Checked here: single-pair forces and JVPs against the analytic values in both
branches for both caps; the SIMD pair loops (state and JVP), the k-vector loop and the engine
against the scalar law; the elastic tangent map against central finite differences of the step
map; that the elastic cap changes a trajectory only through Coulomb-branch contacts (mu so large
that no pair slips: bitwise the default); the config (validation, identity of default configs).
The default path bit for bit is benchmarks/bitwise_check.py --compare and
tests/test_reproducibility.py.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import table1_model
from granchaos import Config, Simulation
from granchaos.config import ModelParams
from granchaos.errors import ConfigError
from granchaos.kernels.contact import (COULOMB, VISCOUS, accumulate_forces,
                                       accumulate_forces_jvp, pair_force, pair_force_jvp)
from granchaos.lyapunov import tangent_step
from granchaos.stepping import advance, advance_k, zero_tangent
from granchaos.units import reduce_model

M = table1_model()
KN, GN, GT, MU = M.contact_params
DELTA = -0.01  # overlap of the test pair (contact distance 1, along x: n = (1, 0), t = (0, 1))

# (v_n, v_t, branch with the total cap, branch with the elastic cap): mu k_n |delta| = 2.490,
# gamma_t v_t = 6.89 v_t; approaching (v_n < 0) f_n > f_e, separating (v_n > 0) f_n < f_e
CASES = [(-0.5, 0.2, VISCOUS, VISCOUS),     # 1.38 < 2.49 < mu f_n = 4.41
         (-0.5, 0.5, VISCOUS, COULOMB),     # 2.49 < 3.45 < 4.41
         (-0.5, -1.0, COULOMB, COULOMB),    # 6.89 > 4.41
         (0.5, 0.2, COULOMB, VISCOUS),      # mu f_n = 0.57 < 1.38 < 2.49
         (1.0, 0.3, COULOMB, VISCOUS),      # f_n < 0: |f_n| caps
         (0.2, -3.0, COULOMB, COULOMB)]


def _expected(vn, vt, elastic):
    fe = -KN * DELTA
    fn = fe - GN * vn
    cap = MU * abs(fe if elastic else fn)
    if GT * abs(vt) <= cap:
        return fn, -GT * vt, VISCOUS
    return fn, -cap * np.sign(vt), COULOMB


@pytest.mark.parametrize("elastic", [False, True])
@pytest.mark.parametrize("case", CASES)
def test_single_pair_force_both_branches(case, elastic):
    """f = (f_n, f_t) in the frame n = x, t = y; slipping, |f_t| = mu k_n |delta| (elastic) or
    mu |f_n| (total)."""
    vn, vt, b_total, b_elastic = case
    fn, ft, branch = _expected(vn, vt, elastic)
    assert branch == (b_elastic if elastic else b_total)
    fx, fy, delta, got = pair_force(1.0 + DELTA, 0.0, vn, vt, 1.0, KN, GN, GT, MU, elastic)
    assert got == branch and delta == pytest.approx(DELTA, abs=1e-15)
    assert fx == pytest.approx(fn, rel=1e-13) and fy == pytest.approx(ft, rel=1e-13)
    if branch == COULOMB:
        cap = MU * KN * abs(DELTA) if elastic else MU * abs(fn)
        assert abs(fy) == pytest.approx(cap, rel=1e-13)
    if not elastic:  # the default is the old call (no argument), bit for bit
        assert pair_force(1.0 + DELTA, 0.0, vn, vt, 1.0, KN, GN, GT, MU) == (fx, fy, delta, got)


@pytest.mark.parametrize("elastic", [False, True])
@pytest.mark.parametrize("case", CASES)
def test_single_pair_jvp_analytic(case, elastic):
    """Along dr = n (a = 0): d f_n = -k_n; along dv = n: d f_n = -gamma_n.  Viscous: d f_t = 0
    for both; Coulomb: d f_t = -mu sign(f_c) sign(v_t) d f_c with d f_c = d f_n (total) or
    d f_e = -k_n (n.dr) (elastic: zero along dv = n).  Along dv = t: d f_t = -gamma_t (viscous),
    0 (Coulomb)."""
    vn, vt, _, _ = case
    fn, ft, branch = _expected(vn, vt, elastic)
    fc = -KN * DELTA if elastic else fn
    s = -MU * np.sign(fc) * np.sign(vt) if branch == COULOMB else 0.0
    r = (1.0 + DELTA, 0.0, vn, vt)
    cases = {(1.0, 0.0, 0.0, 0.0): (-KN, s * -KN),
             (0.0, 0.0, 1.0, 0.0): (-GN, 0.0 if elastic else s * -GN),
             (0.0, 0.0, 0.0, 1.0): (0.0, -GT if branch == VISCOUS else 0.0)}
    for d, (dfn, dft) in cases.items():
        fx, fy, dfx, dfy, _, got = pair_force_jvp(*r, *d, 1.0, KN, GN, GT, MU, elastic)
        assert got == branch
        assert (fx, fy) == pair_force(*r, 1.0, KN, GN, GT, MU, elastic)[:2]
        assert dfx == pytest.approx(dfn, rel=1e-13, abs=1e-12)
        assert dfy == pytest.approx(dft, rel=1e-13, abs=1e-12)


def _pair_lattice(n_pairs, seed):
    """n_pairs isolated touching pairs (disks 2k, 2k+1) far apart, with random overlaps, normal
    and tangential relative velocities covering both branches of both caps."""
    rng = np.random.default_rng(seed)
    pos = np.zeros((2 * n_pairs, 2))
    vel = np.zeros((2 * n_pairs, 2))
    ang = rng.uniform(0, 2 * np.pi, n_pairs)
    gap = 1.0 + rng.uniform(-0.03, -0.001, n_pairs)
    for k in range(n_pairs):
        c = np.array([10.0 * k, 3.0 * (k % 3)])
        n = np.array([np.cos(ang[k]), np.sin(ang[k])])
        pos[2 * k] = c + 0.5 * gap[k] * n
        pos[2 * k + 1] = c - 0.5 * gap[k] * n
        vel[2 * k] = rng.normal(scale=0.5, size=2)
        vel[2 * k + 1] = rng.normal(scale=0.5, size=2)
    pairs = np.array([[2 * k, 2 * k + 1] for k in range(n_pairs)], np.int64)
    return pos, vel, np.ones(2 * n_pairs), pairs


@pytest.mark.parametrize("elastic", [False, True])
def test_simd_pair_loops_equal_the_scalar_law(elastic):
    """accumulate_forces and accumulate_forces_jvp (SIMD blocks of PAIR_LANES pairs plus the
    scalar tail) give on every pair bitwise the scalar pair_force / pair_force_jvp with the same
    cap, and the elastic cap changes the forces of Coulomb pairs only."""
    pos, vel, diam, pairs = _pair_lattice(23, 4)
    m = pos.shape[0]
    rng = np.random.default_rng(5)
    dpos, dvel = rng.normal(size=(m, 2)), rng.normal(size=(m, 2))
    f = np.zeros((m, 2))
    f2, df = np.zeros((m, 2)), np.zeros((m, 2))
    nc = np.zeros(m, np.int64)
    bc = np.zeros(3, np.int64)
    accumulate_forces(pos, vel, diam, pairs, len(pairs), KN, GN, GT, MU, f, nc, elastic)
    accumulate_forces_jvp(pos, vel, dpos, dvel, diam, pairs, len(pairs), KN, GN, GT, MU, f2, df,
                          nc, bc, elastic)
    assert np.array_equal(f, f2)
    branches = []
    for k, (i, j) in enumerate(pairs):
        r, v = pos[i] - pos[j], vel[i] - vel[j]
        dr, dv = dpos[i] - dpos[j], dvel[i] - dvel[j]
        fx, fy, dfx, dfy, _, b = pair_force_jvp(*r, *v, *dr, *dv, 1.0, KN, GN, GT, MU, elastic)
        assert (f[i, 0], f[i, 1], df[i, 0], df[i, 1]) == (fx, fy, dfx, dfy)
        assert (f[j, 0], f[j, 1]) == (-fx, -fy)
        branches.append(b)
    assert branches.count(COULOMB) >= 5 and branches.count(VISCOUS) >= 5
    assert (bc[1], bc[2]) == (branches.count(VISCOUS), branches.count(COULOMB))
    if elastic:  # pairs in the viscous branch under both caps: the same force
        f0 = np.zeros((m, 2))
        accumulate_forces(pos, vel, diam, pairs, len(pairs), KN, GN, GT, MU, f0, nc)
        for k, (i, j) in enumerate(pairs):
            b0 = pair_force(*(pos[i] - pos[j]), *(vel[i] - vel[j]), 1.0, KN, GN, GT, MU)[3]
            if b0 == VISCOUS and branches[k] == VISCOUS:
                assert np.array_equal(f0[i], f[i])


def _cfg(n=20, **model):
    return Config.from_dict({"model": {"n_mobile": n, "n_wall": 24, **model}})


def _shaken_pile(cap, seed=3, mu=None):
    """A small drum whose disks have fallen to the bottom and are then given random velocities
    (~0.5 sqrt(g d_s)): collisions with slipping contacts."""
    extra = {"coulomb_cap": cap} if cap != "total" else {}
    if mu is not None:
        extra["mu"] = mu
    sim = Simulation.from_seed(_cfg(**extra), seed)
    advance(sim.state, sim.model, 3000, 0.0, overlap_limit=0.5)
    rng = np.random.default_rng(seed)
    n = sim.state.n_mobile
    sim.state.vel[:n] += rng.normal(scale=0.5, size=(n, 2))
    return sim.model, sim.state


def test_tangent_map_of_the_elastic_cap_against_finite_differences():
    """The engine's tangent (kernels/integrate.py with the elastic-cap JVP) over 10 steps of a
    shaken pile with slipping contacts equals the central difference of the 10-step map with
    eps = 1e-7, to 1e-6 relative (the truncation ~eps^2 and rounding ~1e-16 x 33 / eps ~ 3e-8
    errors of tests/test_tangent.py, amplified by 10 steps).  The total cap's tangent on the
    same state misses that by far more (the Coulomb terms matter here)."""
    model, state = _shaken_pile("elastic")
    assert model.elastic_cap
    n = state.n_mobile
    rng = np.random.default_rng(8)
    t = zero_tangent(state)
    t.dpos[:n], t.dvel[:n] = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    steps, eps = 10, 1e-7
    _, t1, _ = tangent_step(state, t, model, omega=0.0, nsteps=steps)
    ends = []
    for sign in (1.0, -1.0):
        s = state.copy()
        s.pos[:n] += sign * eps * t.dpos[:n]
        s.vel[:n] += sign * eps * t.dvel[:n]
        s.force[:] = state.force + sign * eps * t.dforce
        advance(s, model, steps, 0.0)
        ends.append(np.concatenate([s.pos[:n], s.vel[:n]]))
    fd = (ends[0] - ends[1]) / (2 * eps)
    jvp = np.concatenate([t1.dpos[:n], t1.dvel[:n]])
    err = np.linalg.norm(fd - jvp) / np.linalg.norm(jvp)
    assert err < 1e-6, err
    total = dataclasses.replace(model, coulomb_cap="total")
    _, t0, _ = tangent_step(state, t, total, omega=0.0, nsteps=steps)
    wrong = np.linalg.norm(fd - np.concatenate([t0.dpos[:n], t0.dvel[:n]])) / np.linalg.norm(jvp)
    assert wrong > 1e3 * max(err, 1e-12), (wrong, err)  # measured: err 1.8e-9, wrong 0.24


def test_elastic_cap_changes_the_trajectory_only_through_slipping_contacts():
    """With mu = 1e6 no contact slips: the elastic cap's trajectory and tangent are bitwise the
    default's.  With Table 1's mu = 0.44 the shaken pile slips and the two differ."""
    runs = {}
    for cap in ("total", "elastic"):
        for mu in (1e6, None):
            model, state = _shaken_pile(cap, mu=mu)
            t = zero_tangent(state)
            t.dpos[:] = 1.0
            rec = advance(state, model, 400, 0.0, t)
            runs[cap, mu] = (state.pos.copy(), state.vel.copy(), t.dpos.copy(), rec.lam.copy())
    for a, b in zip(runs["total", 1e6], runs["elastic", 1e6]):
        assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(runs["total", None][0], runs["elastic", None][0])


def test_k_vector_engine_with_the_elastic_cap_is_the_one_vector_engine():
    """advance_k (kernels/spectrum.py) with the elastic cap: vector 0 with QR every step is
    bitwise the one-vector engine's tangent, as for the default (tests/test_spectrum.py)."""
    from granchaos.lyapunov import random_tangent_set

    model, state = _shaken_pile("elastic")
    tangents = random_tangent_set(state, np.random.default_rng(9), 2)
    one = zero_tangent(state)
    one.dpos[:], one.dvel[:] = tangents.dpos[0], tangents.dvel[0]
    s1, s2 = state.copy(), state.copy()
    ref = advance(s1, model, 300, 0.0, one)
    rec = advance_k(s2, model, 300, 0.0, tangents)
    assert np.array_equal(s1.pos, s2.pos) and np.array_equal(s1.vel, s2.vel)
    for name in ("lam", "speed", "contacts"):
        assert np.array_equal(getattr(rec, name), getattr(ref, name), equal_nan=True), name
    assert np.array_equal(tangents.dpos[0], one.dpos)
    # and the elastic cap really is in the k-vector loop: the default differs from here
    s3 = state.copy()
    advance_k(s3, dataclasses.replace(model, coulomb_cap="total"), 300, 0.0,
              random_tangent_set(state, np.random.default_rng(9), 2))
    assert not np.array_equal(s3.pos, s2.pos)


def test_config_option():
    """Validation (one-line ConfigErrors), reduction, and identity: a default config's dict and
    JSON have no coulomb_cap key (as before the option), an elastic one records it."""
    assert "coulomb_cap" not in Config().to_dict()["model"]
    assert "coulomb_cap" not in json.loads(Config().to_json())["model"]
    cfg = _cfg(coulomb_cap="elastic")
    assert cfg.model.coulomb_cap == "elastic"
    assert json.loads(cfg.to_json())["model"]["coulomb_cap"] == "elastic"
    assert Config.from_json(cfg.to_json()) == cfg
    assert Config.from_dict({"model": {"coulomb_cap": "total"}}) == Config()
    assert reduce_model(cfg.model).elastic_cap and not reduce_model(ModelParams()).elastic_cap
    for bad, msg in (({"coulomb_cap": "spring"}, "must be 'total' or 'elastic'"),
                     ({"coulomb_cap": "elastic", "friction": "spring"}, "Eq. (1) only"),
                     ({"coulomb_cap": "elastic", "rotation": True}, "Eq. (1) only")):
        with pytest.raises(ConfigError, match=msg.replace("(", r"\(").replace(")", r"\)")) as e:
            Config.from_dict({"model": bad})
        assert "\n" not in str(e.value)


def test_packed_parameter():
    """The kernels see the cap as prm[P_CAP] (0 default, 1 elastic)."""
    from granchaos.kernels import integrate as k
    from granchaos.stepping import packed_params

    assert packed_params(M)[k.P_CAP] == 0.0
    assert packed_params(dataclasses.replace(M, coulomb_cap="elastic"))[k.P_CAP] == 1.0


def test_public_contact_forces_take_the_cap():
    """granchaos.contact_forces / contact_force_jvp(coulomb_cap=...): the kernels' law; the default
    is the total cap; a bad name is a one-line ValueError."""
    from granchaos import contact_force_jvp, contact_forces

    pos, vel, diam, pairs = _pair_lattice(9, 6)
    rng = np.random.default_rng(2)
    dpos, dvel = rng.normal(size=pos.shape), rng.normal(size=pos.shape)
    prm = {"kn": KN, "gamma_n": GN, "gamma_t": GT, "mu": MU}
    m = pos.shape[0]
    for cap, flag in (("total", False), ("elastic", True)):
        f, df, nc = np.zeros((m, 2)), np.zeros((m, 2)), np.zeros(m, np.int64)
        accumulate_forces_jvp(pos, vel, dpos, dvel, diam, pairs, len(pairs), KN, GN, GT, MU, f, df,
                              nc, np.zeros(3, np.int64), flag)
        assert np.array_equal(contact_forces(pos, vel, diam, params=prm, coulomb_cap=cap), f)
        assert np.array_equal(contact_force_jvp(pos, vel, diam, dpos, dvel, params=prm,
                                                coulomb_cap=cap), df)
    assert np.array_equal(contact_forces(pos, vel, diam, params=prm),
                          contact_forces(pos, vel, diam, params=prm, coulomb_cap="total"))
    with pytest.raises(ValueError, match="must be 'total' or 'elastic'"):
        contact_forces(pos, vel, diam, params=prm, coulomb_cap="spring")
