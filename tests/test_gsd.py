"""GSD trajectories (src/granchaos/formats/gsd.py) read by the real readers, restarts bit for bit.

The readers: the gsd package's own hoomd reader (what HOOMD-blue, OVITO's Python module and freud
use to load GSD), MDAnalysis's GSD reader, and freud's box.  The small drum of test_formats.py
(60 disks, period 30 s) keeps every test to seconds.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from granchaos import Simulation
from granchaos.errors import GranchaosError
from granchaos.formats.lammps import export_trajectory, read_any_trajectory
from granchaos.formats.gsd import (TYPES, GSDWriter, parse_frame_spec, read_gsd_trajectory,
                                  simulation_from_gsd)
from granchaos.formats.run_file import load_state, save_state
from granchaos.formats.h5md import SPECIES, perturbation_weights, read_trajectory

from test_formats import small_config

import gsd.hoomd as gsd_hoomd  # noqa: E402 (a dependency of granchaos)

K = 200  # steps between frames


@pytest.fixture(scope="module")
def pile_path(tmp_path_factory):
    sim = Simulation.from_seed(small_config(), 3)
    sim.settle()
    path = tmp_path_factory.mktemp("gsd") / "pile.h5"
    save_state(path, sim)
    return path


def _run(sim, path, frames: int):
    """`frames` frames K steps apart after the first, lambda and V observed by the writer."""
    with GSDWriter(path, sim, K * sim.config.model.dt) as w:
        w.write(sim)
        rec = sim.run(steps=K * frames, writers=[w])
    return rec


def test_gsd_frames_are_the_engine_state_in_every_reader(pile_path, tmp_path):
    sim = load_state(pile_path)
    sim.init_perturbation()
    path = tmp_path / "t.gsd"
    states, weights = [], []

    class Spy:  # the engine state at each frame, taken by a second writer
        period_steps = K

        def write(self, s):
            states.append((s.state.step, s.state.pos.copy(), s.state.vel.copy(), s.state.theta))
            weights.append(perturbation_weights(s))

    with GSDWriter(path, sim, K * sim.config.model.dt) as w:
        w.write(sim)
        rec = sim.run(steps=3 * K, writers=[w, Spy()])
    with gsd_hoomd.open(str(path), "r") as traj:
        assert len(traj) == 4
        for k, f in enumerate(traj[1:]):
            step, pos, vel, theta = states[k]
            assert f.configuration.step == step and f.configuration.dimensions == 2
            assert f.particles.position.dtype == np.float64
            assert np.array_equal(f.particles.position[:, :2], pos)
            assert np.array_equal(f.particles.velocity[:, :2], vel)
            assert np.all(f.particles.position[:, 2] == 0)
            assert np.array_equal(f.log["particles/lyapunov_weight"], weights[k])
            assert f.log["granchaos/drum_angle"][0] == theta
            # log/ lambda and V are the record's values at the frame's step (SI)
            assert f.log["granchaos/lambda"][0] == rec.lam[(k + 1) * K - 1]
            assert f.log["granchaos/V"][0] == rec.V[(k + 1) * K - 1]
        f0 = traj[0]
        assert f0.particles.types == TYPES == ["small", "large", "wall"]
        assert (np.asarray(f0.particles.typeid) == SPECIES["wall"]).sum() == 150
        assert np.isnan(f0.log["granchaos/lambda"][0])
        side = f0.configuration.box[0]
        assert np.abs(f0.particles.position[:, :2]).max() < side / 2  # the drum is in the box
        np.testing.assert_allclose(f0.particles.mass, f0.particles.diameter**2, rtol=0)
    # MDAnalysis's GSD reader (float32 coordinates, as all its readers): the same frames
    import MDAnalysis as mda  # the test extra
    u = mda.Universe(str(path))
    assert len(u.trajectory) == 4 and len(u.atoms) == pos.shape[0]
    for k, ts in enumerate(u.trajectory[1:]):
        assert ts.data["step"] == states[k][0]
        assert np.array_equal(ts.positions[:, :2], states[k][1].astype(np.float32))
    # freud's box from the GSD box: every disk inside it, no wrapping needed
    import freud  # the test extra
    box = freud.box.Box.from_box(f0.configuration.box, dimensions=2)
    assert box.is2D
    xyz = f0.particles.position
    assert np.array_equal(box.get_images(xyz), np.zeros_like(xyz, dtype=np.int32))


def test_restart_from_a_gsd_frame_continues_bitwise(pile_path, tmp_path):
    """Frame 1 of a run (state, Verlet list, tangent vector) continued for 2 K steps equals the
    uninterrupted run: positions, velocities, lambda(t) and V(t) bit for bit."""
    a = load_state(pile_path)
    a.init_perturbation()
    rec_a = _run(a, tmp_path / "a.gsd", 3)
    b = simulation_from_gsd(tmp_path / "a.gsd", 1)
    assert b.tangent is not None and b.state.step == a.state.step - 2 * K
    rec_b = b.run(steps=2 * K)
    assert np.array_equal(a.state.pos, b.state.pos) and np.array_equal(a.state.vel, b.state.vel)
    assert a.state.theta == b.state.theta
    assert np.array_equal(rec_a.lam[K:], rec_b.lam)
    assert np.array_equal(rec_a.V[K:], rec_b.V)
    assert b.config == a.config and b.seed.entropy == a.seed.entropy


def test_export_between_gsd_h5md_xyz_and_lammps_dump(pile_path, tmp_path):
    sim = load_state(pile_path)
    sim.init_perturbation()
    _run(sim, tmp_path / "t.gsd", 2)
    g = read_gsd_trajectory(tmp_path / "t.gsd")
    assert export_trajectory(tmp_path / "t.gsd", "h5md", tmp_path / "t.h5md") == 3
    h = read_trajectory(tmp_path / "t.h5md")
    assert np.array_equal(h.step, g.step) and np.array_equal(h.time, g.time)
    # H5MD stores nm: back in metres within an ulp
    np.testing.assert_allclose(h.positions, g.positions, rtol=2.3e-16, atol=0)
    assert np.array_equal(h.velocities, g.velocities) and np.array_equal(h.weights, g.weights)
    assert np.array_equal(h.species, g.species)
    # and back to GSD: reduced units again to rounding
    assert export_trajectory(tmp_path / "t.h5md", "gsd", tmp_path / "back.gsd") == 3
    back = read_any_trajectory(tmp_path / "back.gsd")
    np.testing.assert_allclose(back.positions, g.positions, rtol=1e-15, atol=0)
    np.testing.assert_allclose(back.velocities, g.velocities, rtol=1e-15, atol=1e-300)
    for fmt in ("xyz", "lammps-dump"):
        assert export_trajectory(tmp_path / "t.gsd", fmt, tmp_path / f"t.{fmt}") == 3
    assert (tmp_path / "t.xyz").read_text().count("Properties=") == 3


def test_frame_spec():
    assert parse_frame_spec("run/t.gsd:3") == ("run/t.gsd", 3)
    assert parse_frame_spec("t.gsd:-2") == ("t.gsd", -2)
    assert parse_frame_spec("t.gsd") == ("t.gsd", -1)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "granchaos.cli", *map(str, args)],
                          capture_output=True, text=True)


def test_sigint_then_restart_from_gsd_equals_the_uninterrupted_run(pile_path, tmp_path):
    """`granchaos run --trajectory t.gsd` stopped by a real SIGINT holds complete frames; `run
    --from-gsd t.gsd` continues from the last and its frames are the uninterrupted run's."""
    every = K * small_config().model.dt
    traj = tmp_path / "t.gsd"
    cmd = [sys.executable, "-m", "granchaos.cli", "run", "--from-state", str(pile_path),
           "--duration", "60", "--trajectory", str(traj), "--every", repr(every),
           "--out", str(tmp_path / "run.h5"), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen, deadline = 0, time.monotonic() + 120
    while seen < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        try:
            with gsd_hoomd.open(str(traj), "r") as t:  # read while the run writes
                seen = len(t)
        except Exception:
            seen = 0
    assert proc.poll() is None and seen >= 3, proc.stderr.read() if proc.poll() else seen
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "complete frames" in err and "Traceback" not in err, err
    cut = read_gsd_trajectory(traj)
    assert cut.n_frames >= seen
    r = _cli("run", "--from-gsd", f"{traj}:-1", "--duration", repr(2 * every), "--trajectory",
             tmp_path / "rest.gsd", "--every", repr(every), "--out", tmp_path / "rest.h5", "--quiet")
    assert r.returncode == 0, r.stderr
    rest = read_gsd_trajectory(tmp_path / "rest.gsd")
    # the uninterrupted run, in the library
    ref = load_state(pile_path)
    ref.init_perturbation()
    _run(ref, tmp_path / "ref.gsd", cut.n_frames + 1)
    full = read_gsd_trajectory(tmp_path / "ref.gsd")
    assert np.array_equal(full.step[: cut.n_frames], cut.step)
    assert np.array_equal(full.positions[: cut.n_frames], cut.positions)
    assert np.array_equal(full.step[cut.n_frames - 1:], rest.step)
    assert np.array_equal(full.positions[cut.n_frames - 1:], rest.positions)
    assert np.array_equal(full.velocities[cut.n_frames - 1:], rest.velocities)
    assert np.array_equal(full.weights[cut.n_frames - 1:], rest.weights)


@pytest.mark.parametrize("case", ["not_granchaos", "frame_out_of_range", "with_config"])
def test_from_gsd_mistakes_are_one_line_errors(case, pile_path, tmp_path):
    path = tmp_path / "t.gsd"
    if case == "not_granchaos":
        with gsd_hoomd.open(str(path), "w") as fh:
            f = gsd_hoomd.Frame()
            f.particles.N = 1
            f.particles.position = [[0.0, 0.0, 0.0]]
            fh.append(f)
        args = ["--from-gsd", path]
    else:
        sim = load_state(pile_path)
        sim.init_perturbation()
        _run(sim, path, 1)
        if case == "frame_out_of_range":
            args = ["--from-gsd", f"{path}:7"]
        else:
            cfg = tmp_path / "c.toml"
            cfg.write_text("[model]\nperiod = 30.0\n")
            args = ["--from-gsd", path, "--config", cfg]
    r = _cli("run", *args, "--duration", "0.01", "--out", tmp_path / "o.h5")
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_ovito_reads_the_gsd_trajectory(pile_path, tmp_path):
    """OVITO's GSD importer (optional extra `viz`): every frame, positions to float32 rounding
    at worst (OVITO may keep them in single precision)."""
    ovito_io = pytest.importorskip("ovito.io")
    sim = load_state(pile_path)
    sim.init_perturbation()
    _run(sim, tmp_path / "t.gsd", 2)
    g = read_gsd_trajectory(tmp_path / "t.gsd")
    pipe = ovito_io.import_file(str(tmp_path / "t.gsd"))
    assert pipe.source.num_frames == 3
    xy = np.asarray(pipe.compute(2).particles.positions)[:, :2] * g.length_m
    np.testing.assert_allclose(xy, g.positions[2], rtol=2**-23, atol=0)


def test_a_damaged_gsd_file_is_named_by_every_read_and_by_verify(pile_path, tmp_path, capsys):
    """GSD has no checksums: the writer leaves PATH.sha256 when it closes the file; every read
    and `ensemble verify --integrity` check it, and one changed byte is a one-line error."""
    from granchaos.cli import main as cli_main
    from granchaos.formats.gsd import read_gsd_trajectory
    from granchaos.integrity import digest_path

    sim = load_state(pile_path)
    path = tmp_path / "d.gsd"
    _run(sim, path, 2)
    assert digest_path(path).read_text().split()[1] == "d.gsd"
    assert cli_main(["ensemble", "verify", str(path), "--integrity"]) == 0
    assert "intact" in capsys.readouterr().out
    assert read_gsd_trajectory(path).n_frames == 3
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0x01  # one bit inside the frame data
    path.write_bytes(bytes(raw))
    with pytest.raises(GranchaosError, match="d.gsd is damaged: its sha256 does not match"):
        read_gsd_trajectory(path)
    assert cli_main(["ensemble", "verify", str(path), "--integrity"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "damaged" in err
    digest_path(path).unlink()  # a file without its digest is read, unchecked, and said so
    assert cli_main(["ensemble", "verify", str(path), "--integrity"]) == 1
    assert "cannot be checked" in capsys.readouterr().out
