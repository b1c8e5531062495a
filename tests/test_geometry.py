"""The geometry layer: ring schedules, wall data, the couette cell's rings and fill, the drum
adapter (bit for bit), the [geometry] config table and its one-line errors."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest

from granchaos import drum
from granchaos.config import Config, GeometryParams, annulus_bounds
from granchaos.couette import CouetteCell, ring_count
from granchaos.errors import ConfigError
from granchaos.geometry import (GEOMETRIES, Schedule, geometry_for, ring_gaps, wall_positions,
                                wall_velocities)
from granchaos.stepping import new_state
from granchaos.units import UnitSystem, reduce_cell, reduce_model

SMALL_CELL = {"kind": "couette", "r_inner": 0.05, "r_outer": 0.12, "phi": 0.82}
"""A cell of ~190 disks (fast fills)."""


def couette(**fields) -> Config:
    return Config.from_dict({"geometry": {**SMALL_CELL, **fields}})


# ----------------------------------------------------------------------------- schedules

def test_constant_schedule_angle_is_omega_times_elapsed_time():
    s = Schedule.constant(0.3, start=2.0, theta0=0.5)
    t = np.array([-1.0, 0.0, 2.0, 2.5, 10.0, 1e4])
    assert np.array_equal(s.omega(t), [0.0, 0.0, 0.3, 0.3, 0.3, 0.3])
    expect = 0.5 + 0.3 * np.clip(t - 2.0, 0.0, None)
    assert np.allclose(s.theta(t), expect, rtol=1e-15, atol=1e-15)


def test_start_stop_schedule_angle_is_the_exact_integral():
    """theta(t) = omega (clip(t, start, stop) - start): constant before, linear on [start, stop),
    constant after, continuous at both breakpoints."""
    w, t0, t1 = -0.7, 1.25, 4.0
    s = Schedule.start_stop(w, t0, t1)
    t = np.linspace(-2.0, 8.0, 1001)
    exact = w * (np.clip(t, t0, t1) - t0)
    assert np.max(np.abs(s.theta(t) - exact)) <= 1e-15 * 8
    assert s.omega(t0 - 1e-12) == 0.0 and s.omega(t0) == w and s.omega(t1) == 0.0
    for b in (t0, t1):  # continuity: no jump at a breakpoint beyond omega * 1e-12
        assert abs(s.theta(b) - s.theta(b - 1e-12)) <= abs(w) * 1e-12 * 1.01
    assert s.theta(100.0) == w * (t1 - t0)


def test_piecewise_schedule_theta_derivative_is_omega_and_increments_are_segment_sums():
    s = Schedule.piecewise([(0.0, 1.0), (1.0, -2.0), (3.0, 0.5)], theta0=0.1)
    assert np.allclose(s.thetas, [0.1, 1.1, 1.1 - 4.0], rtol=0, atol=1e-15)
    # increment over [0.5, 3.5]: 0.5*1 + 2*(-2) + 0.5*0.5
    assert s.theta(3.5) - s.theta(0.5) == pytest.approx(0.5 - 4.0 + 0.25, abs=1e-14)
    h = 1e-6
    for t in (0.3, 1.7, 2.9, 5.0):
        assert (s.theta(t + h) - s.theta(t - h)) / (2 * h) == pytest.approx(s.omega(t), abs=1e-8)


def test_schedule_times_must_increase():
    with pytest.raises(ConfigError, match="strictly increasing") as err:
        Schedule((0.0, 2.0, 2.0), (1.0, 0.0, 1.0))
    assert "\n" not in str(err.value)


def test_schedule_arrays_reproduce_theta_by_the_kernel_recipe():
    """The flat arrays a step loop consumes give the same theta_g(t) as Schedule.theta."""
    g = geometry_for(couette(inner_omega=0.2, inner_start=1.0, inner_stop=3.0, outer_omega=-0.1))
    start, times, omegas, thetas, theta0 = g.schedule_arrays()
    assert start.tolist() == [0, 2, 3]
    for t in (0.0, 0.5, 50.0, 123.0, 400.0):
        for grp, sch in enumerate(g.schedules()):
            rows = range(start[grp], start[grp + 1])
            last = [j for j in rows if times[j] <= t]
            got = thetas[last[-1]] + omegas[last[-1]] * (t - times[last[-1]]) if last \
                else theta0[grp]
            assert got == sch.theta(t)


# ---------------------------------------------------------------------------------- walls

@pytest.mark.parametrize("radius", [1.5, 3.0, 7.3, 8.67, 20.0, 60.5])
@pytest.mark.parametrize("d_wall", [1.0, 1.3846])
def test_ring_count_is_the_fewest_disks_that_touch_or_overlap(radius, d_wall):
    if radius <= d_wall:
        pytest.skip("config requires r_inner > d_wall")
    n = ring_count(radius, d_wall)
    assert 2 * radius * math.sin(math.pi / n) <= d_wall
    assert n == 3 or 2 * radius * math.sin(math.pi / (n - 1)) > d_wall


def test_couette_rings_leave_no_gap_a_small_disk_could_pass():
    """The largest surface gap between neighbouring wall disks of either ring is <= 0 (touch or
    overlap), far below d_s = 1; and each ring's centres lie on its radius."""
    g = geometry_for(Config.from_dict({"geometry": {"kind": "couette"}}))
    w = g.walls()
    gaps = ring_gaps(w)
    assert gaps.shape == (2,) and np.all(gaps <= 1e-12) and np.all(gaps < 1.0)
    cell = g.cell
    assert np.array_equal(np.bincount(w.group), list(g.ring_counts))
    assert np.all(w.radius[w.group == 0] == cell.r_inner)
    assert np.all(w.radius[w.group == 1] == cell.r_outer)
    assert np.all(w.diameter == cell.d_wall)


