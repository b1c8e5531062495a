"""A couette cell as a Simulation, the torques on its rings, and the shear protocol (issue 22).

A small cell (about 90 mobile disks between rings of 16 and 44 wall disks of d_w = d_s, inner
ring turning at 0.5 rad/s, outer ring fixed, phi = 0.80, jammed, so every ring is in contact)
is filled, compressed (:meth:`Simulation.settle` = :func:`granchaos.rings.compress`) and sheared.
Checked here:

* the kernel's ring torques T_g = sum_{k in g} (r_k - c) x F_k (kernels/integrate.py
  :func:`ring_torques`) equal a plain-Python sum over the pair forces of Eq. (1), evaluated
  from the state at the force evaluation, to 1e-12 relative;
* Newton's third law, per step: T_0 + T_1 + tau_mob = D exactly (to rounding), tau_mob =
  sum_i (r_i - c) x F_i over the mobile disks and D = sum_pairs (r_i - r_j) x F_ij the couple of
  the tangential contact forces; and the velocity-Verlet step changes the mobile disks' angular
  momentum L = sum_i m_i (r_i - c) x v_i by exactly dt/2 (tau_mob(n) + tau_mob(n + 1));
* steady shear: the time average of T_0 + T_1 equals that of D (tau_mob averages to the change
  of L over the record, ~0), within 3 block-averaging errors.  Eq. (1) has no disk rotation, so
  D, the torque the tangential forces would put into the disks' spins, is not zero: the rings'
  torques alone do not balance (here their sum is ~10 % of T_0; the test asserts that too);
* the Simulation of a cell: the preparation reaches phi, the rings follow their schedules;
  the shear protocol runs end to end into an ensemble file that reads back with the torques;
* k tangent vectors in a cell (the spectrum loop moving every ring): the trajectory and vector
  0's lambda bitwise those of the one-vector loop, the k vectors orthonormal after a QR step,
  vector 0's local exponent its growth rate over all mobile disks;
* two trajectories (finite perturbations) in a cell agree with the tangent at small eps;
* one-line errors for what a cell cannot do (the spring/rotation model: tests/test_cell_friction.py).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import prepared_with_tangent
from granchaos import Config, Simulation
from granchaos.config import GeometryParams, LyapunovParams, ModelParams, ProtocolParams
from granchaos.errors import ConfigError, SimulationError
from granchaos.protocols import get_protocol, run_protocol

CELL = dict(kind="couette", r_inner=0.03, r_outer=0.084, d_wall=0.012, phi=0.80,
            inner_omega=0.5, compress_overlap=0.06, shear_lead_in=2.0, shear_duration=2.0)


def cell_config(**geometry) -> Config:
    return Config(geometry=GeometryParams(**{**CELL, **geometry}))


@pytest.fixture(scope="module")
def sheared():
    """The cell prepared from seed 1 and sheared for 3 s (tangent on)."""
    return prepared_with_tangent(cell_config(), 1, duration=3.0)


def pair_terms(state, vel):
    """Plain-Python Eq. (1) over every touching pair (i, j), the forces F_ij on i from positions
    state.pos and velocities `vel` (reduced units, as kernels/contact.py :func:`pair_frame`):
    returns (F (M, 2) the total force on every disk, D = sum (r_i - r_j) x F_ij, T (2,) the
    torques about the centre on the wall disks of ring 0 and ring 1)."""
    kn, gn, gt, mu = Simulation(cell_config(), state).model.contact_params
    pos, diam, wall = state.pos, state.diam, state.is_wall.astype(bool)
    m = pos.shape[0]
    force = np.zeros((m, 2))
    couple = 0.0
    torque = np.zeros(2)
    c = state.center
    for i in range(m):
        for j in range(i + 1, m):
            if wall[i] and wall[j]:
                continue
            r = pos[i] - pos[j]
            dist = np.hypot(*r)
            delta = dist - 0.5 * (diam[i] + diam[j])
            if delta > 0:
                continue
            n = r / dist
            v = vel[i] - vel[j]
            vn = v @ n
            vt = -v[0] * n[1] + v[1] * n[0]
            fn = -kn * delta - gn * vn
            ft = -gt * vt
            if abs(ft) > mu * abs(fn):
                ft = -mu * abs(fn) * np.sign(vt)
            f = np.array([fn * n[0] - ft * n[1], fn * n[1] + ft * n[0]])
            force[i] += f
            force[j] -= f
            couple += r[0] * f[1] - r[1] * f[0]
            for k, fk in ((i, f), (j, -f)):
                if wall[k]:
                    g = state.wall_group[k - state.n_mobile]
                    torque[g] += (pos[k, 0] - c[0]) * fk[1] - (pos[k, 1] - c[1]) * fk[0]
    return force, couple, torque


def force_velocities(state, dt):
    """The velocities the last step's forces were evaluated with: the mobile disks' half-step
    velocities v - (dt/2) F/m (gravity 0), the walls' own."""
    vel = state.vel.copy()
    n = state.n_mobile
    vel[:n] -= 0.5 * dt * state.inv_mass[:n, None] * state.force[:n]
    return vel


