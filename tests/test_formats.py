"""Trajectories and configurations in standard formats, read by the real tools.

H5MD (src/granchaos/formats/h5md.py) read by MDAnalysis; LAMMPS data files and dumps and extended
XYZ (src/granchaos/formats/lammps.py) read by LAMMPS and OVITO.  A small drum (60 disks in the Table 1
drum, period 30 s so the walls move 0.27 d_s in 1000 steps) keeps every test to seconds.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.config import ModelParams, SettleParams
from granchaos.formats.lammps import (export_trajectory, read_lammps_data, simulation_from_lammps_data,
                               write_lammps_data)
from granchaos.stepping import advance
from granchaos.formats.run_file import load_state, save_state
from granchaos.formats.h5md import SPECIES, H5MDWriter, perturbation_weights, read_trajectory

from conftest import needs_lmp

STEPS = 1000


def small_config() -> Config:
    return Config(model=ModelParams(n_mobile=60, period=30.0),
                  settle=SettleParams(speed=2e-3, hold=0.1))


@pytest.fixture(scope="module")
def pile_path(tmp_path_factory):
    """The small drum, filled from seed 3 and settled (drum at rest), saved once."""
    sim = Simulation.from_seed(small_config(), 3)
    sim.settle()
    path = tmp_path_factory.mktemp("formats") / "pile.h5"
    save_state(path, sim)
    return path


@pytest.fixture
def pile(pile_path):
    return load_state(pile_path)


@pytest.fixture
def turning(pile):
    """The pile after 300 steps of rotation: theta != 0, walls and disks moving."""
    advance(pile.state, pile.model, 300, pile.model.omega)
    return pile


def _run_with_trajectory(sim, path, every_s):
    sim.init_perturbation()
    with H5MDWriter(path, sim, every_s) as traj:
        traj.write(sim)
        rec = sim.run(steps=STEPS, writers=[traj])
    return rec


# ----------------------------------------------------------------------------------------------
# H5MD
# ----------------------------------------------------------------------------------------------


def test_trajectory_frames_are_the_states_and_leave_the_run_bitwise_unchanged(pile_path, tmp_path):
    a, b = load_state(pile_path), load_state(pile_path)
    every = 250 * a.config.model.dt  # 4 frames after the first
    rec_a = _run_with_trajectory(a, tmp_path / "t.h5md", every)
    b.init_perturbation()
    rec_b = b.run(steps=STEPS)
    assert np.array_equal(a.state.pos, b.state.pos) and np.array_equal(a.state.vel, b.state.vel)
    assert np.array_equal(rec_a.lam, rec_b.lam, equal_nan=True)
    tr = read_trajectory(tmp_path / "t.h5md")
    start = b.state.step - STEPS
    assert tr.step.tolist() == [start + 250 * k for k in range(5)]
    np.testing.assert_allclose(tr.time, tr.step * a.config.model.dt, rtol=1e-15)
    u = a.model.units
    # lengths are stored in nm: metres again within an ulp (1e9 x then / 1e9)
    np.testing.assert_allclose(tr.positions[-1], u.to_si(a.state.pos, "length"), rtol=2.3e-16,
                               atol=0)
    assert np.array_equal(tr.velocities[-1], u.to_si(a.state.vel, "velocity"))
    assert np.array_equal(tr.weights[-1], perturbation_weights(a))
    np.testing.assert_allclose(tr.weights.sum(axis=1), 1.0, rtol=1e-14)
    assert np.all(tr.weights[:, tr.is_wall] == 0) and np.all(tr.weights[:, ~tr.is_wall] >= 0)
    assert np.all(np.diff(tr.drum_angle) < 0)  # clockwise
    assert tr.drum_angle[-1] == a.state.theta


def test_h5md_layout(turning, tmp_path):
    path = tmp_path / "t.h5md"
    _run_with_trajectory(turning, path, 0.01)
    with h5py.File(path, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "granchaos"
        assert f["h5md/author"].attrs["name"]
        part = f["particles/trajectory"]
        assert part["box"].attrs["dimension"] == 3
        assert [b.decode() for b in part["box"].attrs["boundary"]] == ["none"] * 3
        for name, unit in [("position", "nm"), ("velocity", "m s-1"), ("box/edges", "nm")]:
            assert part[name]["value"].attrs["unit"] == unit
            assert part[name]["step"] == part["position/step"]  # hard links: the same dataset
            assert part[name]["time"] == part["position/time"]
        assert part["position/time"].attrs["unit"] == "s"
        assert part["radius"].attrs["unit"] == "nm" and part["mass"].attrs["unit"] == "kg"
        assert f["observables/drum_angle/value"].attrs["unit"] == "rad"
        assert h5py.check_enum_dtype(part["species"].dtype) == SPECIES
        species = part["species"][()]
        assert (species == SPECIES["wall"]).sum() == 150
        assert (species == SPECIES["small"]).sum() == 30 and (species == SPECIES["large"]).sum() == 30
        assert np.all(part["position/value"][:, :, 2] == 0)
        cfg = json.loads(f["parameters"].attrs["config"])
        assert cfg["model"]["n_mobile"] == 60
        assert f["parameters"].attrs["git_commit"]


@pytest.mark.filterwarnings("ignore:there is no reference attributes:UserWarning")
def test_mdanalysis_reads_the_h5md_trajectory(turning, tmp_path):
    """`mda.Universe(path)` as it is, no patching: lengths in nm, velocities in m s-1 and times
    in s, which MDAnalysis converts to its own units (Angstrom, Angstrom/ps, ps).  Its
    coordinates are float32 and it converts units in float32: two roundings of 2^-24 each, so
    the values agree to 2^-22."""
    import MDAnalysis as mda  # the test extra

    path = tmp_path / "t.h5md"
    _run_with_trajectory(turning, path, 0.01)
    tr = read_trajectory(path)
    u = mda.Universe(str(path))
    assert len(u.trajectory) == tr.n_frames == 5 and len(u.atoms) == tr.positions.shape[1]
    ANGSTROM, PS = 1e-10, 1e-12  # m, s
    for k, ts in enumerate(u.trajectory):
        np.testing.assert_allclose(ts.time * PS, tr.time[k], rtol=1e-15)
        assert ts.data["step"] == tr.step[k] and ts.data["drum_angle"] == tr.drum_angle[k]
        np.testing.assert_allclose(ts.positions[:, :2] * ANGSTROM, tr.positions[k], rtol=2**-22,
                                   atol=0)
        np.testing.assert_allclose(ts.velocities[:, :2] * (ANGSTROM / PS), tr.velocities[k],
                                   rtol=2**-22, atol=0)
        assert np.all(ts.positions[:, 2] == 0)
        np.testing.assert_allclose(ts.dimensions[:3] * ANGSTROM, tr.edges[k], rtol=2**-22)


def test_sigint_leaves_every_complete_frame(pile_path, tmp_path):
    """`granchaos run --trajectory`, interrupted with SIGINT after a few frames: exit 130, a valid
    H5MD file, readable while running, whose frames equal an uninterrupted run's."""
    data = tmp_path / "pile.data"
    write_lammps_data(data, load_state(pile_path))
    traj = tmp_path / "t.h5md"
    every = 200 * small_config().model.dt
    cmd = [sys.executable, "-m", "granchaos.cli", "run", "--from-lammps-data", str(data),
           "--duration", "60", "--trajectory", str(traj), "--every", repr(every),
           "--out", str(tmp_path / "run.h5"), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = 0
    deadline = time.monotonic() + 120
    while seen < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if traj.exists():
            try:
                seen = read_trajectory(traj).n_frames  # read while the run writes (SWMR)
            except Exception:
                seen = 0
    assert proc.poll() is None and seen >= 3, proc.stderr.read() if proc.poll() else seen
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "complete frames" in err and "Traceback" not in err
    assert not (tmp_path / "run.h5").exists()
    tr = read_trajectory(traj)
    with h5py.File(traj, "r") as f:  # every dataset trimmed to the same number of frames
        part = f["particles/trajectory"]
        lengths = {part[n].shape[0] for n in ("position/step", "position/value", "velocity/value",
                                               "box/edges/value", "lyapunov_weight/value")}
        assert lengths == {tr.n_frames}
    assert tr.n_frames >= seen
    # the same frames, uninterrupted
    ref = simulation_from_lammps_data(data)
    ref_path = tmp_path / "ref.h5md"
    ref.init_perturbation()
    with H5MDWriter(ref_path, ref, every) as w:
        w.write(ref)
        ref.run(steps=200 * (tr.n_frames - 1), writers=[w])
    full = read_trajectory(ref_path)
    assert full.n_frames == tr.n_frames
    assert np.array_equal(full.step, tr.step)
    assert np.array_equal(full.positions, tr.positions)
    assert np.array_equal(full.velocities, tr.velocities)
    assert np.array_equal(full.weights, tr.weights)


# ----------------------------------------------------------------------------------------------
# LAMMPS data files
# ----------------------------------------------------------------------------------------------


def test_lammps_data_round_trip_is_bitwise(turning, tmp_path):
    path = tmp_path / "pile.data"
    write_lammps_data(path, turning)
    back = simulation_from_lammps_data(path)
    s, r = turning.state, back.state
    assert s.theta != 0 and s.omega != 0
    for name in ("pos", "vel", "diam", "is_wall", "inv_mass"):
        assert np.array_equal(getattr(s, name), getattr(r, name)), name
    assert (r.theta, r.omega, r.step, r.n_mobile) == (s.theta, s.omega, s.step, s.n_mobile)
    assert back.config == turning.config
    assert back.seed.entropy == turning.seed.entropy
    assert tuple(back.seed.spawn_key) == tuple(turning.seed.spawn_key)
    data = read_lammps_data(path)
    assert data.types.tolist() == list(lammps_types(turning))


def lammps_types(sim):
    """LAMMPS atom types of a state: 1 small, 2 large, 3 wall."""
    d = sim.state.diam
    return np.where(sim.state.is_wall == 1, 3, np.where(d > 1.0, 2, 1))


@pytest.mark.lammps
@needs_lmp
def test_lammps_reads_the_data_file_and_granchaos_reads_lammps_write_data(turning, tmp_path):
    from peers import lammps as lmp

    path, rewritten = tmp_path / "pile.data", tmp_path / "lammps.data"
    write_lammps_data(path, turning)
    s = turning.state
    got = lmp.lammps_read_data_dump(path, s.n_disks, rewrite=rewritten)
    assert np.array_equal(got["x"], s.pos) and np.array_equal(got["v"], s.vel)
    assert np.all(got["z"] == 0) and np.all(got["vz"] == 0)
    assert np.array_equal(got["radius"], 0.5 * s.diam)
    np.testing.assert_allclose(got["mass"], s.diam**2, rtol=1e-15)  # (d/d_s)^2 m_s from density
    assert np.array_equal(got["type"], lammps_types(turning))
    # LAMMPS's own write_data (no granchaos header): the drum is recognised from the walls
    back = simulation_from_lammps_data(rewritten, config=turning.config)
    n = s.n_mobile
    assert np.array_equal(back.state.pos[:n], s.pos[:n])
    assert np.array_equal(back.state.vel[:n], s.vel[:n])
    assert abs(back.state.theta - s.theta) < 1e-14 and abs(back.state.omega - s.omega) < 1e-14
    np.testing.assert_allclose(back.state.pos[n:], s.pos[n:], rtol=0, atol=1e-13)


@pytest.mark.lammps
@needs_lmp
def test_lammps_continuation_from_the_data_file_matches_granchaos(pile, tmp_path):
    """1000 steps of the exported settled pile with the drum turning, in LAMMPS and in granchaos
    (both start from the file: forces evaluated at its positions and velocities)."""
    from peers import lammps as lmp

    path = tmp_path / "pile.data"
    write_lammps_data(path, pile)
    sim = simulation_from_lammps_data(path)
    m = sim.model
    x0 = sim.state.pos.copy()
    xl, vl = lmp.lammps_continue_from_data(path, sim.state.n_disks, *m.contact_params, m.dt,
                                           STEPS, m.gravity, m.omega, m.skin)
    advance(sim.state, m, STEPS, m.omega)
    wall = sim.state.is_wall == 1
    assert np.abs(sim.state.pos[wall] - x0[wall]).max() > 0.1  # the walls turned
    assert np.abs(sim.state.pos[~wall] - x0[~wall]).max() > 5e-3  # and dragged the pile
    dx = np.abs(sim.state.pos - xl).max()
    dv = np.abs(sim.state.vel - vl).max() / np.abs(vl).max()
    print(f"LAMMPS continuation: max |dx| = {dx:.3g} d_s, max |dv| / max |v| = {dv:.3g}")
    assert dx <= 1e-9 and dv <= 1e-9


@pytest.mark.lammps
@needs_lmp
def test_lammps_read_dump_reads_the_exported_dump(turning, tmp_path):
    from peers import lammps as lmp

    data, traj, dump = tmp_path / "pile.data", tmp_path / "t.h5md", tmp_path / "t.dump"
    write_lammps_data(data, turning)
    _run_with_trajectory(turning, traj, 0.01)
    assert export_trajectory(traj, "lammps-dump", dump) == 5
    tr = read_trajectory(traj)
    L, T = tr.length_m, tr.time_s
    for k in (1, 4):
        got = lmp.lammps_read_data_dump(data, tr.positions.shape[1], dump, int(tr.step[k]))
        assert np.array_equal(got["x"], tr.positions[k] / L)
        assert np.array_equal(got["v"], tr.velocities[k] / (L / T))
    # and the dump's last frame is the state, to rounding of the SI round trip
    np.testing.assert_allclose(got["x"], turning.state.pos, rtol=7e-16, atol=0)  # + nm round trip


def test_ovito_reads_the_exports(turning, tmp_path):
    ovito_io = pytest.importorskip("ovito.io")
    traj = tmp_path / "t.h5md"
    _run_with_trajectory(turning, traj, 0.01)
    tr = read_trajectory(traj)
    for fmt, name, scale in (("xyz", "t.xyz", 1.0), ("lammps-dump", "t.dump", tr.length_m)):
        export_trajectory(traj, fmt, tmp_path / name)
        pipe = ovito_io.import_file(str(tmp_path / name))
        assert pipe.source.num_frames == 5
        d = pipe.compute(4)
        xy = np.asarray(d.particles.positions)[:, :2] * scale
        # OVITO's number parser is not correctly rounded: equal to an ulp or two
        np.testing.assert_allclose(xy, tr.positions[4], rtol=1e-15, atol=1e-18)
        # OVITO keeps radii in float32
        np.testing.assert_allclose(np.asarray(d.particles["Radius"], float) * scale, tr.radius,
                                   rtol=2**-23)
        np.testing.assert_allclose(np.asarray(d.particles["lyapunov_weight"]), tr.weights[4],
                                   rtol=1e-15, atol=0)


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "granchaos.cli", *map(str, args)],
                          capture_output=True, text=True)


