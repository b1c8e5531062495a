"""Sweeps (granchaos.sweep): the window rule, refused specs, and a tiny sweep run, stopped,
resumed and reported.

The window-rule tests use synthetic lambda-bar(t) lines and V(t) parabolas whose roots and minima
are known; the sweep tests use the tiny drum of tests/test_ensemble.py (60 disks, 40 wall disks,
T = 36 s, records of 0.1 s; ~0.1-0.3 s per pair run) at T = 36 s and 18 s, two runs each.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from granchaos import analysis as A
from granchaos.cli import main as cli_main
from granchaos.config import Config
from granchaos.study import root_in_window
from granchaos.formats.run_file import provenance
from granchaos.sweep import (SweepError, WindowRule, check_specs, fold_sweep, load_spec, run_sweep,
                             sweep_status, value_config)
from granchaos.sweep_report import first_robust_upcrossing, sweep_report

PERIODS = (1800.0, 900.0, 450.0, 225.0, 112.5, 56.25)
"""Periods [s] of the window-rule tests: the study's five, and one slower than the paper's."""

PAPER_ONSET_S, PAPER_SIGN_CHANGE_S, PAPER_DECAY_LAG_S = 2.628, 14.5, 3.13
"""The paper's avalanche onset and onset sign change at T = 900 s, and its decay lag [s]."""


# ------------------------------------------------------------------------------ window rule

def test_rule_gives_the_papers_windows_and_records_at_900_s():
    rule, base = WindowRule(), Config()
    assert rule.windows(base, 900.0) == {"onset_fit": (10.0, 20.0), "onset_V_fit": (1.0, 4.0),
                                         "decay_fit": (7.0, 9.0)}
    assert rule.records(base, 900.0) == {"onset_duration": 25.0, "decay_rotating": 5.0,
                                         "decay_total": 15.0}
    # the value 900 of a period sweep is Table 1 itself, so the shipped reference can stand for it
    cfg = value_config({}, base, "model.period", 900, rule)
    assert cfg.to_json() == Config().to_json()
    assert cfg.protocol.equilibration_angle == 1.0  # a fixed angle: 2.5 s at 900 s


@pytest.mark.parametrize("period", PERIODS)
def test_rule_windows_scale_with_the_drum_angle(period):
    rule, base = WindowRule(), Config()
    s = period / 900.0
    w, rec = rule.windows(base, period), rule.records(base, period)
    assert w["onset_fit"] == pytest.approx((10.0 * s, 20.0 * s), rel=1e-15)
    assert w["onset_V_fit"] == pytest.approx((1.0 * s, 4.0 * s), rel=1e-15)
    stop = rec["decay_rotating"]
    assert w["decay_fit"] == pytest.approx((stop + 2.0, stop + 4.0), rel=1e-15)  # seconds after the stop
    assert rec["decay_total"] - stop == pytest.approx(10.0, rel=1e-15)
    assert rec["onset_duration"] == pytest.approx(25.0 * max(1.0, s), rel=1e-15)
    assert w["onset_fit"][1] <= rec["onset_duration"] and w["decay_fit"][1] <= rec["decay_total"]


def _grid(duration_s: float, dt: float = 0.01) -> np.ndarray:
    return dt * (np.arange(int(round(duration_s / dt))) + 0.5)