def test_drum_polygon_gap_is_below_a_small_disk():
    g = geometry_for(Config())
    assert ring_gaps(g.walls())[0] < 1.0


def test_wall_velocities_are_the_time_derivative_of_wall_positions():
    g = geometry_for(couette(inner_omega=0.3, outer_omega=-0.2, outer_start=0.5))
    w = g.walls()
    t, h = 3.0, 1e-6
    th, om = g.ring_state(t)
    p_plus = wall_positions(w, g.ring_state(t + h)[0])
    p_minus = wall_positions(w, g.ring_state(t - h)[0])
    assert np.allclose((p_plus - p_minus) / (2 * h), wall_velocities(w, th, om), atol=1e-7)
    assert np.allclose(np.hypot(*wall_positions(w, th).T), w.radius, rtol=1e-14)


# ----------------------------------------------------------------------------------- fill

@pytest.fixture(scope="module")
def cell_and_fill():
    g = geometry_for(couette())
    return g, g.fill(np.random.default_rng(7))


def test_fill_target_diameters_reach_phi(cell_and_fill):
    g, f = cell_and_fill
    a, b = g.inner, g.outer
    area = math.pi / 4 * np.sum(f.diameters ** 2)
    assert abs(area / (math.pi * (b * b - a * a)) - 0.82) <= 1e-12
    assert g.packing_fraction(f.diameters) == pytest.approx(0.82, abs=1e-12)
    # the common factor is close to 1: |s^2 - 1| <= 1/N (N rounded to the nearest integer)
    assert abs(g.scale ** 2 - 1) <= 1.0 / g.n_mobile
    d = np.unique(f.diameters)
    assert d.shape == (2,) and d[1] / d[0] == pytest.approx(1.4 / 1.2, rel=1e-14)
    assert np.sum(f.diameters == d[1]) == g.n_mobile // 2  # 50/50, the extra one small


def test_fill_has_no_overlap_and_every_disk_in_the_annulus(cell_and_fill):
    g, f = cell_and_fill
    p, d, s = f.positions, f.diameters, f.fill_diameters
    assert f.fill_scale == pytest.approx(math.sqrt(0.40 / 0.82), rel=1e-15)
    assert np.array_equal(s, f.fill_scale * d)
    diff = p[:, None, :] - p[None, :, :]
    dist = np.sqrt((diff ** 2).sum(axis=2))
    cut = 0.5 * (s[:, None] + s[None, :])
    np.fill_diagonal(dist, np.inf)
    assert np.all(dist >= cut * (1 - 1e-14))
    # the full-size disks touch no wall disk (at ring angle 0)
    w = g.walls()
    wp = wall_positions(w, np.zeros(2))
    dw = np.sqrt(((p[:, None, :] - wp[None, :, :]) ** 2).sum(axis=2))
    assert np.all(dw >= 0.5 * (d[:, None] + w.diameter[None, :]) * (1 - 1e-14))
    r = np.hypot(*p.T)
    assert np.all(r - d / 2 >= g.inner) and np.all(r + d / 2 <= g.outer)
    assert np.all(g.contains(p, d))
    # the fill's density is the requested fill_phi (in the annulus, at fill diameters)
    assert g.packing_fraction(s) == pytest.approx(0.40, abs=1e-12)


