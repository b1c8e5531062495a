"""The preparation step of the couette cell: :func:`granchaos.rings.compress` (issue 22).

A small cell (inner ring of wall disks at 2.5 d_s, outer at 6.5 d_s, wall disks d_s; 66
mobile disks at phi = 0.72, gravity 0, walls at rest), filled at fill_phi = 0.30 (fill scale
0.65) and compressed to its target diameters (about 65 000 steps, a third of a second once
compiled).  After compression:

* the diameters are the targets exactly and phi is the target to 1e-12 relative;
* the record's max overlap is below the tolerance (1e-3 of a diameter), recomputed here
  from the positions too;
* every mobile disk lies inside the annulus, up to the depth a disk nests between two
  touching wall disks of a ring (``geometry.contains`` is the smooth annulus between the rings'
  inner surfaces, where the fill places centres) and the overlap tolerance;
* the walls are where they were, exactly: the schedules' positions at rest, t = 0;
* the kinetic energy per disk is below its bound (1e-6 m_s g d_s); the clock is t = 0;
* the same seed gives the same state bit for bit;
* the masses are those of the targets throughout (m = (d/d_s)^2 m_s);
* a packing above its jamming fraction (phi = 0.80 in this narrow cell jams near 0.77) does not
  reach the tolerance and raises a one-line SimulationError naming the stage and phi.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from granchaos import Config
from granchaos.couette import CouetteCell
from granchaos.errors import SimulationError
from granchaos.geometry import wall_positions
from granchaos.rings import (COMPRESS_KINETIC, COMPRESS_OVERLAP, compress, kinetic_energy,
                             state_from_geometry)
from granchaos.state import saved_fields
from granchaos.units import ReducedCell, reduce_model

PHI = 0.72
CELL = dict(r_inner=2.5, r_outer=6.5, d_wall=1.0, small_fraction=0.5, fill_phi=0.30)
AT_REST = ((0.0,), (0.0,))


@pytest.fixture(scope="module")
def model():
    return reduce_model(Config().model)


def _cell(model, phi=PHI):
    cell = ReducedCell(gravity=0.0, inner_schedule=AT_REST, outer_schedule=AT_REST, phi=phi,
                       **CELL)
    return CouetteCell(cell, model.d_small, model.d_large)


def _prepared(model, geometry, seed=1, **kw):
    fill = geometry.fill(np.random.default_rng(seed))
    state = state_from_geometry(model, geometry, fill.positions, fill.fill_diameters,
                                masses_from=fill.diameters)
    before = state.copy()
    rec = compress(state, model, geometry, fill.diameters, **kw)
    return fill, before, state, rec


@pytest.fixture(scope="module")
def prepared(model):
    geometry = _cell(model)
    return (geometry,) + _prepared(model, geometry)


def _dip(radius, n, d_wall, d, inner):
    """How far a disk of diameter d nested between two neighbouring wall disks of a ring
    (radius, n disks) reaches past the ring's smooth surface, radially [d_s]."""
    rho = 0.5 * (d + d_wall)
    half_chord = radius * math.sin(math.pi / n)
    h = math.sqrt(max(rho * rho - half_chord * half_chord, 0.0))
    sag = radius * (1.0 - math.cos(math.pi / n))
    return rho - h + (sag if inner else -sag)


def test_targets_and_phi_exact(prepared):
    geometry, fill, _, state, rec = prepared
    n = state.n_mobile
    assert n == 66
    assert np.array_equal(state.diam[:n], fill.diameters)
    assert rec.phi == pytest.approx(PHI, rel=1e-12, abs=0)
    assert geometry.packing_fraction(state.diam[:n]) == pytest.approx(PHI, rel=1e-12, abs=0)
    assert np.array_equal(state.inv_mass[:n], 1.0 / fill.diameters ** 2)


def test_overlap_below_tolerance(prepared):
    _, _, _, state, rec = prepared
    assert rec.max_overlap < COMPRESS_OVERLAP
    pos, diam = state.pos, state.diam
    n = state.n_mobile
    dist = np.hypot(*(pos[:n, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    pair = 0.5 * (diam[:n, None] + diam[None, :])
    small = np.minimum(diam[:n, None], diam[None, :])
    ov = (pair - dist) / small
    ov[np.arange(n), np.arange(n)] = -np.inf
    assert ov.max() < COMPRESS_OVERLAP


def test_disks_inside_the_cell(prepared, model):
    geometry, _, _, state, _ = prepared
    n = state.n_mobile
    c = geometry.cell
    n_in, n_out = geometry.ring_counts
    diam = state.diam[:n]
    dip = np.array([max(_dip(c.r_inner, n_in, c.d_wall, d, True),
                        _dip(c.r_outer, n_out, c.d_wall, d, False)) for d in diam])
    slack = dip + COMPRESS_OVERLAP * np.minimum(diam, c.d_wall)
    assert geometry.contains(state.pos[:n], diam - 2.0 * slack).all()


def test_walls_unmoved_and_clock_at_zero(prepared, model):
    geometry, _, before, state, _ = prepared
    n = state.n_mobile
    assert np.array_equal(state.pos[n:], before.pos[n:])
    theta, omega = geometry.ring_state(0.0)
    assert np.array_equal(state.pos[n:], wall_positions(geometry.walls(), theta))
    assert not state.vel[n:].any()
    assert state.step == 0 and state.segment_step == 0
    assert np.array_equal(state.ring_theta, theta) and np.array_equal(state.ring_omega, omega)


def test_kinetic_energy_small(prepared):
    _, _, _, state, rec = prepared
    assert rec.kinetic_energy < COMPRESS_KINETIC
    assert kinetic_energy(state) == rec.kinetic_energy


def test_same_seed_same_state(model, prepared):
    geometry, _, _, state, rec = prepared
    _, _, again, rec2 = _prepared(model, geometry)
    assert rec2 == rec
    a, b = saved_fields(state), saved_fields(again)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k


def test_jammed_packing_raises_one_line(model):
    geometry = _cell(model, 0.80)
    with pytest.raises(SimulationError) as err:
        _prepared(model, geometry, max_blocks=200)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("compress: stage") and "phi = " in msg


def test_masses_must_be_the_targets(model):
    geometry = _cell(model)
    fill = geometry.fill(np.random.default_rng(1))
    state = state_from_geometry(model, geometry, fill.positions, fill.fill_diameters)
    with pytest.raises(ValueError, match="masses_from"):
        compress(state, model, geometry, fill.diameters)
