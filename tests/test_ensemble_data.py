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
from granchaos.ensemble_file import BIN_OBSERVABLES, OBSERVABLES, canonical_config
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
                # a sample no run has a value of (T_ring1 of the drum: no second ring) is NaN
                mean, var = np.where(n > 0, mean, np.nan), np.where(n > 0, var, np.nan)
                assert _close(g[f"{q}_mean"][()], mean, 1e-12 * scale), (name, q)
                assert _close(g[f"{q}_var"][()], var, 1e-12 * scale ** 2), (name, q)
                assert g[f"{q}_mean"].attrs["units"] == OBSERVABLES[q].unit
                count = g[f"{q}_count" if f"{q}_count" in g else "count"][()]
                assert np.array_equal(count, n), (name, q)  # its own count where it has one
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


# ------------------------------------------------------------------------------------ merge

def _ens(cli_args, out, toml, capsys=None):
    argv = ["ensemble", *cli_args, "--config", str(toml), "--out", str(out), "--scheduler", "serial",
            "--quiet"]
    assert cli_main(argv) == 0, argv
    return out


def _sha(path):
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _close(a, b, tol) -> bool:
    """|a - b| <= tol where b is finite, and a NaN exactly where b is (a sample that no run has a
    value of, e.g. the drum's T_ring1 or a torque of the k-vector loop, is NaN in every file)."""
    a, b = np.asarray(a), np.asarray(b)
    missing = np.isnan(b)
    return bool(np.array_equal(np.isnan(a), missing)
                and np.all(np.abs(a - b)[~missing] <= np.broadcast_to(tol, b.shape)[~missing]))


def _assert_same_statistics(a_path, b_path, rtol=1e-12):
    """Same runs and counts; blocks bitwise (rows sorted by run index); per-sample means and
    variances of every observable to rtol relative to |mean| + std."""
    with h5py.File(a_path, "r") as a, h5py.File(b_path, "r") as b:
        assert np.array_equal(a.attrs["runs_done"], b.attrs["runs_done"])
        for name in ("onset", "decay"):
            ga, gb = a[name], b[name]
            assert np.array_equal(ga["t"][()], gb["t"][()])
            for key in ("count", "lambda_count"):
                assert np.array_equal(ga[key][()], gb[key][()])
            for q in json.loads(ga.attrs["observables"]):
                mean, var = ga[f"{q}_mean"][()], ga[f"{q}_var"][()]
                s = np.nan_to_num(np.abs(mean)) + np.sqrt(np.nan_to_num(var))
                assert _close(gb[f"{q}_mean"][()], mean, rtol * s), (name, q)
                assert _close(gb[f"{q}_var"][()], var, rtol * s * s), (name, q)
            ia, ib = np.argsort(ga["blocks/run_index"][()]), np.argsort(gb["blocks/run_index"][()])
            for key in ("lambda", "V"):
                assert np.array_equal(ga["blocks"][key][()][ia], gb["blocks"][key][()][ib], equal_nan=True)


import json  # noqa: E402


@pytest.fixture(scope="module")
def chunks(toml, tmp_path_factory):
    """Binned pair ensemble of runs 0..3 (seed SEED) in one file and as chunks 0-1 and 2-3."""
    d = tmp_path_factory.mktemp("chunks")
    common = ["pair", "--seed", str(SEED), "--bin", str(BIN)]
    whole = _ens([*common, "--runs", "4", "--batch-size", "4"], d / "whole.h5", toml)
    a = _ens([*common, "--runs", "2"], d / "a.h5", toml)
    b = _ens([*common, "--runs", "2", "--first", "2"], d / "b.h5", toml)
    return d, whole, a, b


def test_merged_chunks_equal_the_single_ensemble(chunks, capsys):
    """Chunks made with --first and merged equal the single ensemble: blocks bitwise, means and
    variances to 1e-12; the merge does not depend on the order of its inputs (bitwise)."""
    d, whole, a, b = chunks
    assert cli_main(["ensemble", "merge", str(a), str(b), "--out", str(d / "ab.h5")]) == 0
    assert cli_main(["ensemble", "merge", str(b), str(a), "--out", str(d / "ba.h5")]) == 0
    capsys.readouterr()
    _assert_same_statistics(whole, d / "ab.h5")
    _assert_same_statistics(d / "ab.h5", d / "ba.h5", rtol=0.0)
    with h5py.File(d / "ab.h5", "r") as f:
        assert list(f.attrs["runs_done"]) == [0, 1, 2, 3] and f.attrs["n_runs_requested"] == 4
        inputs = json.loads(f.attrs["inputs"])
        assert [i["file"] for i in inputs] == ["a.h5", "b.h5"] and [i["runs"] for i in inputs] == [2, 2]
        assert all(len(i["sha256"]) == 64 and i["command"].startswith("granchaos ensemble pair")
                   for i in inputs)
        assert f["snapshots"].attrs["run_index"] == 0 and f.attrs["sampling"] == "bin"
    assert read_ensemble(d / "ab.h5").records["onset"].n_runs == 4