def test_fill_is_a_function_of_the_rng_and_dilute_cells_need_no_compression():
    g = geometry_for(couette(phi=0.3))
    f1, f2 = g.fill(np.random.default_rng(3)), g.fill(np.random.default_rng(3))
    assert np.array_equal(f1.positions, f2.positions)
    assert f1.fill_scale == 1.0 and np.array_equal(f1.fill_diameters, f1.diameters)


def test_contains_rejects_disks_touching_a_ring_surface():
    g = geometry_for(couette())
    r_ok = g.inner + 0.5
    assert g.contains([[r_ok, 0.0]], [1.0]).tolist() == [True]
    assert g.contains([[r_ok - 1e-9, 0.0], [0.0, g.outer - 0.4]], [1.0, 1.0]).tolist() == \
        [False, False]


def test_default_couette_cell_sizes():
    """The default cell (R_in = 0.10 m, R_out = 0.25 m, d_w = d_wall of Table 1) in d_s units."""
    g = geometry_for(Config.from_dict({"geometry": {"kind": "couette"}}))
    assert g.cell.r_inner == pytest.approx(0.10 / 0.012, rel=1e-15)
    assert g.ring_counts == (38, 95)
    assert g.n_mobile == 879 and g.gravity == 0.0


# ----------------------------------------------------------------------- the drum adapter

def test_drum_adapter_returns_todays_arrays_bit_for_bit():
    cfg = Config.from_dict({"model": {"n_mobile": 60, "n_wall": 40, "period": 36.0}})
    model = reduce_model(cfg.model)
    g = geometry_for(cfg)
    assert g.kind == "drum" and g.n_mobile == 60 and g.gravity == model.gravity == 1.0
    f = g.fill(np.random.default_rng(11))
    pos, diam = drum.random_fill(model, np.random.default_rng(11))
    assert np.array_equal(f.positions, pos) and np.array_equal(f.diameters, diam)
    assert np.array_equal(f.fill_diameters, diam) and f.fill_scale == 1.0
    w = g.walls()
    assert np.array_equal(w.phase, drum.wall_phases(40))
    state = new_state(model, pos, diam, theta=0.37)
    assert np.array_equal(w.radius, state.wall_radius)
    assert np.array_equal(w.phase, state.wall_phase)
    assert np.array_equal(w.center, state.center)
    assert np.array_equal(w.diameter, state.diam[60:])
    assert np.array_equal(w.group, np.zeros(40, np.int64))
    assert np.allclose(wall_positions(w, [0.37]), state.pos[60:], rtol=0, atol=1e-13)
    assert np.allclose(wall_positions(w, [0.37]), drum.wall_positions(model, 0.37),
                       rtol=0, atol=1e-13)
    (sch,) = g.schedules()
    assert sch.omega(5.0) == model.omega and sch.theta(2.0) == model.omega * 2.0
    assert g.free_area == pytest.approx(math.pi * (model.radius - model.d_wall / 2) ** 2)
    assert np.all(g.contains(pos, diam))


def test_registry_knows_both_kinds():
    assert set(GEOMETRIES) >= {"drum", "couette"}
    assert isinstance(geometry_for(couette()), CouetteCell)
    assert isinstance(geometry_for(Config()), drum.DrumGeometry)


# --------------------------------------------------------------------------------- config

DEFAULT_JSON_SHA256 = "cf2cdd7db66dfa6423599842ff1a8aabc5c71b188e1e395b84d36bea6dddebea"
"""sha256 of Config().to_json() before the [geometry] table existed (main at 073d61b), which is
also the canonical config of the shipped reference ensemble pair-seed0.h5."""


def test_default_drum_json_is_unchanged():
    text = Config().to_json()
    assert hashlib.sha256(text.encode()).hexdigest() == DEFAULT_JSON_SHA256
    assert "geometry" not in json.loads(text)
    explicit = Config.from_dict({"geometry": {"kind": "drum"}})
    assert explicit == Config() and explicit.to_json() == text


def test_shipped_reference_ensemble_config_hashes_the_same():
    h5py = pytest.importorskip("h5py")
    from granchaos.ensemble_file import canonical_config
    from granchaos.reference_data import reference_ensemble

    path = reference_ensemble()
    if path is None:
        pytest.skip("no shipped reference ensemble")
    with h5py.File(path, "r") as f:
        stored = f.attrs["config"]
    assert hashlib.sha256(canonical_config(stored).encode()).hexdigest() == DEFAULT_JSON_SHA256


def test_couette_config_round_trips_through_json():
    cfg = couette(inner_omega=0.12, inner_start=0.5, inner_stop=20.0, outer_omega=-0.01,
                  gravity=0.5, small_fraction=0.4, fill_phi=0.35)
    text = cfg.to_json()
    back = Config.from_json(text)
    assert back == cfg and back.to_json() == text
    assert json.loads(text)["geometry"]["kind"] == "couette"
    # a non-default drum [model] is unaffected by the table's presence
    assert Config.from_json(text).model == Config().model


