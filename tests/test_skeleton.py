"""The one-vector run loop as the home of every tangent model: the spectrum with K = 1 runs on
kernels/integrate.py :func:`run_steps` (near list, packed records, SIMD passes) and must be, bit
for bit, what the K-vector loop (kernels/spectrum.py :func:`run_steps_k`) computes with K = 1.

Reduced units throughout.
"""
from __future__ import annotations

import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.stepping import (SpectrumStepRecord, advance, advance_k, packed_params,
                                run_k_vectors, si_metric)
from granchaos.lyapunov import random_tangent_set

RECORD_FIELDS = ("speed", "contacts", "lam", "rattlers", "max_overlap", "pr", "lam_all",
                 "lam_si", "local")


def _turning_drum(seed=3):
    """A drum of 40 disks (30 wall disks) fallen to its bottom, then turned at the Table 1
    period for 2000 steps: contacts, rattlers, moving walls and list rebuilds."""
    cfg = Config.from_dict({"model": {"n_mobile": 40, "n_wall": 30}})
    sim = Simulation.from_seed(cfg, seed)
    advance(sim.state, sim.model, 3000, 0.0, overlap_limit=0.5)
    advance(sim.state, sim.model, 2000, sim.model.omega, overlap_limit=0.5)
    return sim.model, sim.state


def _advance_k_reference(state, model, nsteps, omega, tangents, qr_every):
    """advance_k as it was before K = 1 moved to the one-vector loop: run_steps_k on the
    (M, 2, L) layout, for any K (here K = 1); state and tangents updated in place."""
    assert omega == state.omega  # no new segment: the test's calls continue the turning drum
    k = tangents.k
    out = SpectrumStepRecord.empty(nsteps, local=np.empty((nsteps, k)))
    status, done, _, _, rebuilds = run_k_vectors(state, packed_params(model), nsteps, tangents,
                                                 qr_every, out, si_metric(model))
    assert status == 0 and done == nsteps
    state.n_rebuilds += rebuilds
    state.segment_step += done
    state.step += done
    state.theta = state.segment_theta + state.omega * model.dt * state.segment_step
    return out


@pytest.fixture(scope="module")
def turning():
    return _turning_drum()


