"""Several wall rings in the Eq. (1) loop (issue 22, the couette cell's walls).

The compiled one-vector loop (kernels/integrate.py :func:`run_steps`) moves G rings, each at its
own constant angular velocity within a call; :mod:`granchaos.rings` builds a state from a
geometry and splits a run at the schedules' breakpoints.  Checked here on a small couette cell
(51 mobile disks between a ring of 16 and a ring of 44 wall disks, reduced units):

* the walls sit at ``geometry.wall_positions`` / ``wall_velocities`` of the schedules' exact
  ring angles after every call, to 1e-12, breakpoints inside a step included;
* a 1000-step trajectory of the sheared cell (gravity 0, disks in contact, inner ring turning
  counterclockwise, outer ring clockwise) equals LAMMPS with one ``fix move variable`` per ring
  to 1e-9 in positions (tests/peers/lammps.py :func:`lammps_ring_trajectory`; why not
  ``fix move rotate``: its docstring);
* the tangent map of 1 and 100 steps in the cell against central finite differences of the
  step map, with the tolerance and step of tests/test_tangent.py (1e-6 relative, eps = 1e-7);
* two rings at one omega are the one-ring loop bit for bit (the two wall placements agree);
* a ``kind = "couette"`` config's state runs with the geometry's gravity and schedules;
* every loop moves both rings (the spring/rotation and k-vector loops as the Eq. (1) loop,
  bitwise); the drum's wall placement refuses a state with two, in one line.

The drum (G = 1) is bit for bit what it was: benchmarks/bitwise_check.py and the drum tests.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import needs_lmp, perturbed_run, random_mobile_tangent
from granchaos import Config
from granchaos.couette import CouetteCell
from granchaos.errors import SimulationError
from granchaos.geometry import wall_positions, wall_velocities
from granchaos.stepping import advance, advance_k, place_walls, refresh_forces
from granchaos.lyapunov import random_tangent_set
from granchaos.rings import advance_schedule, schedule_pieces, state_from_geometry
from granchaos.state import saved_fields, state_from_fields
from granchaos.units import ReducedCell, reduce_model

EPS_MAP = 1e-7  # as tests/test_tangent.py
OMEGA_IN = 0.4  # rad per sqrt(d_s/g): inner ring counterclockwise
OMEGA_OUT = -0.2  # outer ring clockwise
CELL = dict(r_inner=2.5, r_outer=7.0, d_wall=1.0, phi=0.45, small_fraction=0.5, fill_phi=0.35)


def _cell(model, gravity, inner, outer):
    cell = ReducedCell(gravity=gravity, inner_schedule=inner, outer_schedule=outer, **CELL)
    return CouetteCell(cell, model.d_small, model.d_large)


@pytest.fixture(scope="module")
def model():
    return reduce_model(Config().model)


@pytest.fixture(scope="module")
def shear(model):
    """The cell with gravity 0 and both rings turning from t = 0 (constant schedules)."""
    return _cell(model, 0.0, ((0.0,), (OMEGA_IN,)), ((0.0,), (OMEGA_OUT,)))


@pytest.fixture(scope="module")
def pile(model, shear):
    """Mobile disks in contact: the fill (at its fill diameters) fallen 4000 steps under
    gravity with the rings at rest, then put into the shearing cell at t = 0 (positions,
    velocities, diameters kept)."""
    heavy = _cell(model, 1.0, ((0.0,), (0.0,)), ((0.0,), (0.0,)))
    fill = heavy.fill(np.random.default_rng(3))
    s = state_from_geometry(model, heavy, fill.positions, fill.fill_diameters)
    advance_schedule(s, model, heavy, 4000)
    n = s.n_mobile
    return state_from_geometry(model, shear, s.pos[:n], s.diam[:n], s.vel[:n])


def _check_walls(state, geometry, model, tol=1e-12):
    walls = geometry.walls()
    theta, omega = geometry.ring_state(state.step * model.dt)
    n = state.n_mobile
    np.testing.assert_allclose(state.pos[n:], wall_positions(walls, theta), rtol=0, atol=tol)
    np.testing.assert_allclose(state.vel[n:], wall_velocities(walls, theta, omega), rtol=0,
                               atol=tol)
    np.testing.assert_allclose(state.ring_theta, theta, rtol=0, atol=tol)
    np.testing.assert_array_equal(state.ring_omega, omega)


def test_two_rings_follow_their_schedules(model, pile):
    """Inner ring on from t = 0, reversed at t = 0.5003 (inside a step); outer ring at rest
    until t = 0.2 (inside a step), then clockwise: after every call the walls are at the
    schedules' exact angles, to 1e-12."""
    geo = _cell(model, 0.0, ((0.0, 0.5003), (OMEGA_IN, -0.1)), ((0.2,), (OMEGA_OUT,)))
    n = pile.n_mobile
    s = state_from_geometry(model, geo, pile.pos[:n], pile.diam[:n], pile.vel[:n])
    _check_walls(s, geo, model)
    pieces = schedule_pieces(geo, model.dt, 0, 1000)
    assert len(pieces) == 3 and sum(p[0] for p in pieces) == 1000  # two breakpoints
    for k in (1, 137, 300, 562):
        advance_schedule(s, model, geo, k)
        _check_walls(s, geo, model)
    assert s.step == 1000
    theta, _ = geo.ring_state(s.step * model.dt)
    assert abs(theta[0]) > 0.1 and abs(theta[1]) > 0.05  # both rings turned
    # the low-level entry: one angular velocity per ring for the whole call
    a = s.copy()
    w = np.array([0.25, -0.15])
    advance(a, model, 50, w)
    walls = geo.walls()
    th = s.ring_theta + w * model.dt * 50
    np.testing.assert_allclose(a.pos[n:], wall_positions(walls, th), rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.vel[n:], wall_velocities(walls, th, w), rtol=0, atol=1e-12)