def test_reduce_cell_converts_si_once():
    cfg = couette(inner_omega=0.12, inner_start=0.5, inner_stop=20.0, gravity=4.903325)
    u = UnitSystem.from_small_disk(0.012, 6.35e-3, 1060.0, 9.80665)
    c = reduce_cell(cfg.geometry, cfg.model)
    assert c.r_inner == 0.05 / 0.012 and c.r_outer == 0.12 / 0.012
    assert c.d_wall == 1.6615e-2 / 0.012
    assert c.gravity == pytest.approx(0.5, rel=1e-15)
    (t0, t1), (w, zero) = c.inner_schedule
    assert t0 == pytest.approx(0.5 / u.time, rel=1e-15) and t1 == pytest.approx(20.0 / u.time,
                                                                                 rel=1e-15)
    assert w == pytest.approx(0.12 * u.time, rel=1e-15) and zero == 0.0
    assert c.outer_schedule == ((0.0,), (0.0,))


def test_phi_refers_to_the_area_between_the_ring_surfaces():
    geo = couette().geometry
    a, b = annulus_bounds(geo)
    assert (a, b) == (0.05 + 1.6615e-2 / 2, 0.12 - 1.6615e-2 / 2)


@pytest.mark.parametrize("fields, words", [
    ({"kind": "hexagon"}, "geometry.kind"),
    ({"kind": "drum", "phi": 0.7}, "geometry.phi is a couette field"),
    ({"r_outer": 0.05}, "geometry.r_outer"),
    ({"r_outer": 0.04}, "geometry.r_outer"),
    ({"r_outer": 0.05 + 1.6615e-2 + 0.013}, "too narrow for a large disk"),
    ({"phi": 0.0}, "geometry.phi"),
    ({"phi": 0.95}, "geometry.phi"),
    ({"phi": float("nan")}, "geometry.phi"),
    ({"fill_phi": 0.6}, "geometry.fill_phi"),
    ({"small_fraction": 1.5}, "geometry.small_fraction"),
    ({"gravity": -1.0}, "geometry.gravity"),
    ({"d_wall": 0.0}, "geometry.d_wall"),
    ({"r_inner": 0.01}, "geometry.r_inner"),
    ({"inner_start": 5.0, "inner_stop": 5.0}, "times must increase"),
    ({"outer_start": 2.0, "outer_stop": 1.0}, "geometry.outer_stop"),
    ({"inner_start": -1.0}, "geometry.inner_start"),
    ({"inner_omega": "fast"}, "geometry.inner_omega"),
    ({"radius": 1.0}, "unknown field geometry.radius"),
])
def test_bad_geometry_is_a_one_line_config_error(fields, words):
    base = {} if fields.get("kind") in ("hexagon", "drum") else dict(SMALL_CELL)
    with pytest.raises(ConfigError) as err:
        Config.from_dict({"geometry": {**base, **fields}})
    msg = str(err.value)
    assert words in msg and "\n" not in msg


def test_couette_ignores_the_drum_only_checks():
    """A cell does not fail the drum's fill-fraction check on model.n_mobile (unused there)."""
    with pytest.raises(ConfigError):
        Config.from_dict({"model": {"n_mobile": 5000}})
    cfg = Config.from_dict({"model": {"n_mobile": 5000}, "geometry": {"kind": "couette"}})
    assert geometry_for(cfg).n_mobile == 879


def test_geometry_fields_have_units():
    from granchaos.config import FIELD_UNITS

    assert set(FIELD_UNITS["geometry"]) == {f.name for f in dataclasses.fields(GeometryParams)}


def test_a_couette_config_is_never_a_silent_drum_run():
    """A cell config gives a cell (its fill, two rings), and a drum state under a cell config is
    refused in one line (it has no ring clocks)."""
    from granchaos import Simulation
    from granchaos.errors import ConfigError

    geo = {"kind": "couette", "r_inner": 0.03, "r_outer": 0.084, "d_wall": 0.012}
    cfg = Config.from_dict({"geometry": geo})
    sim = Simulation.from_seed(cfg, 0)
    assert sim.cell is not None and sim.state.n_groups == 2
    assert sim.state.n_mobile == sim.cell.n_mobile != cfg.model.n_mobile
    drum = Simulation.from_seed(Config(), 0).state
    with pytest.raises(ConfigError, match="no ring clocks") as e:
        Simulation(cfg, drum)
    assert "\n" not in str(e.value)