LYAPUNOV_EXTRAS = ("PR", "lambda_all", "lambda_si")
LATER_BLOCKS = ("V_drum", "T_ring0", "T_ring1")
"""Observables with block averages declared after the shipped chunks (V_drum, the ring torques)."""


def _strip_to_legacy(src, dst):
    """A copy of a binned ensemble file as written before PR, lambda_all and lambda_si existed
    (the shipped reference chunks): their datasets (and those of V_drum and the ring torques,
    added later) removed, the observables attribute of then."""
    import shutil

    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for name in ("onset", "decay"):
            g = f[name]
            for q in (*LYAPUNOV_EXTRAS, *LATER_BLOCKS):
                for suffix in ("mean", "var", "m2", "count"):
                    del g[f"{q}_{suffix}"]
            for q in LATER_BLOCKS:
                del g["blocks"][q]
            g.attrs["observables"] = json.dumps(["lambda", "V", "rattlers", "max_overlap", "contacts"])
    return dst


def test_merge_with_a_legacy_chunk_keeps_the_union(chunks, tmp_path, capsys):
    """A chunk without PR/lambda_all/lambda_si (as shipped) merges with fresh runs that have
    them: the legacy observables are those of the whole ensemble, the new ones count only the
    fresh runs (count 0 from the legacy chunk) and equal the fresh chunk's statistics; the merged
    file reads for the analysis and merges in either order."""
    d, whole, a, b = chunks
    legacy = _strip_to_legacy(a, tmp_path / "legacy.h5")
    assert read_ensemble(legacy).records["onset"].n_runs == 2
    for order, out in (((legacy, b), tmp_path / "lb.h5"), ((b, legacy), tmp_path / "bl.h5")):
        assert cli_main(["ensemble", "merge", *map(str, order), "--out", str(out)]) == 0
    capsys.readouterr()
    with h5py.File(tmp_path / "lb.h5", "r") as m, h5py.File(whole, "r") as w, \
            h5py.File(b, "r") as fb, h5py.File(tmp_path / "bl.h5", "r") as m2:
        for name in ("onset", "decay"):
            gm, gw, gb = m[name], w[name], fb[name]
            assert set(LYAPUNOV_EXTRAS) <= set(json.loads(gm.attrs["observables"]))
            assert np.array_equal(gm["count"][()], gw["count"][()])
            for q in ("V", "lambda", "rattlers"):
                s = np.nan_to_num(np.abs(gw[f"{q}_mean"][()])) + np.sqrt(np.nan_to_num(gw[f"{q}_var"][()]))
                assert np.all(np.abs(gm[f"{q}_mean"][()] - gw[f"{q}_mean"][()]) <= 1e-12 * s)
            for q in LYAPUNOV_EXTRAS:
                assert np.array_equal(gm[f"{q}_count"][()], gb[f"{q}_count"][()])
                assert gb[f"{q}_count"][()].max() == 2  # the two fresh runs, none from legacy
                assert np.array_equal(gm[f"{q}_mean"][()], gb[f"{q}_mean"][()], equal_nan=True)
                assert np.array_equal(gm[f"{q}_m2"][()], m2[name][f"{q}_m2"][()], equal_nan=True)
            assert np.all((gb["PR_mean"][()] > 0) & (gb["PR_mean"][()] <= 1))
    assert read_ensemble(tmp_path / "lb.h5").records["onset"].n_runs == 4


@pytest.fixture(scope="module")
def misfits(chunks, toml, tmp_path_factory):
    """Files that must not merge with chunk a (runs 0-1): one per refusal of the issue."""
    d = tmp_path_factory.mktemp("misfits")
    common = ["--runs", "1", "--first", "2"]
    other = dict(SMALL_ENSEMBLE, protocol={**SMALL_ENSEMBLE["protocol"], "block": 0.02})
    other_toml = write_toml(d / "other.toml", other)
    out = {
        "seed": _ens(["pair", *common, "--seed", "4", "--bin", str(BIN)], d / "seed.h5", toml),
        "kind": _ens(["onset", *common, "--seed", str(SEED), "--bin", str(BIN)], d / "kind.h5", toml),
        "bins": _ens(["pair", *common, "--seed", str(SEED), "--bin", "0.02"], d / "bins.h5", toml),
        "config": _ens(["pair", *common, "--seed", str(SEED), "--bin", str(BIN)], d / "config.h5",
                       other_toml),
        "runs_done": _ens(["pair", "--runs", "2", "--first", "1", "--seed", str(SEED), "--bin", str(BIN)],
                          d / "overlap.h5", toml),
    }
    garbage = d / "garbage.h5"
    garbage.write_bytes(b"not an HDF5 file\n" * 100)
    out["not HDF5"] = garbage
    truncated = d / "truncated.h5"
    data = chunks[3].read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    out["truncated"] = truncated
    return out


