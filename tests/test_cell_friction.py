"""Static friction and rotation on every ring geometry: the spring/rotation loop
(kernels/frictional.py :func:`run_steps_frictional`) moving a couette cell's two rings.

The small cell of tests/test_cell_sim.py (about 90 mobile disks, rings of 16 and 44 wall disks,
inner ring at 0.5 rad/s, phi = 0.80, no gravity), compressed on the Eq. (1) loop and sheared with
the spring law and rotating disks.  Checked, reduced units:

* Newton's third law for torques, per step: the rings' torques T_0 + T_1 (the contact forces at
  their points of application: (r_k - c) x F_k + T_k over the wall disks) cancel the mobile
  disks' orbital torque tau = sum_i (r_i - c) x F_i plus their spin torques S = sum_i T_i, to
  rounding (for every pair the lever arms R_i - delta/2 + R_j - delta/2 add up to r), and the
  velocity-Verlet step changes the mobile disks' orbital plus spin angular momentum
  L = sum_i m_i (r_i - c) x v_i + I_i omega_i by exactly dt/2 ((tau + S)(n) + (tau + S)(n + 1)).
  The spin torques are small (~1e-4 |T_0|) but 1e5 times the balance's tolerance: it fails
  without them;
* the tangent map of the spring/rotation loop in the cell (both rings placed every step) is
  the central difference of the 10-step map, to 1e-6 of its norm;
* the drum's one ring through the same loop: T_0 + tau + S = 0 per step (gravity is applied in
  the kicks, not in the contact forces), T_ring1 NaN;
* the shear protocol of a spring + rotation cell runs end to end into an ensemble file with
  finite torques of opposite signs.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from conftest import prepared_with_tangent
from granchaos import Config, Simulation
from granchaos.config import GeometryParams, ModelParams
from granchaos.rings import advance_schedule
from granchaos.stepping import inverse_inertia

CELL = dict(kind="couette", r_inner=0.03, r_outer=0.084, d_wall=0.012, phi=0.80,
            inner_omega=0.5, compress_overlap=0.06, shear_lead_in=0.5, shear_duration=0.5)
SPRING_ROT = dict(friction="spring", rotation=True)


def frictional_cell_config(**model) -> Config:
    return Config(geometry=GeometryParams(**CELL), model=ModelParams(**{**SPRING_ROT, **model}))


@pytest.fixture(scope="module")
def sheared():
    """The spring + rotation cell from seed 1, compressed and sheared for 0.3 s (tangent on)."""
    return prepared_with_tangent(frictional_cell_config(), 1, duration=0.3)


def torques(state):
    """(tau, S): the mobile disks' orbital torque sum_i (r_i - c) x F_i and spin torque
    sum_i T_i about the centre [m_s g d_s] (contact forces and torques of the last step)."""
    n = state.n_mobile
    r = state.pos[:n] - state.center
    f = state.force[:n]
    return float(np.sum(r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0])), float(np.sum(state.torque[:n]))


def angular_momentum(state):
    """L = sum_i m_i (r_i - c) x v_i + I_i omega_i over the mobile disks [m_s d_s sqrt(g d_s)]."""
    n = state.n_mobile
    r = state.pos[:n] - state.center
    v = state.vel[:n]
    orbital = np.sum((r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) / state.inv_mass[:n])
    return float(orbital + np.sum(state.spin[:n] / inverse_inertia(state)[:n]))


def test_ring_torques_close_the_angular_momentum_balance_per_step(sheared):
    sim = copy.deepcopy(sheared)
    state, dt = sim.state, sim.model.dt
    advance_schedule(state, sim.model, sim.cell, 1)
    totals, ells, spins, rings = [sum(torques(state))], [angular_momentum(state)], [], []
    for _ in range(30):
        rec = advance_schedule(state, sim.model, sim.cell, 1)
        tau, spin = torques(state)
        rings.append(rec.torque_0[0] + rec.torque_1[0])
        spins.append(spin)
        totals.append(tau + spin)
        ells.append(angular_momentum(state))
        assert rings[-1] + tau + spin == pytest.approx(0.0, abs=1e-11 * abs(rec.torque_0[0]))
    # without the spin torques the balance would miss by |S| (~1e-4 |T_0| here), 1e5 times
    # its tolerance
    assert np.min(np.abs(spins)) > 1e-6 * abs(rec.torque_0[0])
    totals, ells = np.array(totals), np.array(ells)
    np.testing.assert_allclose(np.diff(ells), 0.5 * dt * (totals[:-1] + totals[1:]),
                               rtol=0, atol=1e-9 * np.abs(ells).max())


def _flat(state, n):
    return np.concatenate([state.pos[:n].ravel(), state.vel[:n].ravel(),
                           state.force[:n].ravel(), state.spin[:n], state.torque[:n],
                           state.history[: state.npairs].ravel()])


def test_tangent_in_a_cell_matches_central_differences(sheared):
    """The 10-step map of the spring + rotation cell (rings on their schedules) along the
    fixture's tangent vector (renormalisation off): JVP = central difference, to 1e-6.  The
    difference's error is rounding (it scales as 1/eps: 5e-6 at eps = 1e-7, the contact
    forces being ~1e3 in reduced units) down to eps = 1e-5, where it is 1e-7."""
    sim = copy.deepcopy(sheared)
    state, tan, model, n = sim.state, sim.tangent, sim.model, sim.state.n_mobile
    eps = 1e-5
    outs = []
    for h in (eps, -eps):
        s = state.copy()
        s.pos[:n] += h * tan.dpos[:n]
        s.vel[:n] += h * tan.dvel[:n]
        s.force[:n] += h * tan.dforce[:n]
        s.spin[:n] += h * tan.dspin[:n]
        s.torque[:n] += h * tan.dtorque[:n]
        s.history += h * tan.dhistory
        advance_schedule(s, model, sim.cell, 10)
        outs.append(s)
    s0, t0 = state.copy(), tan.copy()
    advance_schedule(s0, model, sim.cell, 10, t0, renormalize=False)
    assert all(np.array_equal(o.pairs[: o.npairs], s0.pairs[: s0.npairs]) for o in outs)
    fd = (_flat(outs[0], n) - _flat(outs[1], n)) / (2 * eps)
    jvp = np.concatenate([t0.dpos[:n].ravel(), t0.dvel[:n].ravel(), t0.dforce[:n].ravel(),
                          t0.dspin[:n], t0.dtorque[:n], t0.dhistory[: s0.npairs].ravel()])
    assert np.linalg.norm(fd - jvp) <= 1e-6 * np.linalg.norm(jvp)


def test_frictional_drum_wall_torque_balances_the_mobile_torques():
    cfg = Config(model=ModelParams(n_mobile=12, n_wall=24, period=36.0, **SPRING_ROT))
    sim = Simulation.from_seed(cfg, 0)
    sim.settle()
    sim.run(steps=200, rotating=True)
    for _ in range(5):
        rec = sim.run(steps=1, rotating=True)
        tau, spin = torques(sim.state)
        t0 = sim.model.units.to_reduced(rec.T_ring0[0], "torque")
        assert abs(t0) > 0 and np.isnan(rec.T_ring1[0])
        assert t0 + tau + spin == pytest.approx(0.0, abs=1e-11 * abs(t0))


def test_shear_protocol_of_a_frictional_cell(tmp_path):
    from granchaos.ensemble import run_ensemble
    from granchaos.ensemble_file import read_ensemble

    path = tmp_path / "shear.h5"
    run_ensemble("shear", frictional_cell_config(), 5, 1, path, scheduler="serial",
                 progress=False, bin_s=0.05)
    rec = read_ensemble(path).records["shear"]
    assert np.isfinite(rec.lambda_mean).all()
    assert np.isfinite(rec.blocks["T_ring0"]).all() and np.isfinite(rec.blocks["T_ring1"]).all()
    assert np.mean(rec.extra["T_ring0"]["mean"]) < 0 < np.mean(rec.extra["T_ring1"]["mean"])
