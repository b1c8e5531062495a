"""Ensemble data that travels (issue 9): run ranges, binned files, merge, bin, verify, shipped data.

Tiny drums (conftest.SMALL_ENSEMBLE: 60 disks, 0.1 s records, a run takes ~0.2 s), 2-6 runs.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE, write_toml
from granchaos.cli import main as cli_main
from granchaos.config import Config
from granchaos.ensemble import run_blocks, run_ensemble, run_single
from granchaos.ensemble_file import BIN_OBSERVABLES, OBSERVABLES
from granchaos.report import read_ensemble
from granchaos.stats import block_means

SEED = 3
BIN = 0.01  # s: 10 bins per 0.1 s record at model.dt = 4e-5 s (250 steps per bin)


@pytest.fixture(scope="module")
def cfg() -> Config:
    return Config.from_dict(SMALL_ENSEMBLE)


@pytest.fixture(scope="module")
def toml(tmp_path_factory):
    return write_toml(tmp_path_factory.mktemp("cfg") / "small.toml", SMALL_ENSEMBLE)


@pytest.fixture(scope="module")
def runs(cfg):
    """Runs 0..3 of ensemble SEED computed alone (the truth every file is checked against)."""
    return {i: run_single("pair", cfg, SEED, i) for i in range(4)}


def _bin_truth(runs, indices, name, q):
    """(runs, bins) array of each run's bin averages of observable q, from its per-step series."""
    steps = round(BIN / 4e-5)
    return np.stack([block_means(np.asarray(getattr(runs[i].records[name], OBSERVABLES[q].attr),
                                            float), steps) for i in indices])


def test_first_and_bin_store_runs_of_the_range_binned(cfg, toml, runs, tmp_path, capsys):
    """`ensemble pair --first 2 --runs 2 --bin 0.01`: runs 2 and 3 of the seed, their blocks bit for
    bit, per-bin mean/variance/count over runs of each run's bin averages, provenance stored."""
    out = tmp_path / "b.h5"
    argv = ["ensemble", "pair", "--first", "2", "--runs", "2", "--bin", str(BIN), "--seed", str(SEED),
            "--config", str(toml), "--out", str(out), "--scheduler", "serial", "--quiet"]
    assert cli_main(argv) == 0
    capsys.readouterr()
    ens = read_ensemble(out)
    assert list(ens.runs_done) == [2, 3] and ens.n_runs_requested == 2
    with h5py.File(out, "r") as f:
        assert f.attrs["sampling"] == "bin" and f.attrs["bin_width"] == pytest.approx(BIN, rel=1e-12)
        assert f.attrs["first_run"] == 2 and b"--first 2" in f.attrs["command"]
        for name in ("onset", "decay"):
            g = f[name]
            assert g.attrs["sampling"] == "bin" and g.attrs["steps_per_bin"] == 250
            assert g.attrs["dt"] == pytest.approx(BIN, rel=1e-12) and g["t"].shape == (10,)
            assert np.allclose(g.attrs["bin_edges"], BIN * np.arange(11), atol=1e-15)
            for q in BIN_OBSERVABLES:
                truth = _bin_truth(runs, [2, 3], name, q)
                ok = np.isfinite(truth)
                n = ok.sum(axis=0)
                mean = np.where(ok, truth, 0).sum(axis=0) / np.maximum(n, 1)
                var = np.where(ok, (truth - mean) ** 2, 0).sum(axis=0) / np.maximum(n, 1)
                scale = np.abs(mean) + np.sqrt(var) + 1e-300
                assert np.all(np.abs(g[f"{q}_mean"][()] - mean) <= 1e-12 * scale), (name, q)
                assert np.all(np.abs(g[f"{q}_var"][()] - var) <= 1e-12 * scale ** 2), (name, q)
                assert g[f"{q}_mean"].attrs["units"] == OBSERVABLES[q].unit
                count = g["lambda_count" if q == "lambda" else "count"][()]
                assert np.array_equal(count, n)
            # bin times are the mean times of their steps; blocks bit for bit as run alone
            t_steps = runs[2].records[name].t
            assert np.allclose(g["t"][()], block_means(t_steps, 250), rtol=0, atol=1e-12)
    for i in (2, 3):
        alone = run_blocks(runs[i], cfg)
        for name, rec in ens.records.items():
            row = int(np.nonzero(rec.block_run_index == i)[0][0])
            assert np.array_equal(alone[name]["lambda"], rec.block_lambda[row], equal_nan=True)
            assert np.array_equal(alone[name]["V"], rec.block_V[row], equal_nan=True)


def test_binned_resume_continues_bit_for_bit(cfg, tmp_path):
    """A binned ensemble stopped after one batch and resumed equals the uninterrupted one exactly."""
    whole, parts = tmp_path / "whole.h5", tmp_path / "parts.h5"
    run_ensemble("pair", cfg, SEED, 3, whole, scheduler="serial", batch_size=1, bin_s=BIN,
                 progress=False)
    prog = run_ensemble("pair", cfg, SEED, 3, parts, scheduler="serial", batch_size=1, bin_s=BIN,
                        max_batches=1, progress=False)
    assert prog.interrupted and prog.runs_done == 1
    prog = run_ensemble("pair", cfg, SEED, 3, parts, scheduler="serial", batch_size=1, bin_s=BIN,
                        resume=True, progress=False)
    assert prog.runs_new == 2
    with h5py.File(whole, "r") as a, h5py.File(parts, "r") as b:
        for name in ("onset", "decay"):
            for key in a[name]:
                if key != "blocks":
                    assert np.array_equal(a[name][key][()], b[name][key][()], equal_nan=True), key
            for key in a[name]["blocks"]:
                assert np.array_equal(a[name]["blocks"][key][()], b[name]["blocks"][key][()],
                                      equal_nan=True)


def test_resume_refuses_another_bin_or_first(cfg, tmp_path):
    from granchaos.errors import GranchaosError

    out = tmp_path / "e.h5"
    run_ensemble("pair", cfg, SEED, 1, out, scheduler="serial", bin_s=BIN, progress=False)
    with pytest.raises(GranchaosError, match=r"bins of 0.01 s, not per-step"):
        run_ensemble("pair", cfg, SEED, 2, out, resume=True, scheduler="serial", progress=False)
    with pytest.raises(GranchaosError, match=r"--first 0, not 5"):
        run_ensemble("pair", cfg, SEED, 2, out, resume=True, scheduler="serial", bin_s=BIN,
                     first=5, progress=False)
    with pytest.raises(GranchaosError, match=r"not a whole number of time steps"):
        run_ensemble("pair", cfg, SEED, 2, tmp_path / "x.h5", scheduler="serial", bin_s=0.00001,
                     progress=False)
    with pytest.raises(GranchaosError, match=r"longer than the onset record"):
        run_ensemble("pair", cfg, SEED, 2, tmp_path / "x.h5", scheduler="serial", bin_s=0.2,
                     progress=False)
    assert not (tmp_path / "x.h5").exists()