def test_cli_settle_run_export(tmp_path):
    cfg = tmp_path / "small.toml"
    cfg.write_text("[model]\nn_mobile = 60\nperiod = 30.0\n[settle]\nspeed = 2e-3\nhold = 0.1\n")
    data = tmp_path / "pile.data"
    r = _cli("settle", "--config", cfg, "--seed", 3, "--lammps-data", data, "--quiet")
    assert r.returncode == 0, r.stderr
    traj = tmp_path / "t.h5md"
    dt = small_config().model.dt
    r = _cli("run", "--from-lammps-data", data, "--duration", repr(STEPS * dt), "--trajectory",
             traj, "--every", repr(500 * dt), "--out", tmp_path / "run.h5", "--quiet")
    assert r.returncode == 0, r.stderr
    tr = read_trajectory(traj)
    assert tr.n_frames == 3 and tr.step[-1] - tr.step[0] == STEPS
    for fmt in ("xyz", "lammps-dump"):
        r = _cli("export", traj, "--format", fmt, "--out", tmp_path / f"t.{fmt}")
        assert r.returncode == 0 and "3 frames" in r.stdout, r.stderr
    # the run started where the data file left off: same state as the library's continuation
    sim = simulation_from_lammps_data(data)
    sim.init_perturbation()
    sim.run(steps=STEPS)
    np.testing.assert_allclose(tr.positions[-1], sim.model.units.to_si(sim.state.pos, "length"),
                               rtol=2.3e-16, atol=0)


