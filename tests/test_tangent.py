"""Tangent space (Issue 3): the JVP of Eq. (1), the tangent map of the engine's step, its agreement
with the real dynamics, an analytic case, the sign of lambda in a jammed pile, rattler exclusion.

Reduced units throughout.

Finite-difference step sizes.  Eq. (1) is piecewise smooth: linear in delta and v_n, with the
geometric nonlinearity of n(r) on the scale |r| ~ 1 and kinks at delta = 0 (force jump),
gamma_t |v_t| = mu |f_n| (branch change) and, in the Coulomb branch, v_t = 0 and f_n = 0.  Away
from kinks a central difference with step h has truncation error ~ h^2 (relative) and rounding
error ~ ulp(x) / h relative to O(1) directions, where x ~ 33 (positions in the drum) or ~ 30
(forces): h = 1e-6 for single pairs and forces gives ~1e-9; for the step map eps = 1e-7 keeps the
rounding error (~2e-8, amplified by the dynamics over 100 steps) well below the 1e-6 tolerance
while making it unlikely (probability ~ eps) that a perturbation moves a contact event across a
step boundary (which the exact Jacobian of the smooth piece cannot see).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import (D_S, brute_force_pairs, free_model, params_dict, perturbed_run,
                      random_dense, random_mobile_tangent)
from granchaos import contact_force_jvp, contact_forces
from granchaos.stepping import advance, new_state, zero_tangent
from granchaos.kernels.contact import COULOMB, VISCOUS, pair_force, pair_force_jvp
from granchaos.lyapunov import perturbation_norm, random_perturbation, rattler_mask, tangent_step

H_PAIR = 1e-6
EPS_MAP = 1e-7


# ---------------------------------------------------------------------------------------------
# the JVP of Eq. (1), pair by pair and globally
# ---------------------------------------------------------------------------------------------


def _kink_state(r, v, cd, prm):
    """(in contact, branch, sign v_t, sign f_n) at one point: what must not change across the
    difference stencil for Eq. (1) to be smooth there."""
    kn, gn, gt, mu = prm
    _, _, delta, branch = pair_force(r[0], r[1], v[0], v[1], cd, kn, gn, gt, mu)
    if branch == 0:
        return (False,)
    dist = math.hypot(r[0], r[1])
    n = r / dist
    vn = v @ n
    vt = -v[0] * n[1] + v[1] * n[0]
    fn = -kn * delta - gn * vn
    if branch == COULOMB:
        return (True, branch, vt > 0, fn > 0)
    return (True, branch)


def pairwise_jvp_check(pos, vel, diam, is_wall, dpos, dvel, prm, h=H_PAIR):
    """Compare pair_force_jvp with central differences of pair_force for every pair that is in
    contact somewhere on the stencil.  Returns (relative errors of the smooth pairs, number of
    pairs near a kink, branch counts of the smooth pairs)."""
    kn, gn, gt, mu = prm
    pairs = sorted(brute_force_pairs(pos, diam, is_wall, 0.01))
    errors = []
    kinked = 0
    counts = {VISCOUS: 0, COULOMB: 0}
    for i, j in pairs:
        r, v = pos[i] - pos[j], vel[i] - vel[j]
        dr, dv = dpos[i] - dpos[j], dvel[i] - dvel[j]
        cd = 0.5 * (diam[i] + diam[j])
        states = {_kink_state(r + s * h * dr, v + s * h * dv, cd, prm) for s in (-1, 0, 1)}
        if len(states) > 1:
            kinked += 1
            continue
        (st,) = states
        if not st[0]:
            continue
        fx, fy, dfx, dfy, _, branch = pair_force_jvp(r[0], r[1], v[0], v[1], dr[0], dr[1],
                                                     dv[0], dv[1], cd, kn, gn, gt, mu)
        fp = pair_force(*(r + h * dr), *(v + h * dv), cd, kn, gn, gt, mu)
        fm = pair_force(*(r - h * dr), *(v - h * dv), cd, kn, gn, gt, mu)
        fd = np.array([fp[0] - fm[0], fp[1] - fm[1]]) / (2 * h)
        jvp = np.array([dfx, dfy])
        # sanity: the JVP kernel returns the same force as pair_force
        f0 = pair_force(*r, *v, cd, kn, gn, gt, mu)
        assert (fx, fy) == (f0[0], f0[1])
        errors.append(np.linalg.norm(fd - jvp) / np.linalg.norm(jvp))
        counts[branch] += 1
    return np.array(errors), kinked, counts


def _directions(m, seed, walls=None):
    rng = np.random.default_rng(seed)
    dpos, dvel = rng.normal(size=(m, 2)), rng.normal(size=(m, 2))
    if walls is not None:
        dpos[walls] = 0.0
        dvel[walls] = 0.0
    return dpos, dvel


def _config(name, settled, flowing):
    if name == "settled":
        s = settled.state
    elif name == "flowing":
        s = flowing.state
    else:
        x, v, d, w = random_dense(int(name[-1]))
        return x, v, d, w, None
    wall = s.is_wall.astype(bool)
    return s.pos, s.vel, s.diam, wall, wall


@pytest.mark.parametrize("name", ["settled", "flowing", "random0", "random1"])
def test_pair_jvp_matches_finite_differences(name, settled, flowing):
    x, v, d, w, fixed = _config(name, settled, flowing)
    prm = settled.model.contact_params
    dpos, dvel = _directions(len(d), 3, fixed)
    errors, kinked, counts = pairwise_jvp_check(x, v, d, w, dpos, dvel, prm)
    assert len(errors) > 50
    assert errors.max() <= 1e-6
    assert kinked <= 0.01 * (len(errors) + kinked)  # only pairs within h of a kink are left out
    assert counts[VISCOUS] > 0
    if name != "settled":  # a pile at rest has no sliding contact
        assert counts[COULOMB] >= 10, counts


@pytest.mark.parametrize("name", ["flowing", "random0", "random2"])
def test_global_jvp_matches_finite_differences(name, settled, flowing):
    """contact_force_jvp of the whole configuration (walls fixed or, for the random ones,
    perturbed too) against central differences of contact_forces, when no pair is near a kink."""
    x, v, d, w, fixed = _config(name, settled, flowing)
    prm = settled.model.contact_params
    dpos, dvel = _directions(len(d), 5, fixed)
    h = H_PAIR
    _, kinked, counts = pairwise_jvp_check(x, v, d, w, dpos, dvel, prm, h=h)
    assert kinked == 0 and counts[COULOMB] > 0 and counts[VISCOUS] > 0
    p = params_dict(settled.model)
    jvp = contact_force_jvp(x, v, d, dpos, dvel, is_wall=w, params=p)
    fp = contact_forces(x + h * dpos, v + h * dvel, d, is_wall=w, params=p)
    fm = contact_forces(x - h * dpos, v - h * dvel, d, is_wall=w, params=p)
    fd = (fp - fm) / (2 * h)
    assert np.abs(fd - jvp).max() <= 1e-6 * np.abs(jvp).max()
    # Newton's third law holds for the tangent forces too
    assert np.abs(jvp.sum(axis=0)).max() <= 1e-10 * np.abs(jvp).max()


# ---------------------------------------------------------------------------------------------
# the tangent map of the engine's step
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("nsteps", [1, 100])
def test_tangent_map_matches_finite_differences_of_step_map(nsteps, flowing):
    model = flowing.model
    s0 = flowing.state
    omega = model.omega  # the drum keeps turning
    assert s0.omega == omega
    t0 = random_mobile_tangent(s0, 21, force_scale=50.0)
    s1, t1, rec = tangent_step(s0, t0, model, nsteps=nsteps, renormalize=False)
    sp, rp = perturbed_run(s0, t0, EPS_MAP, lambda s: advance(s, model, nsteps, omega))
    sm, rm = perturbed_run(s0, t0, -EPS_MAP, lambda s: advance(s, model, nsteps, omega))
    # the unperturbed tangent_step state is the plain engine state
    ref = s0.copy()
    advance(ref, model, nsteps, omega)
    np.testing.assert_array_equal(s1.pos, ref.pos)
    # no contact was made or broken differently by the perturbation (delta = 0 kink)
    np.testing.assert_array_equal(rp.contacts, rm.contacts)
    for name, tan in (("pos", t1.dpos), ("vel", t1.dvel), ("force", t1.dforce)):
        fd = (getattr(sp, name) - getattr(sm, name)) / (2 * EPS_MAP)
        assert np.abs(fd - tan).max() <= 1e-6 * np.abs(tan).max(), name
    # walls carry no perturbation
    n = s0.n_mobile
    assert np.all(t1.dpos[n:] == 0) and np.all(t1.dvel[n:] == 0)


def test_perturbation_growth_matches_tangent_over_1000_steps(flowing):
    """Two real trajectories 1e-8 apart against the tangent vector (renormalize=False)."""
    model = flowing.model
    s0 = flowing.state
    n = s0.n_mobile
    omega = model.omega
    t0 = random_perturbation(s0, np.random.default_rng(8), 0.1)
    eps = 1e-8
    s1, t1, _ = tangent_step(s0, t0, model, omega=omega, nsteps=1000, renormalize=False)
    a, b = s0.copy(), s0.copy()
    b.pos[:n] += eps * t0.dpos[:n]
    b.vel[:n] += eps * t0.dvel[:n]
    ra = advance(a, model, 1000, omega)
    rb = advance(b, model, 1000, omega)
    np.testing.assert_array_equal(ra.contacts, rb.contacts)
    real = np.sqrt(np.sum((b.pos[:n] - a.pos[:n]) ** 2 + (b.vel[:n] - a.vel[:n]) ** 2)) / eps
    tangent = perturbation_norm(t1, n)
    assert abs(math.log(tangent)) > 0.1  # the norm did change appreciably
    assert real == pytest.approx(tangent, rel=1e-3)
    # the direction agrees too (rounding of 1e-8 differences of O(30) positions: ~1e-3)
    diff = np.concatenate([(b.pos[:n] - a.pos[:n]) / eps - t1.dpos[:n],
                           (b.vel[:n] - a.vel[:n]) / eps - t1.dvel[:n]])
    assert np.linalg.norm(diff) <= 1e-2 * tangent


# ---------------------------------------------------------------------------------------------
# analytic case: the normal mode of a head-on contact is a damped oscillator
# ---------------------------------------------------------------------------------------------


def _damped(t, x0, v0, omega, beta):
    e = math.exp(-beta * t)
    c, s = math.cos(omega * t), math.sin(omega * t)
    x = e * (x0 * c + (v0 + beta * x0) / omega * s)
    v = e * (v0 * c - (omega * x0 + beta * (v0 + beta * x0) / omega) * s)
    return x, v


def _head_on_tangent_errors(xi0, xid0, dt_factor, m_eff: bool):
    """Max deviation (relative to the initial amplitude) of the tangent relative coordinate
    xi = dx_1 - dx_0 and its rate from the damped oscillator
    xi'' + (gamma_n/m) xi' + (k_n/m) xi = 0 over the steps fully inside the contact, with
    m = m_ij (the paper's) or m = m_ij - gamma_n dt/2 (the scheme's effective mass)."""
    model = free_model(dt_factor)
    kn, gn, _, _ = model.contact_params
    d0 = d1 = D_S
    m0, m1 = d0**2, d1**2
    m_ij = m0 * m1 / (m0 + m1)
    u = 1.0
    pos = np.array([[0.0, 0.0], [0.5 * (d0 + d1), 0.0]])
    vel = np.array([[0.5 * u, 0.0], [-0.5 * u, 0.0]])
    s = new_state(model, pos, np.array([d0, d1]), vel)
    t = zero_tangent(s)
    t.dpos[:, 0] = [-0.5 * xi0, 0.5 * xi0]
    t.dvel[:, 0] = [-0.5 * xid0, 0.5 * xid0]
    # stored-force perturbation consistent with the stored force F(r_0, v_0)
    t.dforce[:] = contact_force_jvp(s.pos, s.vel, s.diam, t.dpos, t.dvel, params=params_dict(model))
    m = m_ij - 0.5 * gn * model.dt if m_eff else m_ij
    omega = math.sqrt(kn / m - gn**2 / (4 * m**2))
    beta = gn / (2 * m)
    steps = int(math.pi / omega / model.dt)
    s1, t1 = s, t
    err = 0.0
    scale_x = abs(xi0) + abs(xid0) / omega
    scale_v = omega * abs(xi0) + abs(xid0)
    for k in range(1, steps):
        s1, t1, rec = tangent_step(s1, t1, model, nsteps=1, renormalize=False)
        assert rec.contacts[0] == 1
        x, v = _damped(k * model.dt, xi0, xid0, omega, beta)
        err = max(err, abs(t1.dpos[1, 0] - t1.dpos[0, 0] - x) / scale_x,
                  abs(t1.dvel[1, 0] - t1.dvel[0, 0] - v) / scale_v)
    assert np.all(t1.dpos[:, 1] == 0) and np.all(t1.dvel[:, 1] == 0)  # stays along the normal
    assert np.all(t1.dpos.sum(axis=0) == 0)  # no centre-of-mass perturbation
    return err, (omega * model.dt) ** 2, gn * model.dt / m_ij


@pytest.mark.parametrize("xi0, xid0", [(1.0, 0.0), (0.0, 1.0), (0.6, -8.0)])
def test_head_on_tangent_is_damped_oscillator(xi0, xid0):
    """The tangent vector along the normal follows the closed form of the damped oscillator.

    The LAMMPS-form velocity Verlet takes the dashpot force from the half-kicked velocity, which
    makes it exactly the (second-order) implicit velocity Verlet of the oscillator with mass
    m_ij - gamma_n dt/2.  Hence: against that closed form the error is O((omega dt)^2)
    (measured <= 2e-4 vs (omega dt)^2 = 1.4e-3); against the paper's m_ij it is first order,
    bounded by gamma_n dt / m_ij (2 %; measured <= 0.8 %), and halves with dt.
    """
    err_mod, odt2, _ = _head_on_tangent_errors(xi0, xid0, 1.0, m_eff=True)
    assert err_mod <= odt2
    err, _, first_order = _head_on_tangent_errors(xi0, xid0, 1.0, m_eff=False)
    assert err <= first_order
    err_half, _, _ = _head_on_tangent_errors(xi0, xid0, 0.5, m_eff=False)
    assert 1.7 <= err / err_half <= 2.3  # first order in dt
    err_mod_half, odt2_half, _ = _head_on_tangent_errors(xi0, xid0, 0.5, m_eff=True)
    assert err_mod_half <= odt2_half
    assert err_mod / err_mod_half > 3.4  # second order in dt


# ---------------------------------------------------------------------------------------------
# lambda in a jammed pile; rattler exclusion
# ---------------------------------------------------------------------------------------------


def test_jammed_pile_at_rest_has_negative_lambda(settled):
    sim = settled
    sim.init_perturbation()
    rec = sim.run(steps=4000, rotating=False)
    assert np.all(np.isfinite(rec.lam))
    assert rec.rattlers.max() <= 0.02 * sim.state.n_mobile
    mean = float(np.mean(rec.lam))  # 1/s
    assert mean < 0
    # the perturbation shrinks overall: not a marginal sign (measured ~ -20 1/s over 0.16 s)
    assert mean * rec.t[-1] < -1.0


def test_rattlers_excluded_from_growth_rate(settled):
    """The settled pile plus three disks placed far from everything (0 contacts) and an isolated
    touching pair (1 contact each): one step with renormalize=False; lambda recorded by the
    kernel equals the hand-computed growth of the tangent vector over the non-rattlers only."""
    sim = settled
    model = sim.model
    s0 = sim.state
    n0 = s0.n_mobile
    extra_pos = np.array([[0.0, 5.0], [8.0, 10.0], [-10.0, 15.0], [-5.0, 0.0], [-5.0 + 0.98, 0.0]])
    pos = np.concatenate([s0.pos[:n0], extra_pos])
    diam = np.concatenate([s0.diam[:n0], np.ones(len(extra_pos))])
    vel = np.concatenate([s0.vel[:n0], np.zeros((len(extra_pos), 2))])
    state = new_state(model, pos, diam, vel)
    n = state.n_mobile
    placed = np.arange(n0, n)
    tangent = random_perturbation(state, np.random.default_rng(4), 1.0)
    tangent.dpos[placed] *= 30.0  # the rattlers carry a large share of the perturbation
    tangent.dvel[placed] *= 30.0
    s1, t1, rec = tangent_step(state, tangent, model, omega=0.0, nsteps=1, renormalize=False)
    rattlers = rattler_mask(s1)
    assert np.all(rattlers[placed])
    assert s1.ncontact[n - 2] == s1.ncontact[n - 1] == 1 and np.all(s1.ncontact[n0:n - 2] == 0)
    assert rec.rattlers[0] == rattlers.sum()
    keep = ~rattlers
    before = perturbation_norm(tangent, n, keep)
    after = perturbation_norm(t1, n, keep)
    expected = math.log(after / before) / model.dt
    assert rec.lam[0] == pytest.approx(expected, rel=1e-12)
    # including the rattlers would give a clearly different number
    everything = math.log(perturbation_norm(t1, n) / perturbation_norm(tangent, n)) / model.dt
    assert abs(everything - expected) > 1e-3 * abs(expected)