@pytest.mark.parametrize("period", PERIODS)
def test_rule_windows_find_an_angle_scaled_root_and_minimum(period):
    """A lambda-bar line through zero at 14.5 s * s and a V parabola with its minimum at
    2.628 s * s (the paper's times at 900 s, at the same drum angle): fits over the rule's
    windows return them to rounding, and with noise within 4 of their errors."""
    rule, base = WindowRule(), Config()
    s = period / 900.0
    w, rec = rule.windows(base, period), rule.records(base, period)
    t = _grid(rec["onset_duration"])
    t_star, t_min = PAPER_SIGN_CHANGE_S * s, PAPER_ONSET_S * s
    lam = 0.02 / s * (t - t_star)                      # 1/s; slope in 1/s^2 grows as the drum speeds up
    V = 1e-3 + 4e-4 / s**2 * (t - t_min) ** 2           # m/s
    fit = A.linear_zero_crossing(t, lam, w["onset_fit"])
    vmin = A.parabola_minimum(t, V, w["onset_V_fit"])
    assert fit.t_star == pytest.approx(t_star, rel=1e-9)
    assert vmin.t_min == pytest.approx(t_min, rel=1e-9)
    assert root_in_window(fit.t_star, fit.t_star_err, w["onset_fit"])
    rng = np.random.default_rng(int(period * 4))
    noisy = A.linear_zero_crossing(t, lam + rng.normal(0, 0.01, t.size), w["onset_fit"])
    assert abs(noisy.t_star - t_star) < 4 * noisy.t_star_err
    noisy_V = A.parabola_minimum(t, V + rng.normal(0, 2e-5, t.size), w["onset_V_fit"])
    assert abs(noisy_V.t_min - t_min) < 4 * noisy_V.t_min_err
    # decay: lambda-bar falls through zero 3.13 s after the stop, whatever the period
    stop = rec["decay_rotating"]
    td = _grid(rec["decay_total"])
    dfit = A.linear_zero_crossing(td, -0.05 * (td - stop - PAPER_DECAY_LAG_S), w["decay_fit"])
    assert dfit.t_star - stop == pytest.approx(PAPER_DECAY_LAG_S, rel=1e-9)


def test_a_lag_that_does_not_scale_is_flagged_not_hidden():
    """If the sign change stayed 11.87 s after an angle-scaled onset, at T = 56.25 s it would lie
    far outside the rule's onset window: the fitted root is outside it (marked), the record still
    holds the crossing, and the window-free robust up-crossing finds it."""
    rule, base = WindowRule(), Config()
    period = 56.25
    s = period / 900.0
    w, rec = rule.windows(base, period), rule.records(base, period)
    t = _grid(rec["onset_duration"])
    t_star = PAPER_ONSET_S * s + (PAPER_SIGN_CHANGE_S - PAPER_ONSET_S)
    assert t_star < rec["onset_duration"]
    lam = np.tanh((t - t_star) / 2.0)
    fit = A.linear_zero_crossing(t, lam, w["onset_fit"])
    assert not root_in_window(fit.t_star, fit.t_star_err, w["onset_fit"])
    assert first_robust_upcrossing(t, lam, PAPER_ONSET_S * s) == pytest.approx(t_star, abs=1e-6)


def test_robust_upcrossing_skips_short_positive_excursions():
    t = _grid(10.0)
    lam = np.where((t > 2.0) & (t < 2.5), 1.0, t - 6.005)  # a 0.5 s blip, then a line through 6.005
    assert first_robust_upcrossing(t, lam, 0.0) == pytest.approx(6.005, abs=1e-9)
    assert first_robust_upcrossing(t, -np.ones_like(t), 0.0) is None
    assert first_robust_upcrossing(t, t - 9.5, 0.0) is None  # positive for less than 1 s before the end


# ------------------------------------------------------------------------------ specs

TINY_TABLES = """
[model]
n_mobile = 60
n_wall = 40
period = 36.0
[settle]
speed = 5e-3
hold = 0.05
max_time = 10.0
[protocol]
equilibration_angle = 1.0
onset_duration = 0.1
decay_rotating = 0.05
decay_total = 0.1
block = 0.01
"""

TINY_ANALYSIS = """
[sweep.analysis]
reference_period = 36.0
onset_fit = [0.04, 0.09]
onset_V_fit = [0.01, 0.06]
decay_fit = [0.06, 0.09]
window = 0.03
narrow_window = 0.01
bootstrap = 50
"""


def write_spec(path: Path, *, name="tiny", parameter="model.period", values="[36, 18]", runs=2,
               chunk=2, seed=11, out="chunks", tables=TINY_TABLES, extra="", bin=0.01) -> Path:
    path.write_text(f"""[sweep]
name = "{name}"
parameter = "{parameter}"
values = {values}
runs = {runs}
chunk = {chunk}
seed = {seed}
bin = {bin}
out = "{out}"
{extra}{TINY_ANALYSIS}{tables}""")
    return path