def mobile_torque(state):
    """tau_mob = sum_i (r_i - c) x F_i over the mobile disks [m_s g d_s]."""
    n = state.n_mobile
    r = state.pos[:n] - state.center
    f = state.force[:n]
    return float(np.sum(r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0]))


def angular_momentum(state):
    """L = sum_i m_i (r_i - c) x v_i over the mobile disks [m_s d_s sqrt(g d_s)]."""
    n = state.n_mobile
    r = state.pos[:n] - state.center
    v = state.vel[:n]
    return float(np.sum((r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) / state.inv_mass[:n]))


def one_step(sim):
    """One step of the cell on its schedules, state only (forces in state.force)."""
    from granchaos.rings import advance_schedule

    return advance_schedule(sim.state, sim.model, sim.cell, 1)


def test_preparation_reaches_phi_and_rings_follow_schedules(sheared):
    state = sheared.state
    cell = sheared.cell
    assert cell.packing_fraction(state.diam[:state.n_mobile]) == pytest.approx(0.80, abs=1e-12)
    omega = sheared.model.units.to_reduced(0.5, "angular_velocity")
    t = state.step * sheared.model.dt
    assert state.ring_omega == pytest.approx([omega, 0.0], abs=0)
    assert state.ring_segment_theta[0] + omega * sheared.model.dt * state.segment_step == \
        pytest.approx(omega * t, rel=1e-12)


def test_torque_reduction_equals_python_pair_sum(sheared):
    sim = Simulation(sheared.config, sheared.state.copy())
    rec = one_step(sim)
    _, _, torque = pair_terms(sim.state, force_velocities(sim.state, sim.model.dt))
    assert abs(torque[0]) > 1e-3 and abs(torque[1]) > 1e-3  # both rings in contact
    np.testing.assert_allclose([rec.torque_0[0], rec.torque_1[0]], torque, rtol=1e-12)
    # in SI through the recording: N m = m_s g d_s * (m_s g d_s in J)
    scale = sim.model.units.scale("torque")
    assert scale == pytest.approx(sim.model.units.scale("force") * sim.model.units.length)


def test_newton_third_law_and_angular_momentum_per_step(sheared):
    sim = Simulation(sheared.config, sheared.state.copy())
    dt = sim.model.dt
    one_step(sim)
    tau = [mobile_torque(sim.state)]
    ell = [angular_momentum(sim.state)]
    for _ in range(20):
        rec = one_step(sim)
        force, couple, _ = pair_terms(sim.state, force_velocities(sim.state, dt))
        np.testing.assert_allclose(force[:sim.state.n_mobile], sim.state.force[:sim.state.n_mobile],
                                   rtol=0, atol=1e-10)
        tau.append(mobile_torque(sim.state))
        ell.append(angular_momentum(sim.state))
        total = rec.torque_0[0] + rec.torque_1[0] + tau[-1]
        assert total == pytest.approx(couple, abs=1e-11 * abs(rec.torque_0[0]))
    tau, ell = np.array(tau), np.array(ell)
    np.testing.assert_allclose(np.diff(ell), 0.5 * dt * (tau[:-1] + tau[1:]),
                               rtol=0, atol=1e-9 * np.abs(ell).max())


