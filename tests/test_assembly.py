"""One assembly point (issue 24, item 4): every State is built by Simulation / stepping.py.

* ``Simulation.from_arrays`` (the LAMMPS reader's route) builds from mobile-disk arrays exactly the
  state a fill builds (bit for bit in reduced units; SI input converted once, to rounding);
* ``saved_fields`` / ``state_from_fields`` (run files, GSD frames) round-trip every field bit for
  bit, and a run continued from the rebuilt state is the uninterrupted run, bit for bit;
* a seed stored as :func:`granchaos.seeds.seed_record` gives the same random stream.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.stepping import STATE_ARRAYS, STATE_CLOCKS, saved_fields, state_from_fields
from granchaos.seeds import as_seed_sequence, child_seed, seed_from_record, seed_record


def small_config(**model) -> Config:
    base = dict(n_mobile=40, n_wall=30, period=9.0)
    base.update(model)
    return Config.from_dict({"model": base, "settle": {"hold": 0.2}})


def assert_states_equal(a, b) -> None:
    """Every array and clock of two States bit for bit (pairs and history up to npairs)."""
    for name in STATE_ARRAYS + ("pos_at_build", "ncontact", "spin", "torque"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype, name
            np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8), err_msg=name)
    for name in STATE_CLOCKS:
        assert getattr(a, name) == getattr(b, name), name
    assert a.npairs == b.npairs
    np.testing.assert_array_equal(a.pairs[: a.npairs], b.pairs[: b.npairs])
    if a.history is not None:
        np.testing.assert_array_equal(a.history[: a.npairs].view(np.uint8),
                                      b.history[: b.npairs].view(np.uint8))


def test_from_arrays_in_reduced_units_is_the_fill_bit_for_bit():
    cfg = small_config()
    fill = Simulation.from_seed(cfg, 3)
    s, n = fill.state, fill.state.n_mobile
    again = Simulation.from_arrays(cfg, s.pos[:n], s.diam[:n], s.vel[:n], seed=3,
                                   units="reduced")
    assert_states_equal(fill.state, again.state)
    assert again.seed.entropy == fill.seed.entropy


def test_from_arrays_in_si_converts_once():
    """SI input (m, m/s, rad/s) reaches the reduced state within 2 ulp of the reduced input
    (one multiplication each way), and the walls turn at the given omega."""
    cfg = small_config()
    fill = Simulation.from_seed(cfg, 5)
    fill.run(steps=400, rotating=True)
    s, n, u = fill.state, fill.state.n_mobile, fill.model.units
    omega_si = fill.omega_si
    si = Simulation.from_arrays(cfg, u.to_si(s.pos[:n], "length"), u.to_si(s.diam[:n], "length"),
                                u.to_si(s.vel[:n], "velocity"), angle=s.theta, omega=omega_si)
    red = Simulation.from_arrays(cfg, s.pos[:n], s.diam[:n], s.vel[:n], angle=s.theta,
                                 omega=s.omega, units="reduced")
    for name in ("pos", "vel", "diam"):
        np.testing.assert_allclose(getattr(si.state, name), getattr(red.state, name),
                                   rtol=4.5e-16, atol=1e-300)
    assert si.state.omega == pytest.approx(fill.state.omega, rel=1e-15)
    np.testing.assert_array_equal(red.state.pos[n:], s.pos[n:])   # the walls at that angle
    np.testing.assert_array_equal(red.state.vel[n:], s.vel[n:])   # turning at that omega


def test_from_arrays_refuses_a_wrong_shape():
    cfg = small_config()
    with pytest.raises(ValueError, match=r"\(40, 2\)"):
        Simulation.from_arrays(cfg, np.zeros((39, 2)), np.ones(39))
    with pytest.raises(ValueError, match="units"):
        Simulation.from_arrays(cfg, np.zeros((40, 2)), np.ones(40), units="cgs")


@pytest.mark.parametrize("friction,rotation", [("viscous", False), ("spring", True)])
def test_saved_fields_round_trip_and_continue_bit_for_bit(friction, rotation):
    cfg = small_config(friction=friction, rotation=rotation)
    sim = Simulation.from_seed(cfg, 4)
    sim.run(steps=2500, rotating=False)
    sim.run(steps=300, rotating=True)
    fields = {k: (np.array(v) if isinstance(v, np.ndarray) else v)
              for k, v in saved_fields(sim.state).items()}
    again = Simulation.from_fields(cfg, fields, seed_record(sim.seed))
    assert_states_equal(sim.state, again.state)
    if friction == "spring":
        assert np.abs(sim.state.history[: sim.state.npairs]).max() > 0
    r0 = sim.state.n_rebuilds
    sim.run(steps=1200, rotating=True)
    again.run(steps=1200, rotating=True)
    assert sim.state.n_rebuilds > r0           # the continued runs rebuilt their lists
    assert_states_equal(sim.state, again.state)


def test_state_from_fields_allows_files_without_n_rebuilds():
    sim = Simulation.from_seed(small_config(), 2)
    fields = saved_fields(sim.state)
    fields.pop("n_rebuilds")
    state = state_from_fields(fields)
    assert state.n_rebuilds == 0
    assert_states_equal(dataclasses.replace(sim.state, n_rebuilds=0), state)


@pytest.mark.parametrize("seed", [0, 7, 2**80 + 3])
def test_seed_record_keeps_the_stream(seed):
    seq = child_seed(as_seed_sequence(seed), 11)
    back = seed_from_record(seed_record(seq))
    a = np.random.default_rng(child_seed(seq, 1)).standard_normal(64)
    b = np.random.default_rng(child_seed(back, 1)).standard_normal(64)
    np.testing.assert_array_equal(a, b)
    assert seed_record(None) is None and seed_from_record(None) is None
