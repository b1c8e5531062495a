"""The engine around the contact law (Issue 2): trajectories against LAMMPS, the Verlet list, the
drum geometry, the settled pile, reproducibility, blow-up reports and state files.

Reduced units unless a name says SI.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from conftest import (D_L, D_S, brute_force_pairs, contact_pairs, free_model, needs_lmp,
                      overlaps, random_dense)
from granchaos import Config, Simulation, SimulationError
from granchaos.config import ModelParams, SettleParams, circumradius
from granchaos.stepping import advance, new_state, refresh_forces
from granchaos.formats.run_file import load_state, save_state
from granchaos.kernels import integrate as _k
from granchaos.kernels.contact import contact_distance_arrays
from granchaos.kernels.neighbors import build_pairs, select_near_pairs
from granchaos.lyapunov import random_perturbation
from ieee import assert_ieee_equal


def small_config(**settle) -> Config:
    """60 disks in the Table 1 drum: fills and settles in ~2 s of simulated time."""
    return Config(model=ModelParams(n_mobile=60),
                  settle=SettleParams(**{"speed": 2e-3, "hold": 0.1, **settle}))


# ---------------------------------------------------------------------------------------------
# against LAMMPS: 1000 steps of a turning drum, and a head-on collision at the paper's dt
# ---------------------------------------------------------------------------------------------


def _masses(state):
    return np.where(state.is_wall == 1, state.diam**2, 1.0 / np.maximum(state.inv_mass, 1e-300))


def _start_rotation(sim, omega):
    """Give the walls their rigid-rotation velocities and recompute the stored forces from
    (r, v): the state LAMMPS starts from (it evaluates F(r_0, v_0) in its setup)."""
    s = sim.state
    _k.place_walls(s.pos, s.vel, s.n_mobile, s.wall_radius, s.wall_phase, s.center, s.theta, omega)
    refresh_forces(s, sim.model)
    return s


@pytest.mark.lammps
@needs_lmp
@pytest.mark.parametrize("case", ["settled", "flowing"])
def test_trajectory_matches_lammps(case, settled, flowing):
    """1000 steps with the drum turning: the settled pile at the Table 1 rate, and the flowing
    pile at its 30 s period.  LAMMPS rotates its walls with ``fix move variable`` about the
    State's centre, starting from the engine's wall positions."""
    from peers import lammps as lmp

    sim = settled if case == "settled" else flowing
    model = sim.model
    omega = model.omega
    s = _start_rotation(sim, omega)
    x0, v0 = s.pos.copy(), s.vel.copy()
    wall = s.is_wall.astype(bool)
    xl, vl = lmp.lammps_trajectory(x0, v0, s.diam, _masses(s), wall, *model.contact_params,
                                   model.dt, 1000, model.gravity, s.center, omega, 0.3)
    advance(s, model, 1000, omega)
    assert np.abs(s.pos[wall] - x0[wall]).max() > 5e-3  # the walls turned
    assert np.abs(s.pos[~wall] - x0[~wall]).max() > 5e-3  # and the pile moved
    np.testing.assert_allclose(s.pos, xl, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.vel, vl, rtol=0, atol=1e-9 * np.abs(vl).max())


@pytest.mark.lammps
@needs_lmp
def test_head_on_collision_matches_lammps_at_paper_dt():
    """The 1 % restitution error at the paper's dt (test_contact.py) is the scheme's, shared by
    LAMMPS's fix nve: both codes give the same outgoing velocities to rounding."""
    from peers import lammps as lmp

    model = free_model()
    # a gap of 0.4 steps of approach, so the contact starts inside a step (LAMMPS counts a pair as
    # touching iff r < (d_i + d_j)/2, Eq. (1) iff r <= (d_i + d_j)/2: exact touching differs)
    gap = 0.4 * model.dt * (0.3 + 0.3 * D_S**2 / D_L**2)
    pos = np.array([[0.0, 0.0], [0.5 * (D_S + D_L) + gap, 0.0]])
    vel = np.array([[0.3, 0.05], [-0.3 * D_S**2 / D_L**2, -0.05 * D_S**2 / D_L**2]])
    diam = np.array([D_S, D_L])
    s = new_state(model, pos, diam, vel)
    xl, vl = lmp.lammps_trajectory(pos, vel, diam, diam**2, None, *model.contact_params,
                                   model.dt, 200, 0.0, (0.0, 0.0), 0.0, 0.3)
    rec = advance(s, model, 200, 0.0)
    assert rec.contacts[0] == 1 and rec.contacts[-1] == 0
    np.testing.assert_allclose(s.vel, vl, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.pos, xl, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Verlet list
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_build_pairs_equals_brute_force(seed):
    x, _, d, w = random_dense(seed, n=150, n_wall=20, box=12.0)
    skin = 0.24
    pairs, npairs = build_pairs(x, d, w.astype(np.uint8), skin, np.zeros((4096, 2), np.int64))
    got = pairs[:npairs]
    assert np.all(got[:, 0] < got[:, 1])
    found = set(map(tuple, got.tolist()))
    assert len(found) == npairs  # no duplicates
    assert found == brute_force_pairs(x, d, w, skin)


def test_build_pairs_drum_and_tiny_buffer_grows(flowing):
    s = flowing.state
    skin = flowing.model.skin
    expected = brute_force_pairs(s.pos, s.diam, s.is_wall, skin)
    tiny = np.zeros((3, 2), np.int64)
    pairs, npairs = build_pairs(s.pos, s.diam, s.is_wall, skin, tiny)
    assert npairs == len(expected) > 1000
    assert pairs.shape[0] >= npairs > tiny.shape[0]  # grown, not truncated
    assert set(map(tuple, pairs[:npairs].tolist())) == expected
    # growing restarts the fill: the list is the one a large enough buffer gets, in its order
    # (the order sets the order of every force sum)
    big, nbig = build_pairs(s.pos, s.diam, s.is_wall, skin, np.zeros((8 * npairs, 2), np.int64))
    np.testing.assert_array_equal(pairs[:npairs], big[:nbig])


@pytest.mark.parametrize("reach", [0.0, 0.01, 0.1])
def test_select_near_pairs_is_the_ordered_subsequence_within_reach(flowing, reach):
    """The near list: exactly the Verlet pairs with gap <= reach (the same IEEE test evaluated by
    NumPy), in the Verlet list's order, every touching pair among them."""
    s = flowing.state
    pairs = s.pairs[: s.npairs]
    i, j = pairs[:, 0], pairs[:, 1]
    dx = s.pos[i, 0] - s.pos[j, 0]
    dy = s.pos[i, 1] - s.pos[j, 1]
    cut = 0.5 * (s.diam[i] + s.diam[j]) + reach
    expected = pairs[dx * dx + dy * dy <= cut * cut]
    near = np.full_like(s.pairs, -1)
    cd, md = np.zeros(len(near)), np.zeros(len(near))
    n = select_near_pairs(s.pos, s.diam, s.pairs, s.npairs, reach, near, cd, md)
    np.testing.assert_array_equal(near[:n], expected)
    want_cd, want_md = contact_distance_arrays(s.diam, near, n)  # what the pair loops used
    np.testing.assert_array_equal(cd[:n], want_cd[:n])
    np.testing.assert_array_equal(md[:n], want_md[:n])
    touching = set(map(tuple, contact_pairs(s.pos, s.diam, s.is_wall).tolist()))
    assert touching <= set(map(tuple, near[:n].tolist()))
    assert len(touching) < n < s.npairs if reach > 0 else n == len(touching)


def _trajectory(sim, nsteps, tangent, near_reach, overlap_limit=0.25):
    """Copies of the state (and a tangent) advanced nsteps with the given near-list reach."""
    s = sim.state.copy()
    t = random_perturbation(s, np.random.default_rng(5), 1e-6) if tangent else None
    rec = advance(s, sim.model, nsteps, s.omega, t, overlap_limit=overlap_limit,
                  near_reach=near_reach)
    arrays = [s.pos, s.vel, s.force, s.ncontact, s.pairs[: s.npairs], s.pos_at_build,
              rec.speed, rec.contacts, rec.rattlers, rec.max_overlap, rec.lam, rec.pr,
              rec.lam_all, rec.lam_si]
    if tangent:
        arrays += [t.dpos, t.dvel, t.dforce]
    return arrays, s.n_rebuilds


@pytest.mark.parametrize("tangent", [False, True])
def test_near_list_changes_no_bit(flowing, tangent):
    """The pair loops run over the near list (the Verlet pairs close to contact); whatever its
    reach, from the whole Verlet list (1 skin) to almost nothing but the contacts, every output
    of a run is bitwise the same: on the flowing Table 1 drum (walls turning) and on the small
    drum's falling random fill (rebuilds every few steps, impacts)."""
    fill = Simulation.from_seed(small_config(), 4)
    for sim, nsteps, limit in ((flowing, 1500, 0.25), (fill, 3000, 0.5)):
        ref, rebuilds = _trajectory(sim, nsteps, tangent, 1.0, limit)
        for reach in (0.05, 0.002):
            got, n = _trajectory(sim, nsteps, tangent, reach, limit)
            assert n == rebuilds
            for a, b in zip(got, ref):
                assert_ieee_equal(a, b)
    assert rebuilds > 20  # the fill rebuilt its Verlet list many times


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan")])
def test_near_reach_out_of_range_is_an_error(settled, bad):
    with pytest.raises(ValueError, match="near_reach"):
        advance(settled.state, settled.model, 10, 0.0, near_reach=bad)


def test_verlet_list_holds_every_contact_while_running(flowing):
    """Between rebuilds the list must contain every touching pair."""
    s = flowing.state
    rebuilds = s.n_rebuilds
    for _ in range(10):
        advance(s, flowing.model, 150, flowing.model.omega)
        listed = set(map(tuple, s.pairs[: s.npairs].tolist()))
        touching = set(map(tuple, contact_pairs(s.pos, s.diam, s.is_wall).tolist()))
        assert touching <= listed
    assert s.n_rebuilds > rebuilds  # the check spanned rebuilds


# ---------------------------------------------------------------------------------------------
# drum geometry
# ---------------------------------------------------------------------------------------------


def test_drum_diameter_is_table1():
    model = Config().model
    assert 2 * circumradius(model) == pytest.approx(0.79339, rel=1e-3)
    # regular 150-gon of side d_w: adjacent wall disks touch
    from granchaos.units import reduce_model

    m = reduce_model(model)
    walls = new_state(m, np.zeros((1, 2)), np.array([1.0])).pos[1:]
    side = np.linalg.norm(walls - np.roll(walls, 1, axis=0), axis=1)
    np.testing.assert_allclose(side, m.d_wall, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(walls, axis=1), m.radius, rtol=1e-13)


def test_wall_speed_while_rotating(settled):
    """Walls move on the circle of radius R at 2 pi R / T, clockwise (Table 1: T = 900 s)."""
    sim = settled
    model = sim.model
    advance(sim.state, model, 500, model.omega)
    s = sim.state
    n = s.n_mobile
    r = s.pos[n:] - s.center
    v = s.vel[n:]
    R_si = circumradius(sim.config.model)
    speed_si = model.units.to_si(np.linalg.norm(v, axis=1), "velocity")
    np.testing.assert_allclose(speed_si, 2 * math.pi * R_si / sim.config.model.period, rtol=1e-12)
    assert np.all(r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0] < 0)  # clockwise
    np.testing.assert_allclose(np.sum(r * v, axis=1), 0.0, atol=1e-12 * np.abs(v).max())
    # the drum angle advanced by omega t, and the walls sit where that angle puts them
    assert sim.angle_deg == pytest.approx(math.degrees(model.omega * 500 * model.dt), rel=1e-12)
    ang = s.wall_phase + s.theta
    np.testing.assert_allclose(r, model.radius * np.column_stack([np.cos(ang), np.sin(ang)]),
                               rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# the settled pile
# ---------------------------------------------------------------------------------------------


def test_settled_pile_is_at_rest_inside_the_drum(settled_info, settled):
    path, result = settled_info
    cfg = settled.config
    model = settled.model
    s = settled.state
    n = s.n_mobile
    # at rest: V below the threshold now and at the end of settling
    V = math.sqrt(np.sum(s.vel[:n] ** 2))
    assert model.units.to_si(V, "velocity") < cfg.settle.speed
    assert result.V < cfg.settle.speed
    assert np.all(s.vel[n:] == 0)
    # every disk lies entirely inside the circle through the wall centres, in the lower half
    r = np.linalg.norm(s.pos[:n] - s.center, axis=1)
    assert np.all(r + 0.5 * s.diam[:n] < model.radius)
    assert np.all(s.pos[:n, 1] < 0)
    # static force balance: contact forces carry the weight of every disk (|a| << g)
    acc = s.force[:n] * s.inv_mass[:n, None] - np.array([0.0, model.gravity])
    assert np.abs(acc).max() < 1e-2
    # overlaps: Table 1's k_n is soft and the pile is ~20 disks deep.  A contact at depth z (in
    # d_s) below the free surface carries roughly the weight of the column above it, so
    # delta ~ z m g / k_n ~ 0.15 % of d_s per layer: ~3 % at the bottom, twice that on force
    # chains (measured max 8.4 %).  Only the top layer carries ~1 weight (m_l g / k_n = 0.24 %).
    # Asserted: every overlap below the engine's blow-up limit, the top two layers below 1 % of
    # a diameter, and overlaps that grow with depth as a hydrostatic load does.
    pairs, ov = overlaps(s)
    assert ov.max() < 0.1  # measured 8.4 %; the blow-up limit (OVERLAP_LIMIT) is far above
    depth = _depth_below_surface(s)
    i, j = pairs[:, 0], pairs[:, 1]  # i < j: only j can be a wall
    contact_depth = np.where(j < n, 0.5 * (depth[i] + depth[np.minimum(j, n - 1)]), depth[i])
    top = contact_depth < 2.0
    deep = contact_depth > 10.0
    assert top.sum() > 50 and deep.sum() > 200
    assert ov[top].max() < 0.01
    assert ov[deep].mean() > 4 * ov[top].mean()
    # the pile is connected: almost no rattlers
    assert np.sum(s.ncontact[:n] <= 1) <= 0.02 * n


def _depth_below_surface(state) -> np.ndarray:
    """Depth [d_s] of every mobile disk below the local free surface (highest disk centre within
    4 d_s horizontally)."""
    n = state.n_mobile
    x, y = state.pos[:n, 0], state.pos[:n, 1]
    near = np.abs(x[:, None] - x[None, :]) < 4.0
    surface = np.where(near, y[None, :], -np.inf).max(axis=1)
    return surface - y


def test_settle_from_fill_small_drum():
    sim = Simulation.from_seed(small_config(), 4)
    res = sim.settle()
    s = sim.state
    n = s.n_mobile
    assert res.V < 2e-3
    assert sim.model.units.to_si(math.sqrt(np.sum(s.vel[:n] ** 2)), "velocity") < 2e-3
    assert np.all(np.linalg.norm(s.pos[:n], axis=1) + 0.5 * s.diam[:n] < sim.model.radius)
    # a 60-disk pile is ~3 disks deep: bottom contacts carry <~ 5 disk weights,
    # delta <~ 5 m_l g / k_n = 1.2 % of d_s (measured 1.07 %)
    assert overlaps(s)[1].max() < 0.02


# ---------------------------------------------------------------------------------------------
# reproducibility
# ---------------------------------------------------------------------------------------------


def _short_run(seed):
    sim = Simulation.from_seed(small_config(), seed)
    start = sim.state.pos.copy()
    sim.settle()
    sim.init_perturbation()
    rec = sim.run(steps=300, rotating=True)
    return start, sim, rec


def test_same_seed_is_bitwise_identical():
    start_a, a, rec_a = _short_run(11)
    start_b, b, rec_b = _short_run(11)
    np.testing.assert_array_equal(start_a, start_b)
    for name in ("pos", "vel", "force", "diam"):
        np.testing.assert_array_equal(getattr(a.state, name), getattr(b.state, name))
    for name in ("dpos", "dvel", "dforce"):
        np.testing.assert_array_equal(getattr(a.tangent, name), getattr(b.tangent, name))
    for name in ("V", "lam", "rattlers", "contacts"):
        np.testing.assert_array_equal(getattr(rec_a, name), getattr(rec_b, name))
    assert a.state.step == b.state.step


def test_different_seeds_give_different_fills():
    cfg = small_config()
    a = Simulation.from_seed(cfg, 1).state
    b = Simulation.from_seed(cfg, 2).state
    n = a.n_mobile
    assert np.abs(a.pos[:n] - b.pos[:n]).min() > 0  # no disk in common
    assert not np.array_equal(a.diam, b.diam)  # and another small/large order
    assert np.sum(a.diam[:n] == D_L) == np.sum(b.diam[:n] == D_L) == n // 2  # still 1:1
    # and different perturbations
    ta = random_perturbation(a, np.random.default_rng(1))
    tb = random_perturbation(a, np.random.default_rng(2))
    assert not np.array_equal(ta.dpos, tb.dpos)


# ---------------------------------------------------------------------------------------------
# blow-up reports
# ---------------------------------------------------------------------------------------------


def _step_in(message):
    m = re.search(r"step (\d+)", message)
    assert m, message
    return int(m.group(1))


def test_blow_up_nan_names_step_and_disk(settled):
    sim = settled
    sim.run(steps=7, rotating=False)
    done = sim.state.step  # steps completed; the next one (number done + 1) fails
    sim.state.vel[123, 0] = np.nan
    with pytest.raises(SimulationError) as exc:
        sim.run(steps=50, rotating=False)
    msg = str(exc.value)
    assert "disk 123 " in msg and "non-finite" in msg
    assert _step_in(msg) in (done, done + 1)  # 0- or 1-based number of the failing step
    assert "\n" not in msg


def test_blow_up_deep_overlap_names_step_and_disks(settled):
    sim = settled
    sim.run(steps=20, rotating=False)
    s = sim.state
    i, j = 40, 41
    s.pos[i] = s.pos[j] + np.array([0.3 * s.diam[j], 0.0])  # 70 % overlap
    done = s.step
    with pytest.raises(SimulationError) as exc:
        sim.run(steps=50, rotating=False)
    msg = str(exc.value)
    assert re.search(rf"disks {i} and {j}\b", msg), msg
    assert "overlap" in msg
    assert _step_in(msg) in (done, done + 1)


def test_settle_error_names_speed():
    cfg = Config(model=ModelParams(n_mobile=60),
                 settle=SettleParams(speed=1e-9, hold=0.01, max_time=0.05))
    with pytest.raises(SimulationError, match=r"settle\.max_time"):
        Simulation.from_seed(cfg, 0).settle()


# ---------------------------------------------------------------------------------------------
# state files
# ---------------------------------------------------------------------------------------------


def test_save_load_continues_bitwise(flowing, tmp_path):
    sim = flowing
    omega = sim.model.omega
    advance(sim.state, sim.model, 300, omega)
    path = tmp_path / "mid.h5"
    save_state(path, sim)
    rec_a = advance(sim.state, sim.model, 1500, omega)
    other = load_state(path)
    assert other.config == sim.config
    assert other.seed.entropy == sim.seed.entropy
    rec_b = advance(other.state, other.model, 1500, omega)
    assert rec_a.contacts.max() > 0 and sim.state.n_rebuilds > 0
    for name in ("pos", "vel", "force"):
        np.testing.assert_array_equal(getattr(sim.state, name), getattr(other.state, name))
    np.testing.assert_array_equal(rec_a.speed, rec_b.speed)
    assert sim.state.step == other.state.step and sim.state.theta == other.state.theta


def test_save_load_continues_bitwise_through_simulation_api(settled, tmp_path):
    """Same through Simulation.run with rotation started before the save (segment clocks)."""
    sim = settled
    sim.run(steps=200, rotating=True)
    path = tmp_path / "s.h5"
    save_state(path, sim)
    a = sim.run(steps=400, rotating=True)
    other = load_state(path)
    b = other.run(steps=400, rotating=True)
    np.testing.assert_array_equal(sim.state.pos, other.state.pos)
    np.testing.assert_array_equal(a.V, b.V)
    assert sim.angle_deg == other.angle_deg
