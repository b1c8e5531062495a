"""`granchaos study compare` on tiny pair ensembles (conftest.SMALL_ENSEMBLE: 60 disks, 0.1 s
records, bins and blocks of 0.01 s) of Eq. (1) and of the static-friction spring: each model's
numbers are exactly those of `granchaos analyze` on its file, the differences are the values'
differences with errors in quadrature, the curves are Eq. (2) moving averages of the file's
run-averaged lambda, the markdown's numbers are the JSON's, and bad input is a one-line error.
Windows scaled to the 0.1 s records as in test_study."""
from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE, write_toml
from granchaos.cli import main as cli_main
from granchaos.compare import lag_verdict
from granchaos.study import fmt

TINY = ["--window", "0.03", "--narrow-window", "0.01", "--onset-fit", "0.02", "0.09",
        "--decay-fit", "0.06", "0.09", "--onset-V-fit", "0.01", "0.09", "--bootstrap", "60"]


def _ensemble(tmp, name, model=None):
    tables = {**SMALL_ENSEMBLE, "model": {**SMALL_ENSEMBLE["model"], **(model or {})}}
    toml = write_toml(tmp / f"{name}.toml", tables)
    out = tmp / f"{name}.h5"
    assert cli_main(["ensemble", "pair", "--runs", "4", "--seed", "0", "--bin", "0.01",
                     "--config", str(toml), "--out", str(out), "--scheduler", "serial", "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compare")
    return {"viscous": _ensemble(tmp, "viscous"), "spring": _ensemble(tmp, "spring", {"friction": "spring"})}


@pytest.fixture(scope="module")
def compared(files, tmp_path_factory):
    out = tmp_path_factory.mktemp("docs") / "friction"
    argv = ["study", "compare", f"viscous={files['viscous']}", f"spring={files['spring']}",  # noqa: E501
            "--out", str(out), *TINY]
    assert cli_main(argv) == 0
    return out, json.loads((out / "compare.json").read_text()), (out.parent / "friction.md").read_text()


def test_each_model_is_its_own_analysis(files, compared, tmp_path):
    out, s, _ = compared
    assert [m["label"] for m in s["models"]] == ["viscous", "spring"] and s["baseline"] == "viscous"
    assert s["models"][0]["change"] == "same config"
    assert s["models"][1]["change"] == "model.friction = 'spring'"
    for m in s["models"]:
        assert cli_main(["analyze", str(files[m["label"]]), "--out", str(tmp_path / m["label"]), *TINY]) == 0
        a = json.loads((tmp_path / m["label"] / "summary.json").read_text())
        for name in ("onset", "decay"):
            assert m[name]["sign_change"] == {"value": a[name]["sign_change"]["t_s"],
                                              "err": a[name]["sign_change"]["err_s"]}
            assert m[name]["lag"] == {"value": a[name]["lag"]["value_s"], "err": a[name]["lag"]["err_s"]}
        assert m["onset"]["start"]["value"] == a["onset"]["avalanche_onset"]["t_s"]
        assert m["decay"]["start"] == {"value": a["decay"]["decay_start"]["t_s"], "err": 0.0}
        assert m["runs"] == 4 and m["onset"]["spearman"]["runs"] == 4
        for name, sign in (("onset", 1.0), ("decay", -1.0)):
            assert m[name]["slope_per_s2"] == a[name]["sign_change"]["slope_per_s2"]
            root, (w0, w1) = m[name]["sign_change"]["value"], m[name]["fit_window_s"]
            err = m[name]["sign_change"]["err"] or 0.0
            inside = root is not None and w0 - 2 * err <= root <= w1 + 2 * err
            assert m[name]["root_in_fit_window"] == inside
            assert m[name]["lag_verdict"] == (lag_verdict(m[name]["lag"], m[name]["slope_per_s2"], sign)
                                              if inside or root is None else
                                              "no sign change in the fit window")


def test_differences_are_independent_errors_in_quadrature(compared):
    _, s, _ = compared
    base, other = s["models"]
    for name in ("onset", "decay"):
        for k in ("sign_change", "lag"):
            a, b, d = other[name][k], base[name][k], other["difference"][name][k]
            if not (other[name]["root_in_fit_window"] and base[name]["root_in_fit_window"]):
                assert d == {"value": None, "err": None, "z": None}  # extrapolated roots: not compared
                continue
            if a["value"] is None or b["value"] is None:
                assert d["value"] is None
                continue
            assert d["value"] == pytest.approx(a["value"] - b["value"], abs=1e-15)
            if a["err"] is not None and b["err"] is not None:
                assert d["err"] == pytest.approx(math.hypot(a["err"], b["err"]), rel=1e-15)
                assert d["z"] == pytest.approx(d["value"] / d["err"], rel=1e-15)


def test_curves_are_moving_averages_of_the_file(files, compared):
    """lambda-bar at a curve point equals the mean of the finite bin averages in its window
    (2q+1 bins, q = 1 for a 0.03 s window on 0.01 s bins), read straight from the file."""
    _, s, _ = compared
    for m in s["models"]:
        with h5py.File(files[m["label"]], "r") as f:
            for name in ("onset", "decay"):
                lam = f[f"{name}/lambda_mean"][...]
                cnt = f[f"{name}/lambda_count"][...]
                V = f[f"{name}/V_mean"][...]
                c = m["curves"][name]
                lam = np.where(cnt > 0, lam, np.nan)
                for j in range(1, len(c["t"]) - 1):
                    i = j * 5  # CURVE_STRIDE_S = 0.05 s on 0.01 s bins
                    if i + 1 >= lam.size:
                        break
                    expect = np.nanmean(lam[i - 1:i + 2]) if np.isfinite(lam[i - 1:i + 2]).any() else None
                    got = c["lambda_bar"][j]
                    assert (got is None and expect is None) or got == pytest.approx(expect, rel=1e-12)
                    assert c["V_bar"][j] == pytest.approx(V[i - 1:i + 2].mean(), rel=1e-12)


def test_markdown_states_the_json(compared):
    out, s, md = compared
    assert md.startswith("# Models side by side")
    for m in s["models"]:
        lag = m["onset"]["lag"]
        assert f"| {m['label']} | 4 |" in md
        if lag["value"] is not None:
            assert fmt(lag["value"], lag["err"]) in md
        assert f"**{m['onset']['lag_verdict']}**" in md
    assert "](friction/models.png)" in md
    with open(s["figure"][0], "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert (out / "viscous" / "summary.json").is_file() and (out / "spring" / "fig3.png").is_file()


def test_root_in_window():
    from granchaos.compare import root_in_window

    assert root_in_window(20.79, 2.4, (10, 20))          # 0.3 of its error beyond the end
    assert not root_in_window(-111.3, 42.0, (10, 20))    # 2.9 of its errors before the start
    assert root_in_window(15.0, None, (10, 20)) and not root_in_window(20.1, None, (10, 20))
    assert not root_in_window(None, None, (10, 20))


def test_lag_verdict():
    assert lag_verdict({"value": 3.0, "err": 1.0}) == "survives"
    assert lag_verdict({"value": -2.5, "err": 1.0}) == "reversed"
    assert lag_verdict({"value": 1.9, "err": 1.0}) == "not resolved"
    assert lag_verdict({"value": 1.0, "err": None}) == "not resolved"
    assert lag_verdict({"value": None, "err": None}) == "not resolved"
    # a line through zero in the other direction is not the paper's sign change
    assert lag_verdict({"value": 3.0, "err": 1.0}, slope=0.2, expected=-1.0) == \
        "no sign change in the paper's direction"
    assert lag_verdict({"value": 3.0, "err": 1.0}, slope=-0.2, expected=-1.0) == "survives"
    assert lag_verdict({"value": 3.0, "err": 1.0}, slope=0.2, expected=1.0) == "survives"


@pytest.mark.parametrize("argv, needle", [
    (["only={viscous}"], "at least two ensembles"),
    (["a={viscous}", "b=/nonexistent.h5"], "b: file /nonexistent.h5 does not exist"),
    (["a={viscous}", "{spring}"], "must be LABEL=FILE"),
    (["a={viscous}", "a={spring}"], "each LABEL must be given once"),
    (["a b={viscous}", "c={spring}"], "label 'a b' must be"),
    ([".x={viscous}", "c={spring}"], "label '.x' must be"),
])
def test_bad_input_is_a_one_line_error(files, argv, needle, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in argv]
    assert cli_main(["study", "compare", *argv, "--out", str(out), *TINY]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not out.exists() and not (tmp_path / "cmp.md").exists()


def test_config_change_reads_fields_a_file_predates_as_their_defaults():
    """A baseline written before a config field existed (the shipped reference's first chunks
    lack [lyapunov], model.friction, protocol.start, ...) differs from a newer file only in what
    the newer one changes."""
    from granchaos import Config
    from granchaos.study import _config_change

    old = Config().to_dict()
    del old["lyapunov"]
    for key in ("friction", "k_t", "rotation"):
        del old["model"][key]
    new = Config.from_dict({"model": {"friction": "spring"}}).to_dict()
    assert _config_change(old, Config().to_dict()) == "same config"
    assert _config_change(old, new) == "model.friction = 'spring'"