@pytest.mark.lammps
@needs_lmp
def test_cell_trajectory_matches_lammps(model, shear, pile):
    """1000 steps of the sheared cell, gravity 0, against LAMMPS (same pair style and fix nve
    as the drum comparison of tests/test_engine.py, one ``fix move variable`` per ring)."""
    from peers import lammps as lmp

    s = pile.copy()
    x0, v0 = s.pos.copy(), s.vel.copy()
    n = s.n_mobile
    wall = s.is_wall.astype(bool)
    group = np.full(s.n_disks, -1)
    group[n:] = s.wall_group
    masses = np.where(wall, 1.0, 1.0 / np.where(wall, 1.0, s.inv_mass))
    xl, vl = lmp.lammps_ring_trajectory(x0, v0, s.diam, masses, group, *model.contact_params,
                                        model.dt, 1000, shear.gravity, s.center,
                                        (OMEGA_IN, OMEGA_OUT), model.skin)
    rec = advance_schedule(s, model, shear, 1000)
    assert rec.contacts.min() > 0  # disks in contact throughout
    assert np.abs(s.pos[~wall] - x0[~wall]).max() > 0.1  # the pile moved
    assert np.abs(s.pos[wall] - x0[wall]).max() > 0.1  # the rings turned
    np.testing.assert_allclose(s.pos, xl, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.vel, vl, rtol=0, atol=1e-9 * np.abs(vl).max())


@pytest.mark.parametrize("nsteps", [1, 100])
def test_cell_tangent_map_matches_finite_differences(model, shear, pile, nsteps):
    """The tangent of nsteps steps of the sheared cell (both rings turning) against central
    differences of the step map, as tests/test_tangent.py does for the drum (eps = 1e-7,
    1e-6 of the largest component; measured 1.9e-7 for 100 steps, ~1e-8 with eps = 1e-6).

    The start, 300 steps into the shear, is one where no kink of Eq. (1) falls inside the
    +-eps stencil.  From 200 steps one does (contact counts equal, so a change of the
    tangential law's branch): the 100-step difference is off by 2.4e-4 and 1.1e-4 with
    eps = 1e-6 and 1e-7 for one disk, and within 3.2e-6 with eps = 1e-8 (rounding), as a kink
    and not an error of the tangent behaves (tests/test_tangent.py's module docstring)."""
    s0 = pile.copy()
    advance_schedule(s0, model, shear, 300)  # under way: the walls have moved, contacts changed
    t0 = random_mobile_tangent(s0, 21, force_scale=10.0)
    s1, t1 = s0.copy(), t0.copy()
    rec = advance_schedule(s1, model, shear, nsteps, t1, renormalize=False)
    assert rec.contacts.min() > 0
    sp, rp = perturbed_run(s0, t0, EPS_MAP, lambda s: advance_schedule(s, model, shear, nsteps))
    sm, rm = perturbed_run(s0, t0, -EPS_MAP, lambda s: advance_schedule(s, model, shear, nsteps))
    ref = s0.copy()
    advance_schedule(ref, model, shear, nsteps)
    np.testing.assert_array_equal(s1.pos, ref.pos)  # the tangent leaves the trajectory alone
    np.testing.assert_array_equal(rp.contacts, rm.contacts)  # no contact event crossed a step
    for name, tan in (("pos", t1.dpos), ("vel", t1.dvel), ("force", t1.dforce)):
        fd = (getattr(sp, name) - getattr(sm, name)) / (2 * EPS_MAP)
        assert np.abs(fd - tan).max() <= 1e-6 * np.abs(tan).max(), name
    n = s0.n_mobile
    assert np.all(t1.dpos[n:] == 0) and np.all(t1.dvel[n:] == 0)