@pytest.mark.parametrize("case", ["config_with_granchaos_data", "missing", "bad_walls",
                                  "every_without_trajectory", "export_not_h5md"])
def test_cli_mistakes_are_one_line_errors(case, pile_path, tmp_path):
    data = tmp_path / "pile.data"
    write_lammps_data(data, load_state(pile_path))
    out = tmp_path / "run.h5"
    if case == "config_with_granchaos_data":
        cfg = tmp_path / "c.toml"
        cfg.write_text("[model]\nperiod = 30.0\n")
        args = ["run", "--from-lammps-data", data, "--config", cfg, "--out", out]
    elif case == "missing":
        args = ["run", "--from-lammps-data", tmp_path / "nope.data", "--out", out]
    elif case == "bad_walls":
        text = data.read_text().splitlines()
        text = [ln for ln in text if not ln.startswith("# granchaos")]  # a foreign file
        i = text.index("Atoms # sphere") + 2 + 60  # first wall
        parts = text[i].split()
        parts[4] = repr(float(parts[4]) + 1e-3)
        text[i] = " ".join(parts)
        data.write_text("\n".join(text) + "\n")
        cfg = tmp_path / "c.toml"
        cfg.write_text("[model]\nn_mobile = 60\n")
        args = ["run", "--from-lammps-data", data, "--config", cfg, "--out", out]
    elif case == "every_without_trajectory":
        args = ["run", "--from-lammps-data", data, "--every", "0.1", "--out", out]
    else:
        args = ["export", data, "--format", "xyz", "--out", tmp_path / "x.xyz"]
    r = _cli(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    if case == "bad_walls":
        assert "not the config's drum" in lines[0]
