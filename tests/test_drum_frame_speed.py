"""V_drum, the global speed in the frame turning with the drum (granchaos.observables).

* Kernel: a pile turning rigidly with the drum (v_i = omega z x (r_i - c)) has V_drum = 0 to
  round-off; with the drum at rest V_drum is V bit for bit.
* Every run loop (Eq. (1) with and without tangent, the k = 2 spectrum, the spring + rotation
  model) records V_drum[k] = sqrt(sum_i |v_i - omega z x (r_i - c)|^2) of its step: checked at the
  last step against NumPy from the final state (rel 1e-12: NumPy sums the ~60 terms pairwise),
  and bit for bit against kernels/integrate.drum_frame_speed, the one definition.  Recording V_drum changes no
  other output (the trajectory and V of the same run without it are those of main's
  benchmarks/bitwise_check.py, which is run separately).
* Ensemble files: a file written before V_drum existed (its V_drum datasets removed) merges with
  one that has it: V_drum_count counts only the runs that had it, their V_drum statistics are
  those of the file that had it bit for bit, the older runs' V_drum blocks are NaN rows, every
  other dataset is that of the merge of the untouched files; verify passes on the merged file.
"""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.ensemble import run_ensemble
from granchaos.ensemble_file import merge_files, read_ensemble
from granchaos.kernels.integrate import drum_frame_speed
from granchaos.units import reduce_model

SMALL = {"model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
         "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0}}
STEPS = 200


def test_rigid_rotation_has_zero_drum_frame_speed():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-5.0, 5.0, (50, 2))
    center = np.array([0.3, -0.2])
    omega = -0.017
    rel = pos - center
    vel = omega * np.stack([-rel[:, 1], rel[:, 0]], axis=1)
    v2 = float((vel ** 2).sum())
    assert drum_frame_speed(pos, vel, 50, center, omega, v2) < 1e-15 * np.sqrt(v2) * 50
    vel2 = vel + rng.normal(0.0, 1e-3, vel.shape)
    expect = np.sqrt(((vel2 - vel) ** 2).sum())
    got = drum_frame_speed(pos, vel2, 50, center, omega, float((vel2 ** 2).sum()))
    assert got == pytest.approx(expect, rel=1e-12)
    assert drum_frame_speed(pos, vel2, 50, center, 0.0, v2) == np.sqrt(v2)


def _drum_frame_speed_si(sim) -> float:
    s, model = sim.state, sim.model
    n = s.n_mobile
    rel = s.pos[:n] - s.center
    u = s.vel[:n] - model.omega * np.stack([-rel[:, 1], rel[:, 0]], axis=1)
    return float(model.units.to_si(np.sqrt((u ** 2).sum()), "velocity"))


@pytest.fixture(scope="module")
def settled():
    sim = Simulation.from_seed(Config.from_dict(SMALL), 5)
    sim.settle()
    return sim


MODELS = {"eq1": ({}, {}), "eq1+tangent": ({}, {"perturb": True}),
          "spectrum k=2": ({}, {"perturb": True, "lyapunov": {"vectors": 2}}),
          "spring+rotation": ({"friction": "spring", "rotation": True}, {"perturb": True})}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_loop_records_the_drum_frame_speed(settled, name):
    model, extra = MODELS[name]
    d = {**SMALL, "model": {**SMALL["model"], **model}}
    if "lyapunov" in extra:
        d["lyapunov"] = extra["lyapunov"]
    cfg = Config.from_dict(d)
    if "friction" in model:  # its state carries spins and spring history: settled of its own
        sim = Simulation.from_seed(cfg, 5)
        sim.settle()
    else:
        sim = Simulation(cfg, settled.state.copy(), settled.seed)
    if extra.get("perturb"):
        sim.init_perturbation()
    rec = sim.run(steps=STEPS)
    assert rec.V_drum.shape == rec.V.shape and np.isfinite(rec.V_drum).all()
    assert rec.V_drum[-1] == pytest.approx(_drum_frame_speed_si(sim), rel=1e-12)
    # each loop's fused sum is the kernels' one definition, bit for bit
    st = sim.state
    v2 = float((st.vel[:st.n_mobile] ** 2).sum())
    exact = drum_frame_speed(st.pos, st.vel, st.n_mobile, st.center, sim.model.omega, v2)
    assert rec.V_drum[-1] == sim.model.units.to_si(exact, "velocity")
    # the pile is nearly at rest in the drum frame, not in the lab frame
    assert rec.V_drum[-1] < rec.V[-1]
    rest = sim.run(steps=20, rotating=False)
    assert np.array_equal(rest.V_drum, rest.V)