def test_steady_shear_torques_balance_with_the_tangential_couple(sheared):
    """Sampled every 20 steps over 4000 steps: <T_0 + T_1> = <D> within 3 block errors
    (10 blocks), and the sum itself is not zero (Eq. (1) disks do not spin)."""
    sim = Simulation(sheared.config, sheared.state.copy())
    dt = sim.model.dt
    sums, couples = [], []
    for _ in range(200):
        from granchaos.rings import advance_schedule

        advance_schedule(sim.state, sim.model, sim.cell, 19)
        rec = one_step(sim)
        _, couple, _ = pair_terms(sim.state, force_velocities(sim.state, dt))
        sums.append(rec.torque_0[0] + rec.torque_1[0])
        couples.append(couple)
    diff = (np.array(sums) - np.array(couples)).reshape(10, 20).mean(axis=1)
    err = diff.std(ddof=1) / np.sqrt(len(diff))
    assert abs(diff.mean()) < 3 * err + 1e-12
    blocks = np.array(sums).reshape(10, 20).mean(axis=1)
    assert abs(blocks.mean()) > 5 * blocks.std(ddof=1) / np.sqrt(len(blocks))


def test_recording_carries_torques_in_si(sheared):
    sim = Simulation(sheared.config, sheared.state.copy())
    rec = sim.run(steps=200)
    assert rec.T_ring0.shape == (200,) and np.all(np.isfinite(rec.T_ring1))
    assert np.mean(rec.T_ring0) < 0 < np.mean(rec.T_ring1)  # the inner ring drives (omega > 0)


def test_shear_protocol_end_to_end(tmp_path):
    from granchaos.ensemble import run_ensemble
    from granchaos.ensemble_file import read_ensemble

    cfg = cell_config(shear_lead_in=0.5, shear_duration=0.5)
    out = run_protocol("shear", cfg, 3)
    rec = out.records["shear"]
    assert rec.t[-1] == pytest.approx(0.5)
    assert np.all(np.isfinite(rec.lam)) and np.all(np.isfinite(rec.T_ring0))
    assert "prepared" in out.snapshots
    path = tmp_path / "shear.h5"
    run_ensemble("shear", cfg, 5, 2, path, scheduler="serial", progress=False, bin_s=0.05)
    ens = read_ensemble(path)
    assert ens.kind == "shear" and list(ens.records) == ["shear"]
    rec = ens.records["shear"]
    assert rec.n_runs == 2 and rec.sampling != "step" and np.isfinite(rec.lambda_mean).all()
    for name in ("T_ring0", "T_ring1"):
        assert np.isfinite(rec.extra[name]["mean"]).all()
        assert np.isfinite(rec.blocks[name]).all() and rec.blocks[name].shape[0] == 2
    assert np.mean(rec.extra["T_ring0"]["mean"]) < 0 < np.mean(rec.extra["T_ring1"]["mean"])


