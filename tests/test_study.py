"""`granchaos study reproduction` on tiny ensembles (conftest.SMALL_ENSEMBLE: 60 disks, 0.1 s
records, bins and blocks of 0.01 s): every table row and figure is produced, the markdown's
numbers are the summary JSON's, the paired variant is recognised by its bitwise-equal
trajectories, and bad input is a one-line error.  The analysis windows are scaled to the 0.1 s
records as in test_ensemble_data.TINY_ANALYSIS."""
from __future__ import annotations

import json
import math
import re

import h5py
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE, write_toml
from granchaos.cli import main as cli_main
from granchaos.study import _row, fmt, paired_difference, verdict

BIN = 0.01
TINY = ["--window", "0.03", "--narrow-window", "0.01", "--onset-fit", "0.02", "0.09",
        "--decay-fit", "0.06", "0.09", "--onset-V-fit", "0.01", "0.09", "--bootstrap", "60",
        "--sizes", "3", "4", "--vbar-bin", "0.02", "--vbar-until", "0.1"]
ROWS = ["onset_time", "onset_sign_change", "onset_lag", "decay_sign_change", "decay_lag",
        "spearman_onset", "spearman_decay", "variant_a", "variant_d"]


def _ensemble(tmp, name, kind, runs, protocol=None):
    tables = {**SMALL_ENSEMBLE, "protocol": {**SMALL_ENSEMBLE["protocol"], **(protocol or {})}}
    toml = write_toml(tmp / f"{name}.toml", tables)
    out = tmp / f"{name}.h5"
    assert cli_main(["ensemble", kind, "--runs", str(runs), "--seed", "0", "--bin", str(BIN),
                     "--config", str(toml), "--out", str(out), "--scheduler", "serial", "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    return {"ref": _ensemble(tmp, "ref", "pair", 4),
            "a": _ensemble(tmp, "a", "pair", 4, {"perturb_at": "record_start"}),  # same trajectories
            "d": _ensemble(tmp, "d", "onset", 3, {"equilibration_angle": 0.0})}   # other trajectories


@pytest.fixture(scope="module")
def study(files, tmp_path_factory):
    out = tmp_path_factory.mktemp("docs") / "reproduction"
    argv = ["study", "reproduction", "--reference", str(files["ref"]), "--out", str(out),
            "--variant", f"a={files['a']}", "--variant", f"d={files['d']}", *TINY]
    assert cli_main(argv) == 0
    summary = json.loads((out / "study.json").read_text())
    md = (out.parent / "reproduction.md").read_text()
    return out, summary, md


def test_every_row_and_figure_is_produced(study):
    out, s, md = study
    assert [r["key"] for r in s["table"]] == ROWS
    assert s["reference"]["runs"] == 4 and "(N = 4 runs)" in md.splitlines()[0]
    assert "Runs: 0–3." in md and s["reference"]["shipped"] is False and "**Preliminary:**" in md
    for key in ("fig3", "fig4", "fig5", "convergence", "speed_bins"):
        png = s["figures"][key][0]
        assert png.endswith(".png") and (out.parent / out.name).exists()
        with open(png, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n", key
        assert f"]({out.name}/" in md  # relative links from the markdown
    for r in s["table"]:
        assert r["verdict"] in ("agrees within 2σ", "differs", "not resolved at this N") or \
            r["verdict"].startswith("agrees (monotonic")
    assert len(s["verdicts"]) == 7 and all(v.startswith("**") for v in s["verdicts"])
    assert [x["N"] for x in s["convergence"]["onset"]] == [3, 4]
    assert [x["N"] for x in s["convergence"]["decay"]] == [3, 4]
    vb = s["speed_bins"]
    assert len(vb["t"]) == 5 and all(n == 4 for n in vb["runs"])
    # each onset variant's V-bar(t) beside the reference's (issue 14, item e: start-up effects)
    assert [len(v["speed_bins"]["t"]) for v in s["variants"]] == [5, 5]
    assert s["variants"][1]["speed_bins"]["runs"] == [3] * 5
    assert "| t [s] | V̄ [m/s] | variant a [m/s] | variant d [m/s] |" in md


def _cells(md, first_cell):
    """The cells of the markdown table row whose first cell starts with first_cell."""
    for line in md.splitlines():
        if line.startswith("| " + first_cell):
            return [c.strip() for c in line.strip("|").split("|")]
    raise AssertionError(f"no row {first_cell!r}")


def _numbers(cell):
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", cell.split("(N =")[0])]


def _close(a, b, digits):
    return math.isclose(a, float(f"{b:.{digits}g}"), rel_tol=1e-12, abs_tol=1e-300)


def test_markdown_numbers_are_the_summary_json_numbers(study):
    _, s, md = study
    for r in s["table"]:
        cells = _cells(md, r["quantity"])
        got = _numbers(cells[2])
        if r["ours"] is None:
            assert cells[2].startswith("—")
            continue
        assert _close(got[0], r["ours"], 4), (r["key"], got, r["ours"])
        if r["ours_err"] is not None:
            assert _close(got[1], r["ours_err"], 2), (r["key"], got, r["ours_err"])
        z = cells[3]
        assert z == "—" if r["z"] is None else _close(float(z), r["z"], 2)
        assert cells[4] == r["verdict"]
    # convergence table, V bins and cost
    for x in s["convergence"]["onset"]:
        cells = _cells(md, f"{x['N']} |")
        sc = x["sign_change"]
        if sc["value"] is not None:
            assert _close(_numbers(cells[2])[0], sc["value"], 4)
    for t, v in zip(s["speed_bins"]["t"], s["speed_bins"]["V"]):
        assert _close(_numbers(_cells(md, fmt(t, digits=3) + " |")[1])[0], v, 4)
    c = s["cost"]
    assert f"**{fmt(c['core_hours_per_100_runs'], digits=3)} core-hours per 100 pairs**" in md


def test_cost_comes_from_the_sessions_attribute(study, files):
    _, s, _ = study
    with h5py.File(files["ref"]) as f:
        sessions = json.loads(f.attrs["sessions"])
    compute = sum(x["compute_s"] for x in sessions)
    runs = sum(x["runs"] for x in sessions)
    assert runs == 4 and s["cost"]["runs"] == 4
    assert s["cost"]["core_hours_per_100_runs"] == pytest.approx(100 * compute / runs / 3600, rel=1e-9)


def _assert_paired_on_blocks(ref_path, variant_path, paired, record="onset") -> None:
    """The two files hold the same trajectories (V blocks bitwise equal), and every paired
    window difference is the mean over runs of each run's mean block difference of lambda."""
    with h5py.File(ref_path) as f, h5py.File(variant_path) as g:
        n = g[f"{record}/blocks/lambda"].shape[0]
        bt = f[f"{record}/blocks/t"][...]
        diff = g[f"{record}/blocks/lambda"][...] - f[f"{record}/blocks/lambda"][:n]
        assert np.array_equal(g[f"{record}/blocks/V"][...], f[f"{record}/blocks/V"][:n])
    checked = 0
    for w in paired["windows"]:
        inside = (bt >= w["window_s"][0]) & (bt < w["window_s"][1])
        if inside.any():
            want = np.nanmean(np.nanmean(diff[:, inside], axis=1))
            assert w["difference"] == pytest.approx(want, rel=1e-9, abs=1e-12)
            checked += 1
    assert checked > 0


def test_the_tangent_only_variant_is_paired_and_the_other_is_not(study, files):
    _, s, md = study
    a, d = s["variants"]
    assert a["name"] == "a" and a["change"] == "protocol.perturb_at = 'record_start'"
    assert a["paired"]["same_trajectories"] and a["paired"]["runs"] == 4
    assert len(a["paired"]["windows"]) == 6
    _assert_paired_on_blocks(files["ref"], files["a"], a["paired"])
    assert d["paired"] is None and d["change"] == "protocol.equilibration_angle = 0.0"
    assert d["runs"] == 3 and d["kind"] == "onset"
    assert "variant a (protocol.perturb_at = 'record_start')" in md
    # f: lambda_si is not stored as blocks, said in one line; g: lambda_all is (ensembles
    # store its blocks), so the study pairs it
    assert s["observables"]["lambda_si"]["present"] is False
    assert sum("onset/blocks/lambda_si" in line for line in md.splitlines()) == 1
    assert s["observables"]["lambda_all"]["present"] is True


def test_verdicts():
    assert verdict(14.6, 0.3, 14.5, 0.2)[0] == "agrees within 2σ"
    assert verdict(16.0, 0.3, 14.5, 0.2) == ("differs", pytest.approx(1.5 / math.hypot(0.3, 0.2)))
    assert verdict(30.0, 17.0, 14.5, 0.2)[0] == "not resolved at this N"  # error > 10 % of 14.5 s
    assert verdict(None, None, 2.628, 0.002)[0] == "not resolved at this N"
    # a precise root far outside its fit window is an extrapolation, not a sign change: not
    # resolved, z still reported
    v, z = verdict(-55.6, 0.5, 14.5, 0.2, in_window=False)
    assert v == "not resolved at this N" and z == pytest.approx(-70.1 / math.hypot(0.5, 0.2))


def test_sign_change_rows_flag_roots_outside_the_fit_window():
    inside = _row("t*", "k", "s", 19.5, 0.9, 14.5, 0.2, 400, "x", fit_window=(10.0, 20.0))
    assert inside["in_fit_window"] and inside["verdict"] == "differs" and inside["reason"] is None
    near = _row("t*", "k", "s", 6.58, 0.76, 8.13, 0.04, 400, "x", fit_window=(7.0, 9.0))
    assert near["in_fit_window"]                       # 0.55 of its error before the window
    far = _row("t*", "k", "s", -55.6, 18.0, 14.5, 0.2, 30, "x", fit_window=(10.0, 20.0))
    assert not far["in_fit_window"] and far["verdict"] == "not resolved at this N"
    assert "outside its fit window" in far["reason"]
    assert _row("V", "k", "s", 40.0, 0.1, 2.6, 0.002, 9, "x")["in_fit_window"]  # no window: no rule


def test_paired_sign_change_reports_both_roots_and_whether_they_lie_in_the_window():
    # lambda(t) = a (t - t0) per run, exactly linear: the roots are t0 of each series
    t = np.arange(0.0, 25.0, 0.5)
    runs = 8
    base = np.tile(0.1 * (t - 15.0), (runs, 1))
    shifted = np.tile(0.1 * (t - 17.0), (runs, 1))
    d = paired_difference(t, base, shifted, [(10.0, 20.0)], (10.0, 20.0), 50, 0)["sign_change"]
    assert d["roots_s"] == pytest.approx([15.0, 17.0]) and d["value"] == pytest.approx(2.0)
    assert d["in_fit_window"] is True
    far = np.tile(0.001 * (t + 40.0), (runs, 1))        # crosses zero at -40 s
    d = paired_difference(t, base, far, [(10.0, 20.0)], (10.0, 20.0), 50, 0)["sign_change"]
    assert d["roots_s"][1] == pytest.approx(-40.0) and d["in_fit_window"] is False


@pytest.mark.parametrize("extra, needle", [
    (["--variant", "a"], "--variant 'a' must be NAME=FILE"),
    (["--variant", "a=/nonexistent.h5"], "--variant a: file /nonexistent.h5 does not exist"),
])
def test_bad_variant_is_a_one_line_error(files, extra, needle, tmp_path, capsys):
    out = tmp_path / "rep"
    assert cli_main(["study", "reproduction", "--reference", str(files["ref"]), "--out", str(out),
                     *extra, *TINY]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not out.exists() and not (tmp_path / "rep.md").exists()


def test_missing_reference_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GRANCHAOS_REFERENCE_DIR", str(tmp_path))
    assert cli_main(["study", "reproduction", "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: no reference ensemble") and "\n" not in err


def test_an_observable_in_the_file_is_paired_with_lambda(files, tmp_path):
    """f/g: a file holding onset/blocks/lambda_si (here lambda + 0.5 1/s, written by hand) gives
    a paired difference of exactly 0.5 1/s in every window, with zero error."""
    import shutil

    ref = tmp_path / "ref-with-lambda-si.h5"
    shutil.copy(files["ref"], ref)
    with h5py.File(ref, "a") as f:
        g = f["onset/blocks"]
        g.create_dataset("lambda_si", data=g["lambda"][...] + 0.5).attrs["units"] = "1/s"
    out = tmp_path / "rep"
    assert cli_main(["study", "reproduction", "--reference", str(ref), "--out", str(out), *TINY]) == 0
    s = json.loads((out / "study.json").read_text())
    o = s["observables"]["lambda_si"]
    assert o["present"] and o["file_label"] == "reference" and o["runs"] == 4
    filled = [w for w in o["windows"] if w["difference"] is not None]
    assert filled and all(w["difference"] == pytest.approx(0.5, abs=1e-12) for w in filled)
    assert all(w["err"] == pytest.approx(0.0, abs=1e-12) for w in filled if w["err"] is not None)
    md = (tmp_path / "rep.md").read_text()
    assert "f: metric in SI units, m and m/s (observable lambda_si), in the reference file" in md


def test_run_ranges():
    from granchaos.study import run_ranges

    assert run_ranges(range(40)) == "0–39"
    assert run_ranges([100, 0, 1, 2, 5, 7, 8]) == "0–2, 5, 7–8, 100"
    assert run_ranges([]) == "none"


def test_readme_results_table_is_the_study_table():
    """README.md's results table is docs/reproduction.md's (scripts/readme_results.py copies it;
    numbers are never typed by hand)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "scripts" / "readme_results.py"), "--check"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def _pair_variant_study(files, tmp_path, name, tables, runs):
    """A pair ensemble of `runs` runs with config `tables` (seed 0, as the reference), then the
    study of the reference with it as variant `name`: (its path, study.json, the page)."""
    toml = write_toml(tmp_path / f"{name}.toml", tables)
    path = tmp_path / f"{name}.h5"
    assert cli_main(["ensemble", "pair", "--runs", str(runs), "--seed", "0", "--bin", str(BIN),
                     "--config", str(toml), "--out", str(path), "--scheduler", "serial",
                     "--quiet"]) == 0
    out = tmp_path / "rep"
    assert cli_main(["study", "reproduction", "--reference", str(files["ref"]), "--out", str(out),
                     "--variant", f"{name}={path}", *TINY]) == 0
    return path, json.loads((out / "study.json").read_text()), (tmp_path / "rep.md").read_text()


def test_growth_rate_variant_is_paired_and_named(files, tmp_path):
    """Variant f as an ensemble with lyapunov.growth_rate = 'si_metric' (the record lambda is
    lambda_si of the same runs): paired with the reference (same trajectories), its window
    differences are the per-run block differences, and the observable line points at it."""
    f_path, s, md = _pair_variant_study(files, tmp_path, "f",
                                        {**SMALL_ENSEMBLE, "lyapunov": {"growth_rate": "si_metric"}}, 4)
    (v,) = s["variants"]
    assert v["change"] == "lyapunov.growth_rate = 'si_metric'" and v["paired"]["runs"] == 4
    _assert_paired_on_blocks(files["ref"], f_path, v["paired"])
    assert ("- f: metric in SI units, m and m/s (observable lambda_si): measured as variant f above "
            "(lyapunov.growth_rate = 'si_metric').") in md
    assert "g: no rattler exclusion (observable lambda_all), in the reference file" in md


def test_projected_rattlers_pair_variant_is_paired_at_onset_and_decay(files, tmp_path):
    """Variant i (lyapunov.project_rattlers = true, issue 26 item 2) as a pair ensemble: the
    trajectories are the reference's, so both records are paired run by run; each window
    difference is the per-run block difference of lambda, the projection changes lambda (some
    window differs from zero), and the page has a decay table for it."""
    i_path, s, md = _pair_variant_study(files, tmp_path, "i",
                                        {**SMALL_ENSEMBLE, "lyapunov": {"project_rattlers": True}}, 3)
    (v,) = s["variants"]
    assert v["change"] == "lyapunov.project_rattlers = True" and v["paired"]["runs"] == 3
    _assert_paired_on_blocks(files["ref"], i_path, v["paired"], "onset")
    dec = v["paired"]["decay"]
    assert dec["runs"] == 3 and len(dec["windows"]) == len(s_decay_windows(files["ref"]))
    _assert_paired_on_blocks(files["ref"], i_path, dec, "decay")
    assert any(w["difference"] not in (None, 0.0) for w in v["paired"]["windows"] + dec["windows"])
    assert "**variant i (lyapunov.project_rattlers = True), decay record**, 3 runs" in md


def s_decay_windows(path):
    """The decay windows of the study for the file at path (those of the reproduce check)."""
    from granchaos.report import read_ensemble
    from granchaos.study import decay_windows

    return decay_windows(read_ensemble(path))


def test_session_cost_reports_the_latest_computing_session_alone(tmp_path):
    from granchaos.ensemble_file import session_cost

    sessions = [{"started": "2026-12-15T20:00:00+00:00", "git_commit": "aaa", "runs": 20,
                 "compute_s": 2000.0},
                {"started": "2026-12-17T20:00:00+00:00", "git_commit": "bbb", "runs": 10,
                 "compute_s": 300.0},
                {"started": "2026-12-17T21:00:00+00:00", "git_commit": "ccc", "merged": 2}]
    path = tmp_path / "s.h5"
    with h5py.File(path, "w") as f:
        f.attrs["sessions"] = json.dumps(sessions)
    c = session_cost(path)
    assert c["sessions"] == 2 and c["runs"] == 30
    assert c["core_s_per_run"] == pytest.approx(2300.0 / 30)
    assert c["latest"]["git_commit"] == "bbb"                  # the merge computed nothing
    assert c["latest"]["core_s_per_run"] == pytest.approx(30.0)
    assert c["latest"]["core_hours_per_100_runs"] == pytest.approx(100 * 30.0 / 3600)


def test_planned_variant_without_its_file_is_not_yet_computed(study):
    """Variant h (model.coulomb_cap = 'elastic', issue 26 item 4) is planned; not given, the page
    lists it as not yet computed instead of failing.  The pair variant a carries its decay sign
    change (onset-only d none)."""
    _, s, md = study
    assert [v["name"] for v in s["pending_variants"]] == ["h", "i", "j", "k", "l"]
    assert ("- variant h (model.coulomb_cap = 'elastic', pair ensemble, "
            "`studies/reproduction/variants/h-elastic-cap.toml`): not yet computed") in md
    a, d = s["variants"]
    assert d["decay_sign_change"] is None and d["decay_difference_from_reference"] is None
    if a["decay_sign_change"] is not None:
        assert "| a | protocol.perturb_at = 'record_start' | 4 |" in md


def test_elastic_cap_pair_variant_is_a_trajectory_variant(files, tmp_path):
    """Variant h computed as a pair ensemble (onset and decay) on the reference's seeds: its
    trajectories differ (not paired), it is no longer pending, and its change is named."""
    h_path, s, _ = _pair_variant_study(
        files, tmp_path, "h",
        {**SMALL_ENSEMBLE, "model": {**SMALL_ENSEMBLE["model"], "coulomb_cap": "elastic"}}, 3)
    (v,) = s["variants"]
    assert v["change"] == "model.coulomb_cap = 'elastic'" and v["paired"] is None
    assert v["kind"] == "pair" and [p["name"] for p in s["pending_variants"]] == ["i", "j", "k", "l"]
    with h5py.File(files["ref"]) as a, h5py.File(h_path) as b:
        assert not np.array_equal(a["onset/blocks/V"][:3], b["onset/blocks/V"][...])
        assert "decay" in b


def test_readings_put_variants_and_finite_perturbations_on_one_scale(files, study, tmp_path, capsys):
    """The readings section: the paired variant a's fit-window difference of lambda is the mean
    over runs of each run's window-mean block difference, the independent d's is the difference
    of the two means; finite perturbations of the reference's runs join as rows (eps = 1e-8
    within 1e-3 of |lambda| of the tangent, as the exact limit must be), and runs of another
    ensemble seed are refused in one line."""
    from conftest import SMALL_ENSEMBLE, write_toml
    from granchaos.reproduce import run_window_means

    _, s, md = study
    rows = {r["reading"]: r for r in s["readings"]["rows"]}
    a, d = rows["variant a"], rows["variant d"]
    assert a["how"] == "paired" and d["how"] == "independent ensemble"
    t0, t1 = s["params"]["onset_fit"]
    with h5py.File(files["ref"]) as f, h5py.File(files["a"]) as g, h5py.File(files["d"]) as h:
        bt = f["onset/blocks/t"][...]
        la, lb = f["onset/blocks/lambda"][...], g["onset/blocks/lambda"][...]
        ld = h["onset/blocks/lambda"][...]
    want = np.nanmean(run_window_means(bt, lb, (t0, t1)) - run_window_means(bt, la, (t0, t1)))
    assert a["onset"]["value"] == pytest.approx(want, rel=1e-9, abs=1e-12)
    want_d = (np.nanmean(run_window_means(bt, ld, (t0, t1)))
              - np.nanmean(run_window_means(bt, la, (t0, t1))))
    assert d["onset"]["value"] == pytest.approx(want_d, rel=1e-9, abs=1e-12)
    assert d["decay"] is None  # an onset ensemble has no decay record
    assert "## What was tried, and the gap that remains" in md

    toml = write_toml(tmp_path / "small.toml", SMALL_ENSEMBLE)
    fin = tmp_path / "finite.h5"
    assert cli_main(["finite", "--config", str(toml), "--protocol", "pair", "--into", str(fin),
                     "--index", "0", "--runs", "4", "--epsilon", "1e-8", "1e-3", "--every", "10",
                     "--bin", "0.01", "--quiet"]) == 0
    out = tmp_path / "rep"
    assert cli_main(["study", "reproduction", "--reference", str(files["ref"]), "--out", str(out),
                     "--finite", str(fin), *TINY]) == 0
    s2 = json.loads((out / "study.json").read_text())
    rows = {r["reading"]: r for r in s2["readings"]["rows"]}
    small, big = rows["finite ε = 1e-08, n = 10"], rows["finite ε = 1e-03, n = 10"]
    assert small["runs"] == 4 and big["runs"] == 4
    lam = abs(np.nanmean(run_window_means(bt, la, (t0, t1))))
    for rec in ("onset", "decay"):
        assert abs(small[rec]["value"]) <= 1e-3 * max(lam, 1.0), rec
    assert s2["readings"]["finite_files"] == [str(fin)]
    assert "finite ε = 1e-08, n = 10" in (tmp_path / "rep.md").read_text()

    other = tmp_path / "other-seed.h5"
    assert cli_main(["finite", "--config", str(toml), "--protocol", "pair", "--into", str(other),
                     "--ensemble-seed", "1", "--index", "0", "--runs", "2", "--epsilon", "1e-8",
                     "--every", "10", "--bin", "0.01", "--quiet"]) == 0
    capsys.readouterr()
    assert cli_main(["study", "reproduction", "--reference", str(files["ref"]), "--out",
                     str(tmp_path / "bad"), "--finite", str(other), *TINY]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "not the same trajectories" in err and "\n" not in err


def test_compare_with_shift():
    """z0 = value/err, z_shift = (shift - value)/hypot(err, shift_err); a reading moves at
    |z0| >= 2 and reaches the shift at |z_shift| < 2."""
    from granchaos.study_readings import compare_with_shift

    c = compare_with_shift({"value": 0.1, "err": 0.05}, {"value": 0.3, "err": 0.02})
    assert c["z_zero"] == pytest.approx(2.0) and c["moves"] is True
    assert c["z_shift"] == pytest.approx(0.2 / np.hypot(0.05, 0.02)) and c["reaches"] is False
    c = compare_with_shift({"value": 0.28, "err": 0.05}, {"value": 0.3, "err": 0.02})
    assert c["reaches"] is True
    assert compare_with_shift(None, {"value": 0.3, "err": 0.02})["z_zero"] is None
