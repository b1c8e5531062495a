"""Static friction (tangential spring with history) and disk rotation (issue 12).

Reduced units throughout.  LAMMPS peer: ``pair_style granular`` ``hooke ... tangential
linear_history ... damping velocity`` (``linear_nohistory`` for viscous friction with spin),
``fix nve/sphere disc`` when disks rotate (tests/peers/lammps.py).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import reference as ref
from conftest import D_W, free_model, needs_lmp, random_dense, table1_model
from granchaos import Config
from granchaos.config import ModelParams
from granchaos.errors import ConfigError
from granchaos.stepping import State, advance, inverse_inertia, refresh_forces, zero_tangent
from granchaos.kernels import frictional as fr
from granchaos.kernels.history import remap_history
from granchaos.units import reduce_model
from peers import lammps as lmp

MODELS = [("spring", False), ("spring", True), ("viscous", True)]
IDS = ["spring", "spring+rotation", "viscous+rotation"]


def frictional_model(friction, rotation, gravity=0.0, base=None):
    """Table 1 in reduced units with k_t = 2/7 k_n and the given options (no walls, no g)."""
    base = base or free_model()
    return dataclasses.replace(base, friction=friction, rotation=rotation, kt=2.0 / 7.0 * base.kn,
                               gravity=gravity)


def state_from_arrays(x, v, d, w, center=(0.0, 0.0), spin=None, model=None, omega=0.0):
    """A State holding arbitrary disks, walls moved to the last rows (at rest, or turning about
    center at omega), setup forces computed.  Returns (state, order), order[k] the input index of
    row k."""
    w = np.asarray(w, bool)
    order = np.concatenate([np.nonzero(~w)[0], np.nonzero(w)[0]])
    x, v, d, w = x[order], v[order], d[order], w[order]
    n = int((~w).sum())
    c = np.asarray(center, float)
    rel = x[n:] - c
    inv_mass = np.zeros(len(d))
    inv_mass[:n] = 1.0 / d[:n] ** 2
    st = State(pos=x.copy(), vel=v.copy(), force=np.zeros_like(x), diam=d.copy(),
               inv_mass=inv_mass, is_wall=w.astype(np.uint8), n_mobile=n,
               wall_radius=np.hypot(rel[:, 0], rel[:, 1]),
               wall_phase=np.arctan2(rel[:, 1], rel[:, 0]), center=c.copy(), omega=omega)
    if spin is not None:
        st.spin = np.asarray(spin, float)[order].copy()
    refresh_forces(st, model)
    return st, order


def slip_stick_counts(st, model):
    """(stick, slip) contacts of the last force call, from the stored state: slip pairs hold
    |k_t xi + gamma_t v_tr| = mu |F_n| (the rescaled history), stick pairs less."""
    half = 0.5 * model.dt
    v = st.vel - half * st.inv_mass[:, None] * st.force
    v[:, 1] += half * model.gravity * (st.inv_mass > 0)
    w = st.spin - half * inverse_inertia(st) * st.torque if model.rotation else st.spin
    stick = slip = 0
    for k in range(st.npairs):
        i, j = st.pairs[k]
        r = st.pos[i] - st.pos[j]
        dist = math.hypot(*r)
        radsum = 0.5 * (st.diam[i] + st.diam[j])
        if dist >= radsum:
            continue
        n = r / dist
        vr = v[i] - v[j]
        vt = vr - n * (vr @ n)
        ws = 0.5 * st.diam[i] * w[i] + 0.5 * st.diam[j] * w[j]
        vtr = vt + ws * np.array([n[1], -n[0]])
        fn = model.kn * (radsum - dist) - model.gamma_n * (vr @ n)
        cap = model.mu * abs(fn)
        if model.friction == "spring":
            ft = np.hypot(*(model.kt * st.history[k] + model.gamma_t * vtr))
        else:
            ft = model.gamma_t * np.hypot(*vtr)
        if ft >= cap * (1 - 1e-9):
            slip += 1
        else:
            stick += 1
    return stick, slip


# ---------------------------------------------------------------------------------------------
# LAMMPS: forces and torques with history; 1000-step trajectories
# ---------------------------------------------------------------------------------------------


@pytest.mark.lammps
@needs_lmp
@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
@pytest.mark.parametrize("nsteps", [1, 30])
def test_lammps_forces_with_history(friction, rotation, nsteps):
    """Dense random disks (deep overlaps, speeds 0.1..10, walls at rest), no gravity: after
    nsteps steps (history built, rotated and rescaled) forces and torques agree with LAMMPS to
    1e-12 of max |F| (torques of max |T|)."""
    model = frictional_model(friction, rotation)
    x, v, d, w = random_dense(0)
    v[w] = 0.0  # walls at rest (they are placed, with zero velocity, every step)
    rng = np.random.default_rng(5)
    spin = np.where(w, 0.0, rng.normal(0.0, 3.0, len(d))) if rotation else None
    st, order = state_from_arrays(x, v, d, w, spin=spin, model=model)
    advance(st, model, nsteps, 0.0, overlap_limit=10.0)
    stick, slip = slip_stick_counts(st, model)
    assert stick >= 10 and slip >= 10, (stick, slip)
    out = lmp.lammps_frictional_run(x, v, spin, d, d**2, w, model.kn, model.gamma_n, model.gamma_t,
                                    model.mu, model.kt, friction, rotation, model.dt, nsteps, 0.0,
                                    (0.0, 0.0), 0.0, model.skin)
    f_l = out["f"][order]
    t_l = out["torque"][order]
    assert np.abs(st.force - f_l).max() <= 1e-12 * np.abs(f_l).max()
    assert np.abs(st.torque - t_l).max() <= 1e-12 * np.abs(t_l).max()
    assert np.abs(st.pos - out["x"][order]).max() <= 1e-12
    if rotation:
        assert np.abs(st.spin - out["spin"][order]).max() <= 1e-12 * np.abs(out["spin"]).max()


def small_drum(seed, n_wall=30, n_mobile=60, spread=0.2):
    """30 wall disks, 60 mobile disks packed (slightly overlapping) at the bottom, random
    velocities: the pile bursts, falls back and flows in the turning drum, with tens of stick and
    slip contacts at every step."""
    rng = np.random.default_rng(seed)
    center = np.array([0.3, -0.2])
    xw, R = ref.drum_walls(n_wall, D_W, center=center)
    xm = ref.hex_pile(n_mobile, 1.05, R - 0.5 * D_W - 0.55, rng=rng, center=center, jitter=0.03)
    dm = ref.bidisperse_diameters(n_mobile, rng=rng)
    x = np.concatenate([xm, xw])
    d = np.concatenate([dm, np.full(n_wall, D_W)])
    w = np.concatenate([np.zeros(n_mobile, bool), np.ones(n_wall, bool)])
    v = np.zeros_like(x)
    v[:n_mobile] = rng.normal(0.0, spread, size=(n_mobile, 2))
    return x, v, d, w, center


@pytest.mark.lammps
@needs_lmp
@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
def test_lammps_trajectory_1000_steps(friction, rotation):
    """A small turning drum with gravity: after 1000 steps positions agree with LAMMPS to 1e-9,
    velocities (and spins) to 1e-9 of their largest value."""
    omega = 0.4
    model = frictional_model(friction, rotation, gravity=1.0)
    x, v, d, w, c = small_drum(0)
    spin = np.where(w, omega, 0.0) if rotation else None
    v = lmp._rigid_wall_velocities(x, v, w, c, omega)
    st, order = state_from_arrays(x, v, d, w, center=c, spin=spin, model=model, omega=omega)
    n = 1000
    counts = []
    for _ in range(10):
        advance(st, model, n // 10, omega)
        counts.append(slip_stick_counts(st, model))
    assert min(c[0] for c in counts) >= 10 and min(c[1] for c in counts) >= 3, counts
    assert st.n_rebuilds >= 3
    if friction == "spring":
        assert np.abs(st.history).max() > 1e-3
    out = lmp.lammps_frictional_run(x, v, spin, d, d**2, w, model.kn, model.gamma_n,
                                    model.gamma_t, model.mu, model.kt, friction, rotation,
                                    model.dt, n, 1.0, c, omega, model.skin)
    mob = ~w[order]
    assert np.abs(st.pos[mob] - x[order][mob]).max() > 0.05  # they moved
    assert np.abs(st.pos - out["x"][order]).max() <= 1e-9
    assert np.abs(st.vel - out["v"][order]).max() <= 1e-9 * np.abs(out["v"]).max()
    if rotation:
        s_l = out["spin"][order]
        np.testing.assert_array_equal(s_l[~mob], omega)  # walls spin with the drum
        assert np.abs(st.spin - s_l).max() <= 1e-9 * np.abs(s_l).max()


# ---------------------------------------------------------------------------------------------
# tangent map: pair JVP and step JVP against central differences; a small perturbation
# ---------------------------------------------------------------------------------------------
#
# Step sizes as in tests/test_tangent.py: h = 1e-6 for one pair (O(1) inputs: truncation ~h^2,
# rounding ~1e-16/h = 1e-10), eps = 1e-7 for the step map (positions ~5, forces ~1e3 here).

PAIR_ARGS = dict(kn=565.97, gn=8.7308, gt=6.8927, mu=0.44, kt=161.7, dt=1.14e-3)


def _pair(inp, dirn, spring=True, update=True, jvp=True):
    p = PAIR_ARGS
    return fr.pair_contact(*inp[:4], inp[4], 0.5, 0.55, inp[5], inp[6], *dirn,
                           p["kn"], p["gn"], p["gt"], p["mu"], p["kt"], p["dt"], spring, update,
                           jvp)


@pytest.mark.parametrize("case", ["stick", "slip", "viscous-stick", "viscous-slip", "setup"])
def test_pair_jvp_matches_central_differences(case):
    """d(force, torques, new xi) of one contact along a random direction of (r, v, w, xi)."""
    rng = np.random.default_rng(["stick", "slip", "viscous-stick", "viscous-slip",
                                 "setup"].index(case))
    spring = not case.startswith("viscous")
    update = case != "setup"
    h = 1e-6
    for _ in range(20):
        # r_ij ~ 0.97 (overlap 0.08), xi roughly tangential with a small normal part
        ang = rng.uniform(0, 2 * np.pi)
        n = np.array([math.cos(ang), math.sin(ang)])
        t = np.array([-n[1], n[0]])
        r = 0.97 * n
        vt_scale = {"stick": 0.05, "slip": 8.0, "viscous-stick": 0.2, "viscous-slip": 8.0,
                    "setup": 0.05}[case]
        v = rng.normal(0, 0.3) * n + rng.normal(0, vt_scale) * t
        xi = rng.normal(0, 0.05 if case in ("stick", "setup") else 0.2) * t + 1e-3 * n
        inp = np.array([*r, *v, rng.normal(0, 0.5), *xi])
        dirn = rng.normal(size=7)
        out = _pair(inp, dirn, spring, update)
        branch = out[0]
        want = 1 if case in ("stick", "viscous-stick", "setup") else 2
        if branch != want:
            continue
        plus = _pair(inp + h * dirn, dirn, spring, update, False)
        minus = _pair(inp - h * dirn, dirn, spring, update, False)
        assert plus[0] == minus[0] == branch
        vals = [1, 2, 3, 4, 5, 6]  # fx, fy, tq_i, tq_j, xi_x, xi_y
        fd = np.array([(plus[k] - minus[k]) / (2 * h) for k in vals])
        jvp = np.array([out[k + 6] for k in vals])
        assert np.abs(fd - jvp).max() <= 1e-6 * max(1.0, np.abs(jvp).max()), (case, fd, jvp)
        return
    pytest.fail(f"no {case} contact drawn")


def _perturbed(st, tan, h):
    s = st.copy()
    s.pos[: s.n_mobile] += h * tan.dpos[: s.n_mobile]
    s.vel[: s.n_mobile] += h * tan.dvel[: s.n_mobile]
    s.force[: s.n_mobile] += h * tan.dforce[: s.n_mobile]
    s.spin[: s.n_mobile] += h * tan.dspin[: s.n_mobile]
    s.torque[: s.n_mobile] += h * tan.dtorque[: s.n_mobile]
    s.history += h * tan.dhistory
    return s


def _flat(st, n):
    """The map's state as one vector: mobile r, v, F, omega, T and every pair's xi."""
    return np.concatenate([st.pos[:n].ravel(), st.vel[:n].ravel(), st.force[:n].ravel(),
                           st.spin[:n], st.torque[:n], st.history[: st.npairs].ravel()])


def _flat_tangent(t, n, npairs):
    return np.concatenate([t.dpos[:n].ravel(), t.dvel[:n].ravel(), t.dforce[:n].ravel(),
                           t.dspin[:n], t.dtorque[:n], t.dhistory[:npairs].ravel()])


def _random_tangent(st, rng, rotation):
    tan = zero_tangent(st)
    n = st.n_mobile
    tan.dpos[:n] = rng.normal(size=(n, 2))
    tan.dvel[:n] = rng.normal(size=(n, 2))
    tan.dforce[:n] = 10 * rng.normal(size=(n, 2))
    if rotation:
        tan.dspin[:n] = rng.normal(size=n)
        tan.dtorque[:n] = rng.normal(size=n)
    touching = np.any(st.history[: st.npairs] != 0, axis=1)
    tan.dhistory[: st.npairs][touching] = 1e-2 * rng.normal(size=(int(touching.sum()), 2))
    return tan


def dense_frictional_state(friction, rotation, seed):
    """(model, state, rng): the dense random disks of seed 1 (walls at rest, spins drawn from rng
    = default_rng(seed) with rotation) after 30 steps of the model, so that stick and slip
    contacts carry history."""
    model = frictional_model(friction, rotation)
    x, v, d, w = random_dense(1)
    v[w] = 0.0
    rng = np.random.default_rng(seed)
    spin = np.where(w, 0.0, rng.normal(0.0, 3.0, len(d))) if rotation else None
    st, _ = state_from_arrays(x, v, d, w, spin=spin, model=model)
    advance(st, model, 30, 0.0, overlap_limit=10.0)
    return model, st, rng


@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
@pytest.mark.parametrize("nsteps", [1, 10])
def test_step_jvp_matches_central_differences(friction, rotation, nsteps):
    """The engine's tangent (renormalisation off) of nsteps steps = central difference of the
    nsteps-step map, to 1e-6 of its norm, from a dense state where stick and slip contacts both
    carry history (and spin)."""
    model, st, rng = dense_frictional_state(friction, rotation, 7)
    stick, slip = slip_stick_counts(st, model)
    assert stick >= 10 and slip >= 10, (stick, slip)
    tan = _random_tangent(st, rng, rotation)
    eps = 1e-7
    outs = []
    for h in (eps, -eps):
        s = _perturbed(st, tan, h)
        advance(s, model, nsteps, 0.0, overlap_limit=10.0)
        outs.append(s)
    s0 = st.copy()
    t0 = tan.copy()
    advance(s0, model, nsteps, 0.0, t0, overlap_limit=10.0, renormalize=False)
    assert all(np.array_equal(o.pairs[: o.npairs], s0.pairs[: s0.npairs]) for o in outs)
    n = st.n_mobile
    fd = (_flat(outs[0], n) - _flat(outs[1], n)) / (2 * eps)
    jvp = _flat_tangent(t0, n, s0.npairs)
    assert np.linalg.norm(fd - jvp) <= 1e-6 * np.linalg.norm(jvp)


@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
def test_all_disk_growth_rate_and_participation_ratio(friction, rotation):
    """The spring/rotation loop's lam_all and pr, from the tangent before and after one step
    (renormalisation off) in the model's norm sq_i = |dr_i|^2 + |dv_i|^2 (+ (d_i/2)^2 domega_i^2
    with rotation) over all mobile disks: lam_all = ln(sum sq' / sum sq) / (2 dt) and
    pr = (sum sq')^2 / (N sum sq'^2), to 1e-12 (without rattlers lam is bitwise the same sum);
    and growth_rate = "all_disks" makes lam_all the record lambda."""
    model, st, rng = dense_frictional_state(friction, rotation, 3)
    tan = _random_tangent(st, rng, rotation)
    n = st.n_mobile

    def sq(t):
        out = np.sum(t.dpos[:n] ** 2 + t.dvel[:n] ** 2, axis=1)
        return out + (0.25 * st.diam[:n] ** 2 * t.dspin[:n] ** 2 if rotation else 0.0)

    before = sq(tan)
    rec = advance(st, model, 1, 0.0, tan, overlap_limit=10.0, renormalize=False)
    after = sq(tan)
    assert rec.lam_all[0] == pytest.approx(0.5 * math.log(after.sum() / before.sum())
                                           / model.dt, rel=1e-12)
    assert rec.pr[0] == pytest.approx(after.sum() ** 2 / (n * np.sum(after ** 2)), rel=1e-12)
    # every disk of the dense state has two contacts or more: the paper's sum is the same sum
    assert rec.rattlers[0] == 0 and rec.lam[0] == rec.lam_all[0] and np.isnan(rec.lam_si[0])
    cfg = small_config(friction=friction, rotation=rotation)
    cfg = cfg.replace(lyapunov=dataclasses.replace(cfg.lyapunov, growth_rate="all_disks"))
    from granchaos import Simulation

    sim = Simulation.from_seed(cfg, 0)
    sim.run(steps=100)
    sim.init_perturbation()
    r = sim.run(steps=50)
    assert np.array_equal(r.lam, r.lam_all, equal_nan=True) and np.isfinite(r.lam).any()


def turning_drum(friction, rotation, seed=0, steps=3000):
    """The small drum of the trajectory test with gravity, after `steps` steps at omega = 0.4."""
    omega = 0.4
    model = frictional_model(friction, rotation, gravity=1.0)
    x, v, d, w, c = small_drum(seed)
    spin = np.where(w, omega, 0.0) if rotation else None
    v = lmp._rigid_wall_velocities(x, v, w, c, omega)
    st, _ = state_from_arrays(x, v, d, w, center=c, spin=spin, model=model, omega=omega)
    advance(st, model, steps, omega)
    return st, model, omega


@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
def test_small_perturbation_follows_tangent_1000_steps(friction, rotation):
    """A perturbation of size eps of the real dynamics (gravity, turning walls, contacts forming
    and breaking, list rebuilds) stays equal to eps times the tangent over 1000 steps.

    The remainder is rounding, not nonlinearity: it grows as eps shrinks (measured: 1e-6..3e-6 at
    eps = 1e-6, 6e-5..3e-4 at 1e-8, ~1e-3..1e-2 at 1e-9), i.e. ~ulp(state) times the growth of
    the dynamics (|J| ~ 5e3..1.4e4 here) divided by eps.  Hence 2e-5 at 1e-6 and 2e-3 at 1e-8."""
    st, model, omega = turning_drum(friction, rotation)
    rng = np.random.default_rng(3)
    tan = _random_tangent(st, rng, rotation)
    scale = np.linalg.norm(_flat_tangent(tan, st.n_mobile, st.npairs))
    base = st.copy()
    t0 = tan.copy()
    rebuilds = base.n_rebuilds
    advance(base, model, 1000, omega, t0, renormalize=False)
    assert base.n_rebuilds > rebuilds
    n = st.n_mobile
    jvp = _flat_tangent(t0, n, base.npairs)
    assert np.linalg.norm(jvp) > 10 * scale  # the dynamics amplify perturbations
    for size, tol in ((1e-6, 2e-5), (1e-8, 2e-3)):
        eps = size / scale
        pert = _perturbed(st, tan, eps)
        advance(pert, model, 1000, omega)
        assert np.array_equal(pert.pairs[: pert.npairs], base.pairs[: base.npairs])
        diff = (_flat(pert, n) - _flat(base, n)) / eps
        assert np.linalg.norm(diff - jvp) <= tol * np.linalg.norm(jvp), size


# ---------------------------------------------------------------------------------------------
# a disk on an incline: static friction holds below tan(theta) = mu; closed-form accelerations
# ---------------------------------------------------------------------------------------------

D_BIG = 2e6  # the incline: one fixed wall disk so large that a run bends the path by < 1e-5 rad


def incline(theta, friction="spring", rotation=False):
    """A small disk (d = m = 1) resting at its equilibrium overlap on the top of a fixed wall disk
    of diameter D_BIG, where the surface is inclined by theta; gravity g = 1 along -y."""
    model = frictional_model(friction, rotation, gravity=1.0)
    delta0 = math.cos(theta) / model.kn
    dist = 0.5 * (D_BIG + 1.0) - delta0
    x = np.array([[dist * math.sin(theta), dist * math.cos(theta)], [0.0, 0.0]])
    st, _ = state_from_arrays(x, np.zeros((2, 2)), np.array([1.0, D_BIG]),
                              np.array([False, True]), model=model)
    return st, model


def _downhill(st, theta):
    return np.array([math.cos(theta), -math.sin(theta)])


def test_incline_sticks_below_friction_angle():
    """Non-rotating: tan(theta) = 0.8 mu holds, the spring stretched to k_t xi = m g sin(theta).
    (A rotating disk rolls instead: see the rolling tests below.)"""
    theta = math.atan(0.8 * 0.44)
    st, model = incline(theta)
    advance(st, model, 20000, 0.0)
    assert abs(st.vel[0] @ _downhill(st, theta)) < 1e-8
    xi = np.hypot(*st.history[0])
    assert model.kt * xi == pytest.approx(math.sin(theta), rel=1e-6)
    assert np.hypot(*(st.pos[0] - incline(theta)[0].pos[0])) < 2 * xi  # it crept by ~xi only


def _acceleration(st, model, theta, steps=4000, skip=1000):
    """Downhill acceleration from a least-squares line through the downhill velocity (after
    `skip` steps of transient) and the state at the end."""
    advance(st, model, skip, 0.0)
    v = np.empty(steps)
    w = np.empty(steps)
    for k in range(steps):  # one step per call: the velocity after every step
        advance(st, model, 1, 0.0)
        v[k] = st.vel[0] @ _downhill(st, theta)
        w[k] = st.spin[0]
    t = model.dt * np.arange(steps)
    return np.polyfit(t, v, 1)[0], np.polyfit(t, w, 1)[0]


@pytest.mark.parametrize("ratio", [1.2, 2.0])
def test_incline_slides_above_friction_angle(ratio):
    """Non-rotating, tan(theta) = ratio mu: Coulomb sliding, a = g (sin(theta) - mu cos(theta))."""
    theta = math.atan(ratio * 0.44)
    st, model = incline(theta)
    a, _ = _acceleration(st, model, theta)
    assert a == pytest.approx(math.sin(theta) - 0.44 * math.cos(theta), rel=1e-4)


def test_incline_rolls_without_slipping_below_three_mu():
    """Rotating uniform disk (I = m d^2/8), tan(theta) = 2 mu < 3 mu: static friction makes it
    roll, a = (2/3) g sin(theta), angular acceleration -a/R (clockwise going right-down)."""
    theta = math.atan(2.0 * 0.44)
    st, model = incline(theta, rotation=True)
    a, alpha = _acceleration(st, model, theta)
    assert a == pytest.approx(2.0 / 3.0 * math.sin(theta), rel=1e-3)
    assert alpha == pytest.approx(-a / 0.5, rel=1e-3)


def test_incline_rolls_and_slides_above_three_mu():
    """Rotating disk, tan(theta) = 4 mu > 3 mu: sliding, a = g (sin - mu cos), and the friction
    torque mu m g cos(theta) R spins it up at alpha = -2 mu g cos(theta)/R (I = m R^2/2)."""
    theta = math.atan(4.0 * 0.44)
    st, model = incline(theta, rotation=True)
    a, alpha = _acceleration(st, model, theta)
    assert a == pytest.approx(math.sin(theta) - 0.44 * math.cos(theta), rel=1e-4)
    # lever arm R - delta/2 (LAMMPS's dist_to_contact): a relative 1e-3 correction at this overlap
    delta = math.cos(theta) / model.kn
    assert alpha == pytest.approx(-0.44 * math.cos(theta) * (0.5 - 0.5 * delta) / 0.125, rel=1e-4)


# ---------------------------------------------------------------------------------------------
# history across list rebuilds and restarts; config; protocols
# ---------------------------------------------------------------------------------------------


def test_remap_history_moves_rows_by_pair_key():
    rng = np.random.default_rng(0)
    m = 50
    old = np.array(sorted({(int(i), int(j)) for i, j in rng.integers(0, m, (300, 2)) if i < j}))
    hist = rng.normal(size=(len(old), 2))
    keep = rng.random(len(old)) < 0.7
    fresh = np.array([(i, j) for i in range(m) for j in range(i + 1, m)
                      if (i, j) not in set(map(tuple, old))][:40])
    new = np.concatenate([old[keep], fresh])
    perm = rng.permutation(len(new))
    new = new[perm]
    out = np.full((len(new) + 5, 2), np.nan)
    remap_history(old, len(old), hist, new, len(new), out, m)
    lookup = {tuple(p): h for p, h in zip(old, hist)}
    for k, p in enumerate(new):
        want = lookup.get(tuple(p), np.zeros(2))
        np.testing.assert_array_equal(out[k], want)
    assert np.isnan(out[len(new):]).all()  # rows past the list untouched


@pytest.mark.parametrize("friction,rotation", MODELS[:2], ids=IDS[:2])
def test_history_survives_list_rebuilds(friction, rotation):
    """The same 1000 steps with skins 0.2 and 0.01 (about 8 times more rebuilds, other pair
    orders) agree to rounding: history is carried by pair, not by list index.  Losing it at a
    rebuild would change forces by k_t xi ~ 1e-1 at once."""
    st, model, omega = turning_drum(friction, rotation)
    other = st.copy()
    fine = dataclasses.replace(model, skin=0.01)
    r0 = st.n_rebuilds
    advance(st, model, 1000, omega)
    advance(other, fine, 1000, omega)
    assert other.n_rebuilds - r0 > 5 * (st.n_rebuilds - r0) > 0
    assert np.abs(st.history).max() > 1e-3
    assert np.abs(st.pos - other.pos).max() <= 1e-11
    assert np.abs(st.vel - other.vel).max() <= 1e-10


def small_config(**model):
    base = dict(n_mobile=40, n_wall=30, period=9.0)
    base.update(model)
    return Config.from_dict({
        "model": base,
        "settle": {"hold": 0.2},
        "protocol": {"equilibration_angle": 1.0, "onset_duration": 0.05, "decay_rotating": 0.03,
                     "decay_total": 0.06, "block": 0.01}})


@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
def test_restart_continues_bit_for_bit(friction, rotation, tmp_path):
    """Run, save the state (history, spins, torques as additive datasets), load, run on: the
    same arrays bit for bit as one uninterrupted run (a list rebuild happens after the load)."""
    from granchaos import Simulation
    from granchaos.formats.run_file import load_state, save_state
    sim = Simulation.from_seed(small_config(friction=friction, rotation=rotation), 4)
    sim.run(steps=3000, rotating=False)
    sim.run(steps=200, rotating=True)
    path = tmp_path / "s.h5"
    save_state(path, sim)
    again = load_state(path)
    r0 = sim.state.n_rebuilds
    sim.run(steps=1500, rotating=True)
    again.run(steps=1500, rotating=True)
    assert sim.state.n_rebuilds > r0
    for name in ("pos", "vel", "force", "spin", "torque"):
        np.testing.assert_array_equal(getattr(sim.state, name), getattr(again.state, name))
    n = sim.state.npairs
    np.testing.assert_array_equal(sim.state.history[:n], again.state.history[:n])
    if friction == "spring":
        assert np.abs(sim.state.history).max() > 0


def test_config_fields_and_errors():
    cfg = small_config(friction="spring", rotation=True, k_t=50.0)
    assert Config.from_json(cfg.to_json()) == cfg
    m = reduce_model(cfg.model)
    assert m.kt == pytest.approx(50.0 / 352.1 * m.kn, rel=1e-12) and m.rotation and m.frictional
    assert not reduce_model(Config().model).frictional
    assert Config().model.k_t == pytest.approx(2.0 / 7.0 * Config().model.k_n, rel=1e-12)
    for bad, msg in [({"friction": "coulomb"}, "model.friction"), ({"k_t": -1.0}, "model.k_t"),
                     ({"k_t": 0.0}, "model.k_t"), ({"rotation": 1}, "model.rotation"),
                     ({"rotation": "yes"}, "model.rotation")]:
        with pytest.raises(ConfigError, match=msg) as exc:
            Config.from_dict({"model": bad})
        assert "\n" not in str(exc.value)


@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
def test_protocol_pair_runs_with_friction(friction, rotation):
    """settle -> onset -> stop -> decay runs unchanged; lambda(t) is recorded and finite."""
    from granchaos.protocols import run_protocol
    res = run_protocol("pair", small_config(friction=friction, rotation=rotation), 2)
    for name in ("onset", "decay"):
        lam = res.records[name].lam
        assert len(lam) > 0 and np.isfinite(lam).mean() > 0.9
    assert res.settle_time > 0


def test_default_model_takes_the_eq1_path(monkeypatch):
    """friction = "viscous", rotation = false never enters the frictional kernels and keeps no
    spin, torque or history (its results are those of kernels/integrate.run_steps, bit for bit)."""
    import granchaos.stepping as gi
    from granchaos import Simulation

    def refuse(*args, **kwargs):
        raise AssertionError("the Eq. (1) model entered the frictional engine")

    monkeypatch.setattr(gi._fr, "run_steps_frictional", refuse)
    monkeypatch.setattr(gi._fr, "accumulate_frictional", refuse)
    sim = Simulation.from_seed(small_config(), 3)
    sim.init_perturbation()
    sim.run(steps=200, rotating=True)
    assert sim.state.spin is None and sim.state.torque is None and sim.state.history is None
    assert sim.tangent.dhistory is None


def test_spectrum_refuses_the_frictional_models():
    """advance_k (k vectors, QR) implements Eq. (1) only; it must not silently drop friction."""
    from granchaos.stepping import TangentSet, advance_k
    st, model, omega = turning_drum("spring", False, steps=10)
    m = st.n_disks
    ts = TangentSet(np.zeros((2, m, 2)), np.zeros((2, m, 2)), np.zeros((2, m, 2)))
    with pytest.raises(ValueError, match="Eq. \\(1\\) only"):
        advance_k(st, model, 5, omega, ts)


@pytest.mark.parametrize("friction,rotation", MODELS, ids=IDS)
def test_kernel_force_call_matches_numpy_reference(friction, rotation):
    """One force call of the engine (history advanced, rotated, rescaled; spin) equals the O(M^2)
    NumPy reference of tests/reference.py to 1e-12 of max |F|, |T|, |xi| (no LAMMPS needed)."""
    model = frictional_model(friction, rotation)
    x, v, d, w = random_dense(2)
    v[w] = 0.0
    rng = np.random.default_rng(9)
    spin = np.where(w, 0.0, rng.normal(0.0, 3.0, len(d))) if rotation else None
    st, _ = state_from_arrays(x, v, d, w, spin=spin, model=model)
    advance(st, model, 20, 0.0, overlap_limit=10.0)
    before = {tuple(p): st.history[k].copy() for k, p in enumerate(st.pairs[: st.npairs])}
    # the state the next force call sees: half kick and drift (walls at rest, placed by the step)
    half = 0.5 * model.dt
    vel = st.vel + half * st.inv_mass[:, None] * st.force
    pos = st.pos + model.dt * vel
    spins = st.spin + (half * inverse_inertia(st) * st.torque if rotation else 0.0)
    advance(st, model, 1, 0.0, overlap_limit=10.0)
    n = st.n_mobile
    pos[n:] = st.pos[n:]
    vel[n:] = 0.0
    f, tq, hist = ref.reference_frictional_forces(
        pos, vel, spins, st.diam, st.is_wall.astype(bool), before, model.kn, model.gamma_n,
        model.gamma_t, model.mu, model.kt, model.dt, spring=friction == "spring")
    assert np.abs(st.pos - pos).max() <= 1e-13
    assert np.abs(st.force - f).max() <= 1e-12 * np.abs(f).max()
    assert np.abs(st.torque - tq).max() <= 1e-12 * np.abs(tq).max()
    if friction == "spring":
        xi_max = max(np.abs(h).max() for h in hist.values())
        for k, p in enumerate(st.pairs[: st.npairs]):
            want = hist.get(tuple(p), np.zeros(2))
            assert np.abs(st.history[k] - want).max() <= 1e-12 * xi_max, tuple(p)
        assert len(hist) == st.ncontact.sum() // 2