@pytest.mark.parametrize("field, needle", [
    ("seed", "field seed"), ("kind", "field kind"), ("bins", "field bins"),
    ("config", "field config differs"), ("runs_done", "field runs_done overlaps"),
    ("not HDF5", "not an HDF5 file"), ("truncated", "truncated.h5"),
])
def test_merge_refusals_are_one_line_and_write_nothing(chunks, misfits, field, needle, tmp_path, capsys):
    a, bad = chunks[2], misfits[field]
    before = {p: _sha(p) for p in (a, bad)}
    out = tmp_path / "merged.h5"
    assert cli_main(["ensemble", "merge", str(a), str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert needle in err and bad.name in err, err
    assert not out.exists() and not list(tmp_path.glob(".merged.h5.tmp-*"))
    assert {p: _sha(p) for p in (a, bad)} == before


def test_merged_per_step_chunks_equal_the_single_ensemble(toml, tmp_path, capsys):
    """The same for per-step files (every step's statistics), chunks given in reverse order."""
    common = ["pair", "--seed", str(SEED)]
    whole = _ens([*common, "--runs", "3", "--batch-size", "3"], tmp_path / "whole.h5", toml)
    a = _ens([*common, "--runs", "1"], tmp_path / "a.h5", toml)
    b = _ens([*common, "--runs", "2", "--first", "1"], tmp_path / "b.h5", toml)
    assert cli_main(["ensemble", "merge", str(b), str(a), "--out", str(tmp_path / "ab.h5")]) == 0
    capsys.readouterr()
    _assert_same_statistics(whole, tmp_path / "ab.h5")
    with h5py.File(tmp_path / "ab.h5", "r") as f:
        assert f.attrs["sampling"] == "step" and f["onset/t"].shape == (2500,)


def test_merge_refuses_an_existing_output(chunks, capsys):
    d, whole, a, b = chunks
    before = _sha(whole)
    assert cli_main(["ensemble", "merge", str(a), str(b), "--out", str(whole)]) == 2
    assert "exists" in capsys.readouterr().err and _sha(whole) == before


# -------------------------------------------------------------------------------------- bin

def test_bin_of_a_per_step_file_is_exact_where_it_can_be(toml, tmp_path, capsys):
    """`ensemble bin` of a per-step file: means and counts equal those of the binned ensemble of
    the same runs (1e-12), blocks bit for bit; the variances of bin averages are NaN and marked."""
    steps = _ens(["pair", "--runs", "3", "--seed", str(SEED)], tmp_path / "steps.h5", toml)
    binned = _ens(["pair", "--runs", "3", "--seed", str(SEED), "--bin", str(BIN)], tmp_path / "bin.h5", toml)
    out = tmp_path / "converted.h5"
    assert cli_main(["ensemble", "bin", str(steps), "--bin", str(BIN), "--out", str(out)]) == 0
    assert "not recoverable" in capsys.readouterr().out
    with h5py.File(out, "r") as c, h5py.File(binned, "r") as b:
        assert c.attrs["sampling"] == "bin" and c.attrs["steps_per_bin"] == b.attrs["steps_per_bin"]
        for name in ("onset", "decay"):
            gc, gb = c[name], b[name]
            assert np.allclose(gc["t"][()], gb["t"][()], rtol=0, atol=1e-12)
            assert gc.attrs["dt"] == pytest.approx(gb.attrs["dt"], rel=1e-12)
            unavailable = json.loads(gc.attrs["unavailable"])
            for q in ("lambda", "V", "rattlers"):
                m = gb[f"{q}_mean"][()]
                assert np.all(np.abs(gc[f"{q}_mean"][()] - m) <= 1e-12 * (np.abs(m) + 1e-300)), (name, q)
                assert np.all(np.isnan(gc[f"{q}_var"][()])) and f"{q}_var" in unavailable
            assert np.array_equal(gc["lambda_count"][()], gb["lambda_count"][()])
            for key in ("lambda", "V", "run_index"):
                assert np.array_equal(gc["blocks"][key][()], gb["blocks"][key][()], equal_nan=True)
    assert cli_main(["ensemble", "bin", str(binned), "--bin", str(BIN), "--out", str(tmp_path / "x.h5")]) == 2
    assert "binned already" in capsys.readouterr().err and not (tmp_path / "x.h5").exists()
    # its analysis: the same fitted samples and weight profile as the per-step file, the scale
    # of the weights from the residuals (no variances), hence the same sign changes
    from granchaos.report import analyze_ensemble

    opts = dict(window_s=0.03, narrow_window_s=0.01, onset_fit=(0.02, 0.09), decay_fit=(0.06, 0.09),
                onset_V_fit=(0.01, 0.09), n_boot=50)
    a = analyze_ensemble(steps, tmp_path / "a", **opts)
    c = analyze_ensemble(out, tmp_path / "c", **opts)
    for name in ("onset", "decay"):
        sa, sc = a[name]["sign_change"], c[name]["sign_change"]
        assert sc["sigma_scale"] == "residuals" and sc["reduced_chi2"] is None
        assert sc["t_s"] == pytest.approx(sa["t_s"], rel=1e-9)


# ----------------------------------------------------------------------------------- verify

def test_verify_says_identical_and_exits_1_on_an_altered_block(chunks, tmp_path, capsys):
    import shutil

    d, whole, a, b = chunks
    assert cli_main(["ensemble", "verify", str(b), "--index", "3", "--quiet"]) == 0
    assert "run 3: identical" in capsys.readouterr().out
    altered = tmp_path / "altered.h5"
    shutil.copyfile(b, altered)
    with h5py.File(altered, "r+") as f:
        rows = f["decay/blocks/run_index"][()]
        row = int(np.nonzero(rows == 3)[0][0])
        f["decay/blocks/V"][row, 4] = np.nextafter(f["decay/blocks/V"][row, 4], np.inf)
    assert cli_main(["ensemble", "verify", str(altered), "--runs", "2", "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "run 2: identical" in out
    assert "run 3: differs: decay/blocks/V block 4" in out and "largest difference" in out
    assert cli_main(["ensemble", "verify", str(b), "--index", "0", "--quiet"]) == 2
    assert "not in runs_done" in capsys.readouterr().err


# ------------------------------------------------------------------------------ analysis

LONGER = dict(SMALL_ENSEMBLE, protocol={**SMALL_ENSEMBLE["protocol"], "onset_duration": 0.2,
                                        "decay_rotating": 0.1, "decay_total": 0.2})
ANALYSIS = dict(window_s=0.02, narrow_window_s=0.006, onset_fit=(0.02, 0.18), decay_fit=(0.11, 0.19),
                onset_V_fit=(0.02, 0.18), n_boot=200)


def test_binned_and_per_step_files_give_the_same_sign_changes(tmp_path):
    """The analysis of a binned file (bins of 2 ms) and of the per-step file of the same 4 runs:
    sign changes agree to within 5 % of their bootstrap errors (both are fitted at the analysis'
    10 ms resolution with weights from the same blocks); the moving average keeps its width in s
    and the low-pass its cut-off in Hz."""
    from granchaos.report import analyze_ensemble

    cfg = Config.from_dict(LONGER)
    steps, binned = tmp_path / "steps.h5", tmp_path / "binned.h5"
    run_ensemble("pair", cfg, SEED, 4, steps, scheduler="serial", progress=False)
    run_ensemble("pair", cfg, SEED, 4, binned, scheduler="serial", progress=False, bin_s=0.002)
    a = analyze_ensemble(steps, tmp_path / "a", **ANALYSIS)
    b = analyze_ensemble(binned, tmp_path / "b", **ANALYSIS)
    for name in ("onset", "decay"):
        sa, sb = a[name]["sign_change"], b[name]["sign_change"]
        assert sa["err_bootstrap_s"] and sa["err_bootstrap_s"] == sb["err_bootstrap_s"]
        assert abs(sa["t_s"] - sb["t_s"]) <= 0.05 * sa["err_bootstrap_s"], (name, sa["t_s"], sb["t_s"])
        assert (sa["samples_per_fit_bin"], sb["samples_per_fit_bin"]) == (250, 5)
        assert sa["weighted"] and sb["weighted"] and sb["sigma_scale"] == "variance over runs"
        assert b[name]["record"]["sampling"] == "bin" and a[name]["record"]["sampling"] == "step"
        wa, wb = a[name]["window"], b[name]["window"]
        assert abs(wa["width_s"] - 0.02) <= 1.01 * 4e-5 and abs(wb["width_s"] - 0.02) <= 1.01 * 0.002
        assert a[name]["lowpass"]["cutoff_hz"] == pytest.approx(b[name]["lowpass"]["cutoff_hz"], rel=0.02)


# ------------------------------------------------------------------ shipped data, reproduce

TINY_ANALYSIS = ["--window", "0.03", "--narrow-window", "0.01", "--onset-fit", "0.02", "0.09",
                 "--decay-fit", "0.06", "0.09", "--onset-V-fit", "0.01", "0.09", "--bootstrap", "50"]


@pytest.fixture(scope="module")
def shipped(toml, tmp_path_factory):
    """A tiny 'shipped' reference: the binned pair ensemble of runs 0..2 of seed 0."""
    d = tmp_path_factory.mktemp("reference")
    _ens(["pair", "--runs", "3", "--seed", "0", "--bin", str(BIN)], d / "pair-seed0.h5", toml)
    return d


def test_reference_ensemble_is_found_in_the_package_or_the_env_dir(shipped, monkeypatch, tmp_path):
    import granchaos
    from granchaos.reference_data import REFERENCE_ENV, reference_dir

    monkeypatch.delenv(REFERENCE_ENV, raising=False)
    assert reference_dir() == __import__("pathlib").Path(granchaos.__file__).parent / "data" / "reference"
    assert (reference_dir() / "README.md").is_file()
    monkeypatch.setenv(REFERENCE_ENV, str(shipped))
    assert granchaos.reference_ensemble() == shipped / "pair-seed0.h5"
    (tmp_path / "pair-seed0.h5").write_text("version https://git-lfs.github.com/spec/v1\n")
    monkeypatch.setenv(REFERENCE_ENV, str(tmp_path))
    assert granchaos.reference_ensemble() is None  # a placeholder is not data


def test_reproduce_builds_on_the_shipped_ensemble(shipped, toml, monkeypatch, tmp_path, capsys):
    """2 fresh runs take indices 3, 4 after the 3 shipped ones, are checked window by window,
    merged and analysed; summary.json/.md and the printed table show both results and counts."""
    monkeypatch.setenv("GRANCHAOS_REFERENCE_DIR", str(shipped))
    out = tmp_path / "results"
    argv = ["reproduce", "--runs", "2", "--config", str(toml), "--out", str(out), "--scheduler",
            "serial", "--quiet", *TINY_ANALYSIS]
    assert cli_main(argv) == 0
    printed = capsys.readouterr().out
    assert "fresh (2 runs)" in printed and "merged (5)" in printed and "3 shipped + 2 fresh = 5" in printed
    summary = json.loads((out / "summary.json").read_text())
    rep = summary["reproduce"]
    assert rep["runs"] == {"shipped": 3, "fresh": 2, "merged": 5} and rep["fresh_first_index"] == 3
    assert summary["source"]["runs_done"] == 5 and summary["onset"]["runs"]["merged_max"] == 5
    fresh = json.loads((out / "fresh" / "summary.json").read_text())
    assert fresh["source"]["runs_done"] == 2
    assert [r["quantity"] for r in rep["fresh_only"]["comparison"]] == [r["quantity"] for r in summary["comparison"]]
    assert list(read_ensemble(out / "fresh.h5").runs_done) == [3, 4]
    # 6 onset + 6 decay windows, lambda and V each, scaled to the 0.1 s records
    assert len(rep["window_check"]) == 24
    assert rep["window_check"][0]["window_s"] == pytest.approx([0.0, 0.01])
    # windows narrower than a block (5 ms vs 10 ms blocks, only in this tiny drum) hold no block
    covered = [r for r in rep["window_check"] if r["reason"] != "no block centre in the window"]
    assert len(covered) >= 16
    assert all(r["fresh_runs"] == 2 and r["shipped_runs"] == 3 and np.isfinite(r["z"]) for r in covered)
    md = (out / "summary.md").read_text()
    assert "3 shipped runs" in md and "| quantity | fresh runs | merged | paper |" in md and "Welch" in md


def test_reproduce_without_shipped_data_runs_fresh_only(toml, monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("GRANCHAOS_REFERENCE_DIR", str(tmp_path / "nothing"))
    out = tmp_path / "results"
    argv = ["reproduce", "--runs", "3", "--config", str(toml), "--out", str(out), "--scheduler",
            "serial", "--quiet", *TINY_ANALYSIS]
    assert cli_main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[0].startswith("no shipped reference ensemble (")
    rep = json.loads((out / "summary.json").read_text())["reproduce"]
    assert rep["shipped_file"] is None and rep["runs"] == {"shipped": 0, "fresh": 3, "merged": 3}
    assert list(read_ensemble(out / "ensemble.h5").runs_done) == [0, 1, 2]


def test_reproduce_fresh_only_ignores_the_shipped_ensemble(shipped, toml, monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("GRANCHAOS_REFERENCE_DIR", str(shipped))
    out = tmp_path / "results"
    argv = ["reproduce", "--runs", "3", "--fresh-only", "--config", str(toml), "--out", str(out),
            "--scheduler", "serial", "--quiet", *TINY_ANALYSIS]
    assert cli_main(argv) == 0
    assert capsys.readouterr().out.startswith("--fresh-only")
    rep = json.loads((out / "summary.json").read_text())["reproduce"]
    assert rep["runs"]["shipped"] == 0 and list(read_ensemble(out / "fresh.h5").runs_done) == [0, 1, 2]


# --------------------------------------------------------------------- long runs (streamed)

def test_streamed_run_equals_the_in_memory_run_and_bins_it(cfg, tmp_path):
    """A run written in chunks (here 333 steps, with snapshots between) holds bit for bit the
    record of one in-memory run; with bins, each run's bin averages of it."""
    from granchaos.formats.run_file import read_record
    from granchaos.formats.run_stream import stream_run
    from granchaos.simulation import Simulation

    def settled():
        sim = Simulation.from_seed(cfg, 5)
        sim.settle()
        sim.init_perturbation()
        return sim

    ref = settled().run(0.05, rotating=True)
    stream_run(settled(), tmp_path / "s.h5", 0.05, seed=5, chunk_steps=333, snapshot_every_s=0.013)
    rec = read_record(tmp_path / "s.h5")
    assert np.array_equal(rec["V"], ref.V) and np.array_equal(rec["lambda"], ref.lam, equal_nan=True)
    assert np.array_equal(rec["rattlers"], ref.rattlers) and np.array_equal(rec["t"], ref.t)
    stream_run(settled(), tmp_path / "b.h5", 0.05, seed=5, chunk_steps=333, bin_steps=100)
    rec = read_record(tmp_path / "b.h5")
    assert rec["V"].size == ref.V.size // 100
    assert np.allclose(rec["V"], block_means(ref.V, 100), rtol=1e-14, atol=0)
    assert np.allclose(rec["max_overlap"], block_means(ref.max_overlap, 100), rtol=1e-14, atol=0)
    assert np.allclose(rec["t"], block_means(ref.t, 100), rtol=1e-12, atol=0)
    with h5py.File(tmp_path / "b.h5", "r") as f:
        assert f["record"].attrs["sampling"] == "bin" and f["record"].attrs["steps_per_bin"] == 100


@pytest.mark.parametrize("args, needle", [
    (["--duration", "1e9"], "needs up to"),
    (["--duration", "1e9", "--bin", "0.001"], "needs up to"),
    (["--duration", "1e30"], "more than granchaos can count"),
    (["--duration", "1", "--bin", "0.00001"], "not a whole number of time steps"),
])
def test_impossible_run_is_a_one_line_error_before_any_work(args, needle, tmp_path, capsys):
    import time

    t0 = time.perf_counter()
    assert cli_main(["run", *args, "--out", str(tmp_path / "r.h5"), "--quiet"]) == 2
    assert time.perf_counter() - t0 < 5.0  # refused before the pile is filled and settled
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and needle in err, err
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------- the shipped reference ensemble

def _shipped_or_skip():
    from granchaos.reference_data import reference_ensemble

    path = reference_ensemble()
    if path is None:
        pytest.skip("no shipped reference ensemble (granchaos/data/reference/pair-seed0.h5) yet")
    return path


def test_shipped_reference_records_its_provenance():
    """The shipped file is a binned pair ensemble of seed 0 at the default config whose every
    run has its blocks, and which says which code and commands made it."""
    path = _shipped_or_skip()
    ens = read_ensemble(path)
    assert ens.kind == "pair" and ens.seed == 0 and canonical_config(ens.config) == Config().to_json()
    assert ens.runs_done.size >= 1 and ens.git_commit != "unknown" and ens.package_version
    with h5py.File(path, "r") as f:
        assert f.attrs["sampling"] == "bin" and f.attrs["command"]
    for rec in ens.records.values():
        assert sorted(rec.block_run_index) == sorted(ens.runs_done)


def test_shipped_reference_lowest_run_is_identical_here(capsys):
    """verify recomputes the shipped ensemble's lowest run (one pair run at the paper's
    durations, ~50 s of one core) and finds it bit for bit identical on this machine."""
    path = _shipped_or_skip()
    assert cli_main(["ensemble", "verify", str(path), "--runs", "1", "--quiet"]) == 0
    assert ": identical" in capsys.readouterr().out


@pytest.mark.slow
def test_shipped_reference_every_run_is_identical_here(capsys):
    """All runs of the shipped ensemble (hours: ~50 s each); GRANCHAOS_VERIFY_RUNS=K limits it to
    the K lowest."""
    import os

    path = _shipped_or_skip()
    k = int(os.environ.get("GRANCHAOS_VERIFY_RUNS", "0")) or read_ensemble(path).runs_done.size
    assert cli_main(["ensemble", "verify", str(path), "--runs", str(k), "--quiet"]) == 0
    assert capsys.readouterr().out.count(": identical") == k


def test_merge_accepts_a_file_written_before_a_config_field_existed(chunks, tmp_path, capsys):
    """Config fields added later (friction, k_t, rotation) take defaults that reproduce the old
    model, so a chunk whose stored config lacks them is the same ensemble: merge compares the
    canonical config (parsed with today's defaults), not the stored text."""
    import shutil

    d, whole, a, b = chunks
    old = tmp_path / "old-b.h5"
    shutil.copy(b, old)
    with h5py.File(old, "r+") as f:
        cfg = json.loads(f.attrs["config"])
        for key in ("friction", "k_t", "rotation"):
            cfg["model"].pop(key)
        f.attrs["config"] = json.dumps(cfg)
    assert cli_main(["ensemble", "merge", str(a), str(old), "--out", str(tmp_path / "m.h5")]) == 0
    capsys.readouterr()
    _assert_same_statistics(whole, tmp_path / "m.h5")


LOCALISATION_ANALYSIS = dict(window_s=0.03, narrow_window_s=0.01, onset_fit=(0.02, 0.08),
                             decay_fit=(0.02, 0.08), onset_V_fit=(0.02, 0.08), n_boot=10,
                             fit_bin_s=None)


def test_analyze_draws_the_localisation_figure_when_present(chunks, tmp_path):
    """A binned file with PR, lambda_all, lambda_si gets fig3/fig4_lyapunov (PR(t) and the
    growth-rate variants); a legacy chunk without them is analysed as before, without them."""
    from granchaos.report import analyze_ensemble

    d, whole, a, b = chunks
    rec = read_ensemble(whole).records["onset"]
    assert set(rec.extra) == {"PR", "lambda_all", "lambda_si", "V_drum", "T_ring0", "T_ring1"}
    pr = rec.extra["PR"]["mean"]
    assert np.all((pr > 0) & (pr <= 1)) and np.array_equal(rec.extra["PR"]["count"], rec.count)
    new = analyze_ensemble(whole, tmp_path / "new", **LOCALISATION_ANALYSIS)
    assert new["figures"]["fig3_lyapunov"] and (tmp_path / "new" / "fig3_lyapunov.png").exists()
    assert (tmp_path / "new" / "fig4_lyapunov.png").exists()
    legacy = _strip_to_legacy(a, tmp_path / "legacy.h5")
    assert read_ensemble(legacy).records["onset"].extra == {}
    old = analyze_ensemble(legacy, tmp_path / "old", **LOCALISATION_ANALYSIS)
    assert "fig3_lyapunov" not in old["figures"]


def test_resume_of_a_legacy_chunk_adds_the_new_observables(chunks, toml, tmp_path, capsys):
    """--resume of a file written before PR existed (runs 0-1) with runs 2-3: the file gains
    PR, lambda_all, lambda_si counting runs 2-3 only, and its V statistics equal the whole
    ensemble's."""
    d, whole, a, b = chunks
    legacy = _strip_to_legacy(a, tmp_path / "legacy.h5")
    argv = ["ensemble", "pair", "--seed", str(SEED), "--bin", str(BIN), "--runs", "4",
            "--config", str(toml), "--out", str(legacy), "--scheduler", "serial", "--quiet",
            "--resume"]
    assert cli_main(argv) == 0
    capsys.readouterr()
    with h5py.File(legacy, "r") as m, h5py.File(b, "r") as fb, h5py.File(whole, "r") as w:
        assert list(m.attrs["runs_done"]) == [0, 1, 2, 3]
        for name in ("onset", "decay"):
            assert set(LYAPUNOV_EXTRAS) <= set(json.loads(m[name].attrs["observables"]))
            for q in LYAPUNOV_EXTRAS:
                assert np.array_equal(m[name][f"{q}_count"][()], fb[name][f"{q}_count"][()])
                np.testing.assert_allclose(m[name][f"{q}_mean"][()], fb[name][f"{q}_mean"][()],
                                           rtol=1e-12)
            np.testing.assert_allclose(m[name]["V_mean"][()], w[name]["V_mean"][()], rtol=1e-12)


def test_ensemble_of_k_vectors_keeps_the_spectrum(tmp_path, capsys):
    """With lyapunov.vectors = 2 a binned ensemble holds lambda_1, lambda_2 [1/s]: per bin the
    mean over runs of each run's bin average of its local exponents (recomputed alone, 1e-12),
    with their own counts (NaN-free here: QR every step); chunks merge to the single ensemble;
    analyze draws them next to PR."""
    tables = dict(SMALL_ENSEMBLE, lyapunov={"vectors": 2, "qr_every": 1})
    toml2 = write_toml(tmp_path / "k2.toml", tables)
    common = ["pair", "--seed", str(SEED), "--bin", str(BIN)]
    whole = _ens([*common, "--runs", "2"], tmp_path / "whole.h5", toml2)
    a = _ens([*common, "--runs", "1"], tmp_path / "a.h5", toml2)
    b = _ens([*common, "--runs", "1", "--first", "1"], tmp_path / "b.h5", toml2)
    assert cli_main(["ensemble", "merge", str(a), str(b), "--out", str(tmp_path / "ab.h5")]) == 0
    capsys.readouterr()
    _assert_same_statistics(whole, tmp_path / "ab.h5")
    cfg = Config.from_dict(tables)
    steps = int(round(BIN / cfg.model.dt))
    per_run = [run_single("pair", cfg, SEED, i) for i in range(2)]
    with h5py.File(whole, "r") as f:
        for name in ("onset", "decay"):
            g = f[name]
            assert json.loads(g.attrs["observables"])[-2:] == ["lambda_1", "lambda_2"]
            for q in range(2):
                series = [block_means(r.records[name].local[:, q], steps) for r in per_run]
                expected = np.mean(series, axis=0)
                np.testing.assert_allclose(g[f"lambda_{q + 1}_mean"][()], expected, rtol=1e-12)
                assert g[f"lambda_{q + 1}_mean"].attrs["units"] == "1/s"
                assert np.all(g[f"lambda_{q + 1}_count"][()] == 2)
    from granchaos.report import analyze_ensemble

    ens = read_ensemble(whole)
    assert {"lambda_1", "lambda_2", "PR"} <= set(ens.records["onset"].extra)
    summary = analyze_ensemble(whole, tmp_path / "fig", **LOCALISATION_ANALYSIS)
    assert summary["figures"]["fig3_lyapunov"] and (tmp_path / "fig" / "fig3_lyapunov.png").exists()


def test_info_describes_runs_config_code_and_completeness(chunks, tmp_path, capsys):
    """`ensemble info`: the runs done as ranges, the config's differences from Table 1, the code
    and cost; `--check-complete` exits 1 exactly for a file with runs still to compute."""
    from granchaos.ensemble_file import _ranges

    assert _ranges([8, 0, 1, 2, 5, 7]) == "0-2, 5, 7-8" and _ranges([]) == "none"
    d, whole, a, b = chunks
    assert cli_main(["ensemble", "info", str(whole), str(b)]) == 0
    text = capsys.readouterr().out
    assert "4 of 4 done: 0-3" in text and "2 of 2 done: 2-3" in text
    assert "model.n_mobile = 60" in text and "model.period = 36.0" in text
    assert cli_main(["ensemble", "info", "--json", str(b)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] and info["runs_done"] == 2 and info["kind"] == "pair"
    assert info["bin_width_s"] == pytest.approx(BIN, rel=1e-12) and info["cost"]["runs"] == 2
    assert info["command"].startswith("granchaos ensemble pair") and "--first 2" in info["command"]
    assert cli_main(["ensemble", "info", "--check-complete", "--quiet", str(whole), str(b)]) == 0
    unfinished = tmp_path / "unfinished.h5"
    unfinished.write_bytes(b.read_bytes())
    with h5py.File(unfinished, "r+") as f:  # as a chunk of 5 runs stopped after 2 (one failed)
        f.attrs["n_runs_requested"] = 5
        f.attrs["runs_failed"] = json.dumps({"4": "blow-up"})
    assert cli_main(["ensemble", "info", "--check-complete", str(unfinished)]) == 1
    captured = capsys.readouterr()
    assert "2 of 5 done: 2-3; 2 to compute" in captured.out and "4 (blow-up)" in captured.out
    assert "incomplete" in captured.err
    assert cli_main(["ensemble", "info", "--check-complete", "--quiet", str(unfinished)]) == 1
    assert capsys.readouterr().out == ""
    not_ensemble = tmp_path / "x.h5"
    with h5py.File(not_ensemble, "w") as f:
        f.attrs["format"] = "something else"
    assert cli_main(["ensemble", "info", str(not_ensemble)]) != 0
    err = capsys.readouterr().err
    assert "not a granchaos ensemble file" in err and len(err.strip().splitlines()) == 1