def test_saved_cell_state_continues_bit_for_bit(model, shear, pile):
    """wall_group and the ring clocks are saved fields: a restart continues bit for bit."""
    a = pile.copy()
    advance_schedule(a, model, shear, 30)
    b = state_from_fields(saved_fields(a))
    np.testing.assert_array_equal(b.wall_group, a.wall_group)
    advance_schedule(a, model, shear, 40)
    advance_schedule(b, model, shear, 40)
    for name in ("pos", "vel", "force", "ring_theta", "ring_omega"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))


def test_every_loop_moves_both_rings_and_the_drum_placement_refuses_them(model, pile):
    """The k-vector spectrum and the spring/rotation loop move both rings: their walls end
    where the one-vector Eq. (1) loop puts them, bitwise (and with rotation every wall disk
    spins with its ring); the drum's wall placement refuses a state with two rings instead of
    moving it as a drum."""
    s = pile.copy()
    k, one, fr = pile.copy(), pile.copy(), pile.copy()
    omega = np.array([0.3, -0.2])  # rad per sqrt(d_s/g): both rings turn
    advance_k(k, model, 5, omega, random_tangent_set(k, np.random.default_rng(0), 2))
    advance(one, model, 5, omega)
    spring = dataclasses.replace(model, friction="spring", rotation=True, kt=model.kn)
    refresh_forces(fr, spring)
    advance(fr, spring, 5, omega)
    n = one.n_mobile
    assert not np.array_equal(k.pos[n:], pile.pos[n:])
    for other in (k, fr):
        assert np.array_equal(other.pos[n:], one.pos[n:])
        assert np.array_equal(other.vel[n:], one.vel[n:])
    assert np.array_equal(fr.spin[n:], omega[fr.wall_group])
    with pytest.raises(SimulationError, match="one wall ring"):
        place_walls(s, 0.0, 0.0)
    with pytest.raises(ValueError, match="one angular velocity per ring"):
        advance(s, model, 1, 0.3)


def test_couette_config_state_runs_with_its_gravity_and_schedules():
    """From a ``[geometry] kind = "couette"`` config: the geometry's fill at its fill
    diameters (masses from the target diameters; no compression yet), its walls and
    schedules, its gravity (here half the model's g): a free disk falls at geometry.gravity,
    and the rings end at their schedule angles."""
    from granchaos.geometry import geometry_for

    cfg = Config.from_dict({"geometry": {"kind": "couette", "r_inner": 0.05, "r_outer": 0.12,
                                         "phi": 0.82, "gravity": 4.903325, "inner_omega": 0.3,
                                         "outer_omega": -0.2, "outer_start": 0.01}})
    model = reduce_model(cfg.model)
    geo = geometry_for(cfg)
    assert geo.gravity == pytest.approx(0.5, rel=1e-12)
    fill = geo.fill(np.random.default_rng(0))
    s = state_from_geometry(model, geo, fill.positions, fill.fill_diameters,
                            masses_from=fill.diameters)
    np.testing.assert_array_equal(s.inv_mass[: s.n_mobile], 1.0 / fill.diameters ** 2)
    assert s.npairs > 0 and not np.any(s.ncontact)  # the fill is free of overlap
    nsteps = 40
    rec = advance_schedule(s, model, geo, nsteps)
    _check_walls(s, geo, model)
    free = s.ncontact[: s.n_mobile] == 0
    assert rec.contacts.max() < s.n_mobile // 4 and free.sum() > s.n_mobile // 2
    # a disk that touched nothing fell freely at the geometry's gravity: v_y = -g t
    untouched = free & (np.abs(s.vel[: s.n_mobile, 0]) == 0.0)
    assert untouched.sum() > 0
    np.testing.assert_allclose(s.vel[: s.n_mobile][untouched, 1], -0.5 * nsteps * model.dt,
                               rtol=1e-12)


def test_two_rings_at_one_omega_are_the_one_ring_loop_bit_for_bit(model, pile):
    """Both rings at the same omega from the same angle: the multi-ring placement
    (kernels/integrate.py place_ring_walls) gives bit for bit the drum's (place_walls_lanes),
    so the whole trajectory equals the one-ring loop's (walls, mobile disks, forces)."""
    w = 0.3
    two = pile.copy()
    one = pile.copy()
    one.ring_theta = one.ring_omega = one.ring_segment_theta = one.wall_group = None
    one.theta = one.segment_theta = one.omega = 0.0
    ra = advance(two, model, 500, np.array([w, w]))
    rb = advance(one, model, 500, w)
    for name in ("pos", "vel", "force"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name))
    np.testing.assert_array_equal(ra.contacts, rb.contacts)
    np.testing.assert_array_equal(ra.speed, rb.speed)