@pytest.mark.parametrize("changes, message", [
    ({"parameter": "model.frobnicate"}, r"unknown field model.frobnicate"),
    ({"parameter": "period"}, r"must be a config field section.key"),
    ({"values": "[36, -5]"}, r"sweep.values\[1\] = -5: model.period = -5.0 s must be positive"),
    ({"parameter": "model.mu", "values": "[0.44, 'lots']"}, r"sweep.values\[1\] = 'lots': model.mu"),
    ({"values": "[36, 18, 36.0]"}, r"sweep.values\[2\] = 36.0 repeats value 36"),
    ({"values": "[]"}, r"sweep.values = \[\] must be a non-empty list"),
    ({"parameter": "protocol.onset_duration", "values": "[0.1]"}, r"set by the sweep's window rule"),
    ({"extra": "colour = 'red'\n"}, r"unknown key sweep.colour"),
    ({"bin": "1e308"}, r"sweep.bin with sweep.values\[0\] = 36: --bin 1e\+308 s is inf time steps"),
    ({"extra": "[sweep.reuse]\n\"18\" = \"missing.h5\"\n"}, r"sweep.reuse.18: .*missing.h5 does not exist"),
])
def test_refused_specs_are_one_line_errors_and_write_nothing(tmp_path, capsys, changes, message):
    spec = write_spec(tmp_path / "bad.toml", **changes)
    with pytest.raises(SweepError, match=message):
        load_spec(spec)
    assert cli_main(["sweep", "run", str(spec), "--scheduler", "serial", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]  # nothing written


def test_two_specs_writing_the_same_files_are_refused(tmp_path, capsys):
    a = write_spec(tmp_path / "a.toml")
    b = write_spec(tmp_path / "b.toml", values="[18, 9]")
    with pytest.raises(SweepError, match=r"both write .*/period-18-seed11.h5: two specs"):
        check_specs([load_spec(a), load_spec(b)])
    assert cli_main(["sweep", "run", str(a), str(b), "--scheduler", "serial", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert not (tmp_path / "chunks").exists()
    check_specs([load_spec(a), load_spec(write_spec(tmp_path / "c.toml", seed=12))])  # other seed: fine


# ------------------------------------------------------------------------------ a tiny sweep

def _same_statistics(a: Path, b: Path) -> None:
    """Two ensemble files hold the same runs, and the same statistics and blocks to 1e-12
    relative (Chan merges of the same runs grouped differently differ by rounding only; NaN
    where the other has NaN), integers exactly."""
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert list(fa.attrs["runs_done"]) == list(fb.attrs["runs_done"])
        for name in ("onset", "decay"):
            def walk(g, h, prefix):
                for key in g:
                    if isinstance(g[key], h5py.Group):
                        walk(g[key], h[key], f"{prefix}/{key}")
                    else:
                        x, y = g[key][()], h[key][()]
                        if x.dtype.kind == "f":
                            np.testing.assert_allclose(x, y, rtol=1e-12, atol=0, equal_nan=True,
                                                       err_msg=f"{prefix}/{key}")
                        else:
                            assert np.array_equal(x, y), f"{prefix}/{key}"
            walk(fa[name], fb[name], name)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 2-value x 2-run sweep stopped after its first batch, then resumed to the end."""
    d = tmp_path_factory.mktemp("sweep")
    spec = load_spec(write_spec(d / "tiny.toml"))
    stopped = run_sweep(spec, scheduler="serial", batch_size=1, max_batches=1, progress=False)
    states = [[c["state"] for c in row["chunks"]] for row in sweep_status(spec)]
    status_partial = cli_main(["sweep", "status", str(spec.path)])
    resumed = run_sweep(spec, scheduler="serial", progress=False)
    status_done = cli_main(["sweep", "status", str(spec.path)])
    again = run_sweep(spec, scheduler="serial", progress=False)
    return {"dir": d, "spec": spec, "stopped": stopped, "states": states, "resumed": resumed,
            "again": again, "status_rc": (status_partial, status_done)}


def test_sweep_stops_resumes_and_equals_an_uninterrupted_sweep(tiny, tmp_path):
    spec = tiny["spec"]
    assert tiny["stopped"].interrupted and tiny["stopped"].runs_new == 1
    assert tiny["states"] == [["partial"], ["missing"]]
    assert tiny["status_rc"] == (1, 0)  # `granchaos sweep status`: 1 while incomplete
    assert not tiny["resumed"].interrupted and tiny["resumed"].runs_new == 3
    assert tiny["again"].runs_new == 0 and tiny["again"].chunks_skipped == 2
    assert [row["runs_done"] for row in sweep_status(spec)] == [2, 2]
    names = sorted(p.name for p in spec.out.iterdir())
    assert names == ["period-18-seed11-runs00000-00001.h5", "period-36-seed11-runs00000-00001.h5"]
    straight = load_spec(write_spec(tmp_path / "straight.toml"))
    assert cli_main(["sweep", "run", str(straight.path), "--scheduler", "serial", "--quiet"]) == 0
    for name in names:
        _same_statistics(spec.out / name, straight.out / name)
    with h5py.File(spec.out / names[0], "r") as f:  # the config inside is the value's
        assert json.loads(f.attrs["config"])["model"]["period"] == 18.0


def test_existing_files_of_another_ensemble_are_refused(tiny, capsys):
    other = write_spec(tiny["dir"] / "other.toml", tables=TINY_TABLES.replace("period = 36.0",
                                                                               "period = 36.0\nmu = 0.3"))
    before = {p.name: p.stat().st_mtime_ns for p in tiny["spec"].out.iterdir()}
    assert cli_main(["sweep", "run", str(other), "--scheduler", "serial", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "exists and belongs to another ensemble" in err and "model.mu" in err and err.count("\n") == 1
    assert {p.name: p.stat().st_mtime_ns for p in tiny["spec"].out.iterdir()} == before


def test_report_rows_windows_and_figures(tiny):
    spec, d = tiny["spec"], tiny["dir"]
    r = sweep_report(spec, d / "report", command="test")
    assert [v["label"] for v in r["values"]] == ["36", "18"]
    assert [v["runs"] for v in r["values"]] == [2, 2]
    slow, fast = r["values"]
    assert slow["windows_s"]["onset_fit"] == [0.04, 0.09]
    assert fast["windows_s"]["onset_fit"] == pytest.approx([0.02, 0.045], rel=1e-15)
    assert fast["windows_s"]["decay_fit"] == slow["windows_s"]["decay_fit"] == [0.06, 0.09]
    assert fast["omega_rad_per_s"] == pytest.approx(2 * np.pi / 18.0, rel=1e-15)
    for v in r["values"]:
        assert v["runs_per_core_hour"] > 0
        for branch in ("onset", "decay"):
            assert set(v[branch]) >= {"start", "sign_change", "lag", "spearman", "root_in_fit_window"}
        s = json.loads(Path(v["summary"]).read_text())
        assert s["analysis"]["onset_fit_s"] == v["windows_s"]["onset_fit"]  # analysed at its windows
        assert s["source"]["runs_done"] == 2
        drum = v["drum_frame"]["levels"]["0.5"]  # both runs recorded V_drum; 0.1 s < the 1 deg hold
        assert drum["runs"] == 2 and drum["runs_without_V_drum"] == 0 and drum["onset"]["value"] is None
    c = r["collapse"]  # two runs per value: offsets, no bootstrap verdict
    assert c["V_drum"]["runs"] == [2, 2] and c["V_drum"]["collapses"] is None
    assert abs(sum(c["V_drum"]["offsets"])) < 1e-9  # offsets are about their mean
    # two runs: no bootstrap, no resolved lag trend
    assert r["trend"]["onset"]["verdict"] == "not resolved at this N"
    table = (d / "report" / "summary.md").read_text().splitlines()
    assert len(table) == 2 + 2 and table[2].startswith("| 36 | 2 |") and table[3].startswith("| 18 | 2 |")
    md = (d / "report.md").read_text()
    assert "36: N = 2, 18: N = 2" in md and "not resolved at this N" in md
    for name in ("estimates", "fig5", "curves"):
        png = d / "report" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 200_000
        assert f"]({Path('report') / png.name})" in md
    assert json.loads((d / "report" / "sweep.json").read_text())["format"] == "granchaos-sweep/1"


def test_merged_chunks_give_the_same_estimates_as_one_file(tiny):
    """Chunks of one run each, merged by the report, give the analysis of the 2-run files."""
    d = tiny["dir"]
    one = sweep_report(tiny["spec"], d / "one", command="test")
    split = load_spec(write_spec(d / "split.toml", chunk=1, out="split"))
    assert len(split.chunks()) == 4
    run_sweep(split, scheduler="serial", progress=False)
    merged = sweep_report(split, d / "merged", command="test")
    for a, b in zip(one["values"], merged["values"]):
        assert b["runs"] == a["runs"] == 2 and len(b["files"]) == 2
        for branch in ("onset", "decay"):
            for key in ("start", "sign_change", "lag"):
                x, y = a[branch][key], b[branch][key]
                if x is None or x["value"] is None:
                    assert y is None or y["value"] is None
                else:
                    assert y["value"] == pytest.approx(x["value"], rel=1e-9, abs=1e-12)


def test_a_reused_file_stands_for_its_value_and_must_match_it(tiny):
    d = tiny["dir"]
    reuse = '[sweep.reuse]\n"36" = "chunks/period-36-seed11-runs00000-00001.h5"\n'
    spec = load_spec(write_spec(d / "reuse.toml", out="reuse-out", extra=reuse))
    assert [c.label for c in spec.chunks()] == ["18"]
    rows = sweep_status(spec)
    assert rows[0]["reused"].endswith("period-36-seed11-runs00000-00001.h5") and rows[0]["runs_done"] == 2
    with pytest.raises(SweepError, match=r"sweep.reuse.36: .* made with seed 11, not 12"):
        load_spec(write_spec(d / "reuse-bad.toml", out="reuse-out", seed=12, extra=reuse))
    wrong = '[sweep.reuse]\n"18" = "chunks/period-36-seed11-runs00000-00001.h5"\n'
    with pytest.raises(SweepError, match=r"sweep.reuse.18: .*config differs.*model.period"):
        load_spec(write_spec(d / "reuse-bad.toml", out="reuse-out", extra=wrong))
    assert not (d / "reuse-out").exists()


def test_lag_trend_verdicts_on_known_lags():
    """The weighted line of lag against omega: slope and error of exact synthetic lags."""
    from granchaos.sweep_report import lag_trend

    def row(label, omega, lag, err, in_window=True):
        b = {"root_in_fit_window": in_window, "lag": {"value": lag, "err": err}}
        return {"label": label, "omega_rad_per_s": omega, "onset": b, "decay": b}

    falling = [row("a", 0.01, 12.0, 0.5), row("b", 0.02, 10.0, 0.5), row("c", 0.04, 6.0, 0.5)]
    t = lag_trend(falling)
    assert t["slope"] == pytest.approx(-200.0, rel=1e-12) and t["verdict"] == "lag decreases with speed"
    # equal errors: var(slope) = sigma^2 / sum (omega - mean)^2
    om = np.array([0.01, 0.02, 0.04])
    assert t["err"] == pytest.approx(0.5 / np.sqrt(np.sum((om - om.mean()) ** 2)), rel=1e-12)
    noisy = [row("a", 0.01, 12.0, 5.0), row("b", 0.02, 10.0, 5.0)]
    assert lag_trend(noisy)["verdict"] == "not resolved at this N"
    rising = [row("a", 0.01, 6.0, 0.5), row("b", 0.04, 12.0, 0.5), row("c", 0.02, 0.0, 0.1, False)]
    t = lag_trend(rising)
    assert t["values"] == ["a", "b"] and t["verdict"] == "lag increases with speed"
    assert lag_trend([row("a", 0.01, 6.0, 0.5)])["verdict"] == "not resolved at this N"
    # a sweep of another field: the line against the swept value (here gamma_t in kg/s)
    by_value = [dict(row("a", 0.007, 8.0, 0.5), value=0.075), dict(row("b", 0.007, 5.0, 0.5), value=0.3)]
    t = lag_trend(by_value, against="value", name="gamma_t")
    assert t["slope"] == pytest.approx(-3.0 / 0.225, rel=1e-12)
    assert t["err"] == pytest.approx(0.5 * np.sqrt(2) / 0.225, rel=1e-12)
    assert t["verdict"] == "lag decreases with gamma_t" and t["against"] == "value"


def test_rigid_rotation_speed_of_a_known_pile():
    """V of mobile disks turning rigidly about the wall ring's centre: |ω| sqrt(Σ r_i²)."""
    from types import SimpleNamespace

    from granchaos.sweep_report import rigid_rotation_speed

    centre = np.array([0.3, -0.2])
    ring = centre + 0.5 * np.stack([np.cos(np.arange(12) * np.pi / 6),
                                    np.sin(np.arange(12) * np.pi / 6)], axis=1)
    mobile = centre + np.array([[0.1, 0.0], [0.0, -0.2], [0.3, 0.4]])
    snap = SimpleNamespace(positions=np.concatenate([mobile, ring]),
                           is_wall=np.r_[np.zeros(3, bool), np.ones(12, bool)])
    expected = 0.7 * np.sqrt(0.1**2 + 0.2**2 + 0.5**2)
    assert rigid_rotation_speed(snap, -0.7) == pytest.approx(expected, rel=1e-14)
    assert rigid_rotation_speed(None, 1.0) is None


def test_failed_runs_are_named_in_the_page():
    """A value's failed runs appear with their reasons, not silently left out of N."""
    from granchaos.sweep_report import _failed_lines

    r = {"parameter": "model.gamma_t",
         "values": [{"label": "0.3", "failed": {}},
                    {"label": "0.6", "failed": {"12": "did not settle", "7": "did not settle"}}]}
    lines = _failed_lines(r)
    assert lines[1] == "**Failed runs:**"
    assert lines[3:] == ["- model.gamma_t = 0.6: run 7 failed (did not settle); not in N.",
                         "- model.gamma_t = 0.6: run 12 failed (did not settle); not in N."]
    assert _failed_lines({"parameter": "x", "values": [{"label": "1", "failed": {}}]}) == []


def test_status_counts_failed_runs_as_final(tmp_path, capsys):
    """A chunk whose runs failed (here: the pile cannot settle in 0.01 s) is done: `sweep status`
    exits 0 and names the failures, so scripts/sweep-background.sh stops instead of looping."""
    tables = TINY_TABLES.replace("max_time = 10.0", "max_time = 0.01")
    spec = load_spec(write_spec(tmp_path / "fail.toml", values="[36]", tables=tables))
    run_sweep(spec, scheduler="serial", progress=False)
    row = sweep_status(spec)[0]
    assert row["runs_done"] == 0 and row["runs_failed"] == 2 and row["complete"]
    capsys.readouterr()
    assert cli_main(["sweep", "status", str(spec.path)]) == 0
    assert "0 of 2 runs (2 failed)" in capsys.readouterr().out


def test_folded_chunks_are_one_file_with_the_same_statistics(tiny, capsys):
    """A value's finished chunks fold into one file (one copy of each datum); the sweep then
    computes only the runs after it, and the folded file holds the statistics of the same runs
    computed in one file (tiny's, to 1e-12 relative)."""
    d = tiny["dir"]
    spec = load_spec(write_spec(d / "fold.toml", chunk=1, out="fold"))
    run_sweep(spec, labels=["36"], scheduler="serial", progress=False)
    run_sweep(spec, labels=["18"], max_chunks=1, scheduler="serial", progress=False)
    assert cli_main(["sweep", "fold", str(spec.path)]) == 0
    out = capsys.readouterr().out
    assert "model.period = 36: runs 0-1 in" in out and "model.period = 18: runs 0-0 in" in out
    assert sorted(p.name for p in spec.out.iterdir()) == ["period-18-seed11.h5", "period-36-seed11.h5"]
    assert [(c.label, c.first) for c in spec.chunks()] == [("18", 1)]  # only the runs not folded
    rows = sweep_status(spec)
    assert [r["runs_done"] for r in rows] == [2, 1] and [r["complete"] for r in rows] == [True, False]
    assert [c["state"] for c in rows[1]["chunks"]] == ["folded", "missing"]
    assert cli_main(["sweep", "status", str(spec.path)]) == 1
    assert "0-0 folded, 1-1 missing" in capsys.readouterr().out
    run_sweep(spec, scheduler="serial", progress=False)
    assert fold_sweep(spec, prov=provenance(), command="test") == [
        f"model.period = 18: runs 0-1 in {spec.out / 'period-18-seed11.h5'}"]
    assert fold_sweep(spec, prov=provenance(), command="test") == []  # nothing left to fold
    assert sorted(p.name for p in spec.out.iterdir()) == ["period-18-seed11.h5", "period-36-seed11.h5"]
    assert cli_main(["sweep", "status", str(spec.path)]) == 0
    for label in ("36", "18"):
        _same_statistics(spec.folded_path(label), tiny["spec"].out / f"period-{label}-seed11-runs00000-00001.h5")
        assert spec.files_of(label) == [spec.folded_path(label)]
    with pytest.raises(SweepError, match=r"--value 7 is not one of sweep.values \(36, 18\)"):
        fold_sweep(spec, labels=[spec.label_of(7)], prov=provenance())