BIN = 0.01  # s


def _strip_drum_frame_speed(path) -> None:
    """Make `path` look like a file written before V_drum existed."""
    with h5py.File(path, "r+") as f:
        for name in ("onset", "decay"):
            g = f[name]
            for suffix in ("mean", "var", "m2", "count"):
                del g[f"V_drum_{suffix}"]
            del g["blocks"]["V_drum"]
            held = [q for q in json.loads(g.attrs["observables"]) if q != "V_drum"]
            g.attrs["observables"] = json.dumps(held)


def _datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
    return out


def test_a_file_from_before_v_drum_merges_with_one_that_has_it(tmp_path, capsys):
    from conftest import SMALL_ENSEMBLE
    from granchaos.cli import main as cli_main

    cfg = Config.from_dict(SMALL_ENSEMBLE)
    old, new = tmp_path / "old.h5", tmp_path / "new.h5"
    run_ensemble("pair", cfg, 3, 2, old, scheduler="serial", bin_s=BIN, progress=False)
    run_ensemble("pair", cfg, 3, 2, new, first=2, scheduler="serial", bin_s=BIN, progress=False)
    both = tmp_path / "both.h5"
    assert cli_main(["ensemble", "merge", str(old), str(new), "--out", str(both)]) == 0
    _strip_drum_frame_speed(old)
    mixed = tmp_path / "mixed.h5"
    assert cli_main(["ensemble", "merge", str(old), str(new), "--out", str(mixed)]) == 0
    a, b, n = _datasets(mixed), _datasets(both), _datasets(new)
    for key in b:
        if "V_drum" not in key:
            assert np.array_equal(a[key], b[key], equal_nan=a[key].dtype.kind == "f"), key
    for name in ("onset", "decay"):
        assert np.all(a[f"{name}/V_drum_count"] == 2) and np.all(b[f"{name}/V_drum_count"] == 4)
        for suffix in ("mean", "var", "m2"):
            assert np.array_equal(a[f"{name}/V_drum_{suffix}"], n[f"{name}/V_drum_{suffix}"])
        rows = a[f"{name}/blocks/V_drum"]
        assert np.isnan(rows[:2]).all() and np.array_equal(rows[2:], b[f"{name}/blocks/V_drum"][2:])
    ens = read_ensemble(mixed)
    assert np.isnan(ens.records["onset"].blocks["V_drum"][:2]).all()
    assert np.array_equal(ens.records["onset"].blocks["V_drum"][2:], b["onset/blocks/V_drum"][2:])
    stripped = read_ensemble(old).records["onset"]  # no blocks/V_drum: NaN rows of the blocks' shape
    assert stripped.blocks["V_drum"].shape == stripped.block_V.shape
    assert np.isnan(stripped.blocks["V_drum"]).all()
    from granchaos.ensemble_file import stored_block_rows
    assert "V_drum" not in stored_block_rows(old)[0]["onset"]      # runs from before V_drum
    assert np.array_equal(stored_block_rows(new)[2]["onset"]["V_drum"], n["onset/blocks/V_drum"][0])
    assert ens.records["onset"].extra["V_drum"]["count"].max() == 2
    from granchaos.sweep_report import speed_scale
    omega = reduce_model(cfg.model).omega  # reduced; only |omega| enters V_rigid, unused here
    scale = speed_scale(ens, omega)
    assert scale["V_drum_runs"] == 2
    onset = ens.records["onset"]
    early = (onset.t - onset.t[0]) < 0.5
    assert scale["V_drum_start_m_per_s"] == pytest.approx(
        np.nanmean(onset.extra["V_drum"]["mean"][early]), rel=1e-12)
    # the pile turns nearly rigidly with the drum at the record's start: slow in the drum frame
    assert scale["V_drum_start_m_per_s"] < 0.5 * scale["V_start_m_per_s"]
    assert speed_scale(read_ensemble(old), omega)["V_drum_start_m_per_s"] is None
    for index in ("0", "3"):  # a run from before V_drum, and one with it: both verify
        assert cli_main(["ensemble", "verify", str(mixed), "--index", index]) == 0
    capsys.readouterr()