def test_k_vectors_in_a_cell_match_the_one_vector_loop(sheared):
    """The k-vector loop (kernels/spectrum.py run_steps_k) on a cell's two rings: with QR every
    step vector 0 is only normalised, so the state and lambda must be bitwise those of the
    one-vector loop from the same state and vector; the set stays orthonormal (to 1e-10 in the
    reduced metric) and vector 0's local exponent ln R_00 / dt is lambda_all."""
    import copy

    from granchaos.lyapunov import random_tangent_set

    one = copy.deepcopy(sheared)
    many = copy.deepcopy(sheared)
    many.config = many.config.replace(lyapunov=LyapunovParams(vectors=3, qr_every=1))
    many.tangents = random_tangent_set(many.state, np.random.default_rng(4), 3)
    for a, b in zip((many.tangents.dpos, many.tangents.dvel, many.tangents.dforce),
                    (one.tangent.dpos, one.tangent.dvel, one.tangent.dforce)):
        a[0] = b
    many.tangent = None
    r1 = one._advance(400, 0.0, 0.25)
    rk = many._advance(400, 0.0, 0.25)
    assert np.array_equal(one.state.pos, many.state.pos)
    assert np.array_equal(one.state.vel, many.state.vel)
    assert np.array_equal(r1.lam, rk.lam) and np.array_equal(r1.speed, rk.speed)
    n = many.state.n_mobile
    u = np.concatenate([many.tangents.dpos[:, :n].reshape(3, -1),
                        many.tangents.dvel[:, :n].reshape(3, -1)], axis=1)
    assert np.allclose(u @ u.T, np.eye(3), atol=1e-10)
    # vector 0's local exponent ln R_00 / dt is the growth of its whole norm (lambda_all)
    assert np.allclose(rk.local[:, 0], rk.lam_all, rtol=1e-9, atol=1e-9)


def test_finite_perturbation_in_a_cell(sheared):
    """Two trajectories in a cell (granchaos.finite_lyapunov): the copies turn their rings on the
    cell's schedules, so at eps = 1e-8 the separation grows as the tangent vector does (per
    interval of 10 steps the median difference is below 1e-4 of the typical |lambda|, as on the
    drum) and the reference stays bitwise a plain run of the cell in the same calls (a cell's
    call starts its ring segments at the schedule's exact angle, so call boundaries move its
    walls by rounding, rings.advance_schedule)."""
    import copy

    from granchaos.finite_lyapunov import finite_perturbation

    sim, plain = copy.deepcopy(sheared), copy.deepcopy(sheared)
    (rec,) = finite_perturbation(sim, 2000, [1e-8], 10)
    for _ in range(200):
        plain.run(steps=10)
    assert np.array_equal(sim.state.pos, plain.state.pos)
    assert np.array_equal(sim.tangent.dpos, plain.tangent.dpos)
    diff = np.abs(rec.lam_eps[0] - rec.lam_tangent_all)
    assert np.median(diff) <= 1e-4 * np.median(np.abs(rec.lam_tangent_all))


def test_one_line_errors():
    msgs = []
    for kw in (dict(model=ModelParams(friction="spring"),
                    lyapunov=LyapunovParams(vectors=2)),  # the spectrum is Eq. (1)'s
               dict(protocol=ProtocolParams(start="drop_rotating"))):
        with pytest.raises(ConfigError) as e:
            Config(geometry=GeometryParams(**CELL), **kw)
        msgs.append(str(e.value))
    for geo in (dict(compress_stages=0), dict(compress_overlap=-1.0), dict(shear_duration=0.0),
                dict(r_outer=0.02), dict(phi=0.95), dict(shear_lead_in=float("nan"))):
        with pytest.raises(ConfigError) as e:
            cell_config(**geo)
        msgs.append(str(e.value))
    with pytest.raises(ConfigError) as e:  # the shear protocol on the drum
        get_protocol("shear").record_seconds(Config())
    msgs.append(str(e.value))
    sim = Simulation.from_seed(cell_config(), 2)
    with pytest.raises(SimulationError) as e:
        sim.run(steps=1, rotating=False)
    msgs.append(str(e.value))
    assert all("\n" not in m and m for m in msgs)


def test_drum_records_its_wall_torque():
    """The drum's one ring: T_ring0 finite, T_ring1 NaN (no second ring)."""
    cfg = Config(model=ModelParams(n_mobile=12, n_wall=24, period=36.0))
    sim = Simulation.from_seed(cfg, 0)
    rec = sim.run(steps=50, rotating=True)
    assert np.all(np.isfinite(rec.T_ring0)) and np.all(np.isnan(rec.T_ring1))
