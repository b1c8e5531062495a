"""k tangent vectors with QR (issue 11): an analytic two-disk spectrum, the
volume law of a small pile against the one-vector engine, and independence of lambda_1 from k.

Reduced units throughout.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import D_S, free_model
from granchaos.stepping import TangentSet, advance, advance_k, new_state, zero_tangent
from granchaos.lyapunov import basis_tangent_set, random_tangent_set, tangent_step
from ieee import assert_ieee_equal


def _two_disks_at_contact():
    """Two small disks exactly touching (delta = 0), at rest, no gravity, no walls: a fixed
    point of the dynamics whose tangent map is constant."""
    model = free_model()
    pos = np.array([[0.0, 0.0], [D_S, 0.0]])
    state = new_state(model, pos, np.array([D_S, D_S]))
    return model, state


def test_two_disk_spectrum_equals_closed_form():
    """At the contact fixed point the step map's tangent is constant; its invariant blocks are
    the centre of mass (two Jordan blocks of eigenvalue 1), the relative tangential position
    (eigenvalue 1), the relative tangential velocity (1 - gamma_t dt / m_ij) and the relative
    normal damped oscillation (a complex pair of modulus sqrt(1 - gamma_n dt / m_ij): the
    determinant of the (x, w) map x' = x + dt w', w' = w + dt (-k x - gamma w)/m).

    Once the span of the leading vectors has converged to an invariant subspace, the sum of
    their ln R_qq per step is exactly ln |det| of the map on it (a volume ratio): checked per step
    to 1e-9 for the neutral block (5 vectors), the oscillation (vectors 6-7) and the last vector.
    Individual exponents of a complex pair oscillate and those of a Jordan block decay like
    ln(T)/T, so their time averages are checked against the log-moduli to within 2 ln(T)/T.
    """
    model, state = _two_disks_at_contact()
    kn, gn, gt, _ = model.contact_params
    m_ij = 0.5  # two unit masses
    dt = model.dt
    tangents = random_tangent_set(state, np.random.default_rng(0), 8)
    steps = 20_000
    rec = advance_k(state, model, steps, 0.0, tangents)
    assert np.all(rec.contacts == 1) and np.all(state.vel == 0.0)
    local = rec.local * dt  # ln R_qq per step
    settled = slice(steps // 2, None)
    neutral = local[settled, :5].sum(axis=1)
    oscill = local[settled, 5:7].sum(axis=1)
    last = local[settled, 7]
    ln_osc = math.log(1.0 - gn * dt / m_ij)
    ln_visc = math.log(1.0 - gt * dt / m_ij)
    assert np.max(np.abs(neutral)) <= 1e-9 * abs(ln_osc)
    assert np.max(np.abs(oscill - ln_osc)) <= 1e-9 * abs(ln_osc)
    assert np.max(np.abs(last - ln_visc)) <= 1e-9 * abs(ln_visc)
    expected = np.sort([0.0] * 5 + [0.5 * ln_osc] * 2 + [ln_visc])[::-1] / dt
    averages = np.mean(rec.local, axis=0)
    bound = 2.0 * math.log(steps) / (steps * dt)
    assert np.all(np.abs(averages - expected) <= bound), (averages, expected, bound)


def _small_pile(seed=2, n=20):
    """A small drum (24 wall disks, radius ~5 d_s) with n mobile disks fallen to its bottom,
    under gravity: contacts between disks and with the walls, and rattlers."""
    from granchaos import Config, Simulation

    cfg = Config.from_dict({"model": {"n_mobile": n, "n_wall": 24}})
    sim = Simulation.from_seed(cfg, seed)
    advance(sim.state, sim.model, 3000, 0.0, overlap_limit=0.5)
    return sim.model, sim.state


def test_full_spectrum_sum_equals_log_determinant_of_the_step_map():
    """The sum of all 4N exponents over T steps equals ln |det| of the engine's T-step tangent
    map, i.e. the sum over steps of ln |det J_n| (J_n the step's Jacobian in the coordinates
    (dr_i, dv_i) of the mobile disks, with the stored-force perturbation starting at zero as in
    the paper).  The map is built column by column with the one-vector engine (an independent
    code path: kernels/integrate.py with the JVP of kernels/contact.py) from the 4N unit vectors.
    """
    model, state = _single_pile_state()
    n = state.n_mobile
    steps = 150
    basis = basis_tangent_set(state)
    columns = []
    for q in range(4 * n):
        t = zero_tangent(state)
        t.dpos[:], t.dvel[:] = basis.dpos[q], basis.dvel[q]
        _, t1, _ = tangent_step(state, t, model, omega=0.0, nsteps=steps)
        columns.append(np.concatenate([t1.dpos[:n], t1.dvel[:n]], axis=1).ravel())
    phi = np.array(columns).T
    sign, logdet = np.linalg.slogdet(phi)
    assert sign != 0
    s = state.copy()
    rec = advance_k(s, model, steps, 0.0, basis)
    total = float(np.sum(rec.local) * model.dt)
    assert abs(total - logdet) <= 1e-10 * abs(logdet), (total, logdet)
    assert logdet < 0  # dissipative contacts contract phase-space volume


def _single_pile_state():
    return _small_pile()


def test_lambda_1_does_not_depend_on_k():
    """Vector 0 and its QR diagonal are computed independently of the later vectors (the QR
    processes vectors in order: column q uses columns 0..q only), so lambda_1 is bitwise the
    same for every k; so is lambda_2 for every k >= 2 from the same first two vectors."""
    model, state = _single_pile_state()
    full = random_tangent_set(state, np.random.default_rng(5), 6)
    results = {}
    for k in (1, 2, 6):
        sub = TangentSet(full.dpos[:k].copy(), full.dvel[:k].copy(), full.dforce[:k].copy())
        s = state.copy()
        results[k] = advance_k(s, model, 300, 0.0, sub)
    for k in (2, 6):
        assert np.array_equal(results[k].local[:, 0], results[1].local[:, 0])
        assert np.array_equal(results[k].lam, results[1].lam)
    assert np.array_equal(results[6].local[:, 1], results[2].local[:, 1])


@pytest.mark.parametrize("qr_every", [1, 3])
def test_vector_0_growth_matches_the_one_vector_engine(qr_every):
    """Section II.3's lambda from vector 0 of the QR engine equals the one-vector engine's
    lambda from the same initial vector (the same tangent map; the JVP regrouped, so equal to
    rounding amplified by the dynamics), also when the QR runs only every few steps."""
    model, state = _single_pile_state()
    tangents = random_tangent_set(state, np.random.default_rng(9), 3)
    one = zero_tangent(state)
    one.dpos[:], one.dvel[:] = tangents.dpos[0], tangents.dvel[0]
    s1, s2 = state.copy(), state.copy()
    ref = advance(s1, model, 500, 0.0, one)
    rec = advance_k(s2, model, 500, 0.0, tangents, qr_every=qr_every)
    finite = np.isfinite(ref.lam)
    assert finite.sum() > 400
    assert np.array_equal(finite, np.isfinite(rec.lam))
    np.testing.assert_allclose(rec.lam[finite], ref.lam[finite], rtol=1e-9, atol=1e-9)
    qr_steps = np.isfinite(rec.local[:, 0])
    assert qr_steps.sum() == 500 // qr_every
    assert np.array_equal(np.nonzero(qr_steps)[0] % qr_every, np.full(qr_steps.sum(), qr_every - 1))


def test_tangent_set_rejects_bad_sizes():
    model, state = _two_disks_at_contact()
    with pytest.raises(ValueError, match="vectors"):
        random_tangent_set(state, np.random.default_rng(0), 9)
    with pytest.raises(ValueError, match="qr_every"):
        advance_k(state, model, 10, 0.0, random_tangent_set(state, np.random.default_rng(0), 2),
                  qr_every=0)


def _columns(tangents, n, field="pv"):
    """The vectors as the columns of a (4N, K) matrix (dr, dv of the mobile disks), or of the
    (2N, K) matrix of their stored-force perturbations (field "f")."""
    if field == "f":
        return tangents.dforce[:, :n].reshape(tangents.k, -1).T
    return np.concatenate([tangents.dpos[:, :n].reshape(tangents.k, -1),
                           tangents.dvel[:, :n].reshape(tangents.k, -1)], axis=1).T


@pytest.mark.parametrize("k", [3, 12])
def test_qr_step_equals_numpy_qr_also_for_nearly_dependent_vectors(k):
    """One step ending with a QR equals numpy's (Householder) QR of the vectors advanced one step
    without it, R with a positive diagonal: ln R_qq, Q, and the stored-force perturbation
    transformed by the same R^-1.  A well-conditioned set takes the Cholesky QR of the Gram
    matrix; a set with a nearly dependent vector and a zero one takes the Gram-Schmidt fallback
    (the dependent column to the accuracy its conditioning allows, the zero vector -inf and
    kept at zero; the columns after the dependent one inherit its error through their
    projections, so they are checked to 1e-8).  k = 12 exercises the kernel with the number of
    vectors known at run time."""
    model, state = _single_pile_state()
    n = state.n_mobile
    good = random_tangent_set(state, np.random.default_rng(4), k)
    bad = good.copy()
    bad.dpos[1] = good.dpos[0] + 1e-7 * good.dpos[1]
    bad.dvel[1] = good.dvel[0] + 1e-7 * good.dvel[1]
    bad.dpos[k - 1] = 0.0
    bad.dvel[k - 1] = 0.0
    for ts, fallback in ((good, False), (bad, True)):
        plain, with_qr = ts.copy(), ts.copy()
        advance_k(state.copy(), model, 1, 0.0, plain, qr_every=10**9)
        rec = advance_k(state.copy(), model, 1, 0.0, with_qr, qr_every=1)
        v = _columns(plain, n)
        q, r = np.linalg.qr(v)
        signs = np.where(np.diag(r) < 0, -1.0, 1.0)
        q, r = q * signs, r * signs[:, None]
        got_q = _columns(with_qr, n)
        ln_r = rec.local[0] * model.dt
        live = slice(0, k - 1) if fallback else slice(0, k)
        tight = slice(0, 1) if fallback else slice(0, k)
        np.testing.assert_allclose(ln_r[tight], np.log(np.diag(r)[tight]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_q[:, tight], q[:, tight], rtol=0, atol=1e-12)
        gram = got_q[:, live].T @ got_q[:, live]
        np.testing.assert_allclose(gram, np.eye(gram.shape[0]), rtol=0, atol=1e-12)
        if fallback:
            assert abs(ln_r[1] - math.log(r[1, 1])) <= 1e-6
            np.testing.assert_allclose(got_q[:, 1], q[:, 1], rtol=0, atol=1e-6)
            rest = slice(2, k - 1)
            np.testing.assert_allclose(ln_r[rest], np.log(np.diag(r)[rest]), rtol=0, atol=1e-8)
            np.testing.assert_allclose(got_q[:, rest], q[:, rest], rtol=0, atol=1e-8)
            assert ln_r[k - 1] == -math.inf
            assert not np.any(with_qr.dpos[k - 1]) and not np.any(with_qr.dvel[k - 1])
        else:
            np.testing.assert_allclose(_columns(with_qr, n, "f"),
                                       _columns(plain, n, "f") @ np.linalg.inv(r),
                                       rtol=0, atol=1e-10 * np.abs(_columns(plain, n, "f")).max())


@pytest.mark.parametrize("k", [1, 2, 5, 9])
def test_vector_0_is_the_one_vector_engine_bit_for_bit(k):
    """With QR every step, vector 0 of the k-vector kernel is the one-vector engine's tangent bit
    for bit: the same tangent-force arithmetic (pair_force_jvp's, lane by lane), the same
    renormalisation (R_00 = the norm run_steps divides by), so lambda, PR, lambda_all and
    lambda_SI are equal, and lambda_1 = ln R_00 / dt is the full-norm growth lambda_all up to the
    rounding of the renormalised norm.  k = 5 and 9 have padded lanes and k = 9 the kernel with
    the number of vectors known at run time only."""
    model, state = _single_pile_state()
    tangents = random_tangent_set(state, np.random.default_rng(9), k)
    one = zero_tangent(state)
    one.dpos[:], one.dvel[:] = tangents.dpos[0], tangents.dvel[0]
    s1, s2 = state.copy(), state.copy()
    ref = advance(s1, model, 400, 0.0, one)
    rec = advance_k(s2, model, 400, 0.0, tangents)
    for name in ("lam", "pr", "lam_all", "lam_si", "speed", "contacts"):
        assert np.array_equal(getattr(rec, name), getattr(ref, name), equal_nan=True), name
    for a, b in ((tangents.dpos[0], one.dpos), (tangents.dvel[0], one.dvel),
                 (tangents.dforce[0], one.dforce)):
        assert np.array_equal(a, b)
    np.testing.assert_allclose(rec.local[:, 0], rec.lam_all, rtol=0, atol=1e-10)


def test_near_list_changes_no_bit_of_the_spectrum(flowing):
    """advance_k's pair loop over the near list (kernels/spectrum.py): any reach, from the whole
    Verlet list (1 skin) to almost only the contacts, gives bitwise the same vectors, local
    exponents and records on the turning Table 1 drum, QR every 5 steps."""
    s0, model = flowing.state, flowing.model
    base = random_tangent_set(s0, np.random.default_rng(11), 3)
    runs = []
    for reach in (1.0, 0.05, 0.002):
        s, t = s0.copy(), base.copy()
        rec = advance_k(s, model, 1500, s.omega, t, qr_every=5, near_reach=reach)
        runs.append([s.pos, s.vel, s.force, s.ncontact, s.pairs[: s.npairs], t.dpos, t.dvel,
                     t.dforce, rec.local, rec.lam, rec.speed, rec.contacts, rec.rattlers,
                     np.array([s.n_rebuilds])])
    for other in runs[1:]:
        for a, b in zip(other, runs[0]):
            assert_ieee_equal(a, b)