def _assert_ieee_equal(a, b, what):
    """Equal as IEEE numbers (NaN equal to NaN, whatever its sign or payload)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), what


@pytest.mark.parametrize("qr_every", [1, 7])
def test_k1_spectrum_on_one_vector_loop_equals_k_vector_loop_bit_for_bit(turning, qr_every):
    """advance_k with one vector (now the one-vector loop, renormalising every qr_every steps)
    against the K-vector loop with K = 1, over two calls on a turning drum (so qr_phase carries
    across a call boundary with qr_every = 7): every record (V, contacts, lambda, rattlers,
    overlap, PR, lambda_all, lambda_SI, the local exponents ln R_00 / (qr_every dt) and their NaNs
    on the other steps), the vector (dr, dv, dF), qr_phase and the whole state are equal as IEEE
    numbers; the loops share the pair-force arithmetic, the renormalisation 1/sqrt(G_00) and
    every sum's order, and the near list changes no result."""
    model, state0 = turning
    base = random_tangent_set(state0, np.random.default_rng(5), 1)
    new_s, new_t = state0.copy(), base.copy()
    old_s, old_t = state0.copy(), base.copy()
    for nsteps in (300, 257):
        new = advance_k(new_s, model, nsteps, new_s.omega, new_t, qr_every=qr_every)
        old = _advance_k_reference(old_s, model, nsteps, old_s.omega, old_t, qr_every)
        for f in RECORD_FIELDS:
            _assert_ieee_equal(getattr(new, f), getattr(old, f), f)
        assert new_t.qr_phase == old_t.qr_phase
        for f in ("dpos", "dvel", "dforce"):
            _assert_ieee_equal(getattr(new_t, f), getattr(old_t, f), f)
        for f in ("pos", "vel", "force", "ncontact", "step", "n_rebuilds", "theta"):
            _assert_ieee_equal(getattr(new_s, f), getattr(old_s, f), f)
        _assert_ieee_equal(new_s.pairs[: new_s.npairs], old_s.pairs[: old_s.npairs], "pairs")
    assert old_s.n_rebuilds > state0.n_rebuilds  # the calls crossed list rebuilds
    local = new.local[:, 0]
    qr_steps = np.isfinite(local)
    assert qr_steps.sum() in (nsteps // qr_every, nsteps // qr_every + 1)
    assert np.all(np.isnan(local[~qr_steps]))


@pytest.mark.parametrize("rotation", [False, True])
def test_spring_near_list_changes_no_bit(rotation):
    """The spring loops over the near list (kernels/frictional_lanes.py select_near_indices):
    from the whole Verlet list (reach 1 skin) to almost only the contacts (0.002 skins), the
    state, the contact history, the tangent (with its dxi) and every record are equal as IEEE
    numbers over 1500 steps of a drum falling from its fill and then turning (rebuilds, contacts
    opening and closing, xi erased and restarted)."""
    from granchaos.stepping import zero_tangent

    cfg = Config.from_dict({"model": {"n_mobile": 40, "n_wall": 30, "friction": "spring",
                                      "rotation": rotation}})
    sim = Simulation.from_seed(cfg, 4)
    base_t = zero_tangent(sim.state)
    rng = np.random.default_rng(6)
    n = sim.state.n_mobile
    base_t.dpos[:n] = rng.standard_normal((n, 2))
    base_t.dvel[:n] = rng.standard_normal((n, 2))
    runs = []
    for reach in (1.0, 0.05, 0.002):
        s, t = sim.state.copy(), base_t.copy()
        recs = [advance(s, sim.model, 700, 0.0, t, overlap_limit=0.5, near_reach=reach),
                advance(s, sim.model, 800, sim.model.omega, t, overlap_limit=0.5,
                        near_reach=reach)]
        runs.append([s.pos, s.vel, s.force, s.spin, s.torque, s.history[: s.npairs],
                     s.pairs[: s.npairs], s.ncontact, t.dpos, t.dvel, t.dforce, t.dspin,
                     t.dtorque, t.dhistory[: s.npairs], np.array([s.n_rebuilds])]
                    + [getattr(r, f) for r in recs for f in ("speed", "contacts", "lam",
                                                             "rattlers", "max_overlap")])
    assert runs[0][-1].size and np.any(runs[0][5] != 0.0)  # history is carried
    for other in runs[1:]:
        for k, (a, b) in enumerate(zip(other, runs[0])):
            _assert_ieee_equal(a, b, k)


@pytest.mark.parametrize("rotation", [False, True])
def test_spring_stop_returns_the_renormalised_tangent(rotation):
    """The spring run loop renormalises the disks' tangent rows lazily (in the next step's first
    pass, or before it returns): a call stopped by the overlap limit after its step k returns
    state and tangent equal as IEEE numbers to a call of k + 1 steps that ends normally, and the
    returned vector has unit norm |du|^2 = sum |dr|^2 + |dv|^2 (+ (d/2)^2 domega^2) over the
    mobile disks."""
    from granchaos.errors import SimulationError
    from granchaos.stepping import zero_tangent

    cfg = Config.from_dict({"model": {"n_mobile": 40, "n_wall": 30, "friction": "spring",
                                      "rotation": rotation}})
    sim = Simulation.from_seed(cfg, 4)
    advance(sim.state, sim.model, 400, 0.0, overlap_limit=0.5)  # falling: overlaps grow
    t0 = zero_tangent(sim.state)
    rng = np.random.default_rng(2)
    n = sim.state.n_mobile
    t0.dpos[:n] = rng.standard_normal((n, 2))
    t0.dvel[:n] = rng.standard_normal((n, 2))
    stopped, ts = sim.state.copy(), t0.copy()
    limit = 1e-3
    with pytest.raises(SimulationError):
        advance(stopped, sim.model, 300, 0.0, ts, overlap_limit=limit)
    k = stopped.step - sim.state.step  # steps done before the stopping step
    assert 0 < k < 299
    ended, te = sim.state.copy(), t0.copy()
    advance(ended, sim.model, k + 1, 0.0, te, overlap_limit=0.5)
    for name in ("pos", "vel", "force", "spin", "torque"):
        _assert_ieee_equal(getattr(stopped, name), getattr(ended, name), name)
    _assert_ieee_equal(stopped.history[: stopped.npairs], ended.history[: ended.npairs], "xi")
    for name in ("dpos", "dvel", "dforce", "dspin", "dtorque"):
        _assert_ieee_equal(getattr(ts, name), getattr(te, name), name)
    _assert_ieee_equal(ts.dhistory[: stopped.npairs], te.dhistory[: ended.npairs], "dxi")
    sq = np.sum(ts.dpos[:n] ** 2) + np.sum(ts.dvel[:n] ** 2)
    if rotation:
        sq += np.sum((0.5 * stopped.diam[:n] * ts.dspin[:n]) ** 2)
    assert abs(sq - 1.0) < 1e-12
