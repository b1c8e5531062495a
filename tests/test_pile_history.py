"""Spring-friction piles between codes (issue 25 item 5): a LAMMPS data file cannot hold the
per-contact spring xi, and granchaos says so; its state file and GSD frames keep it bit for bit."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from granchaos.formats.lammps import simulation_from_lammps_data
from granchaos.formats.gsd import GSDWriter, simulation_from_gsd
from granchaos.formats.run_file import load_state

SPRING_PILE = "[model]\nn_mobile = 60\nperiod = 30.0\nfriction = \"spring\"\n" \
              "[settle]\nspeed = 2e-3\nhold = 0.1\n"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "granchaos.cli", *map(str, args)],
                          capture_output=True, text=True)


@pytest.fixture(scope="module")
def spring_pile(tmp_path_factory):
    d = tmp_path_factory.mktemp("spring")
    cfg = d / "spring.toml"
    cfg.write_text(SPRING_PILE)
    r = _cli("settle", "--config", cfg, "--seed", 3, "--out", d / "pile.h5", "--lammps-data",
             d / "pile.data", "--quiet")
    assert r.returncode == 0, r.stderr
    return d, r.stdout


def test_settle_lammps_data_says_the_history_is_not_in_it(spring_pile):
    d, stdout = spring_pile
    notes = [ln for ln in stdout.splitlines() if ln.startswith("note:")]
    assert len(notes) == 1
    note = notes[0]
    assert "holds no contact history" in note and "xi = 0" in note
    assert "--out STATE.h5" in note and "--from-gsd" in note and "docs/formats.md" in note
    loaded = int(note.split("of the ")[1].split()[0])
    state = load_state(d / "pile.h5").state
    touching = np.any(state.history[: state.npairs] != 0, axis=1).sum()
    assert loaded == touching > 0  # the count it names is the springs the state file keeps


def test_the_data_file_loses_xi_and_the_state_file_and_gsd_keep_it(spring_pile, tmp_path):
    d, _ = spring_pile
    kept = load_state(d / "pile.h5")
    lost = simulation_from_lammps_data(d / "pile.data")
    assert np.array_equal(kept.state.pos, lost.state.pos)
    assert lost.state.history is None or not np.any(lost.state.history)
    # a GSD frame keeps the springs bit for bit, rows aligned with the stored pair list
    with GSDWriter(tmp_path / "p.gsd", kept, 1.0) as w:
        w.write(kept)
    back = simulation_from_gsd(tmp_path / "p.gsd", 0).state
    n = kept.state.npairs
    assert back.npairs == n
    assert np.array_equal(back.pairs[:n], kept.state.pairs[:n])
    assert np.array_equal(back.history[:n], kept.state.history[:n])


def test_run_from_lammps_data_of_a_spring_pile_says_it_starts_with_xi_zero(spring_pile, tmp_path):
    d, _ = spring_pile
    r = _cli("run", "--from-lammps-data", d / "pile.data", "--duration", "0.001", "--out",
             tmp_path / "run.h5", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "starts with ξ = 0 at every contact" in r.stdout
    # from the state file the springs are kept: no note
    r = _cli("run", "--from-state", d / "pile.h5", "--duration", "0.001", "--out",
             tmp_path / "run2.h5", "--quiet")
    assert r.returncode == 0 and "ξ" not in r.stdout, r.stderr
