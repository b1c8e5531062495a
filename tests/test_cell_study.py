"""The shear-cell study (granchaos.cell_study, cell_study_page; sweeps of kind "shear").

Checked here:

* the crossing phi* of a mean over runs through zero, on synthetic lines y = a (phi - phi0) plus
  Gaussian noise over runs: phi* within 3 of its bootstrap errors of phi0, the error within 30 %
  of the propagated sigma / (sqrt(2 n) a), no crossing reported for a line without one;
* the slips of a synthetic stress series (sawtooth loading, known drops, small noise): every drop
  above the threshold found at its time (to one sample) and none below it; a run at rest has
  none; lambda_1 of a run is the record mean of lambda_all;
* sweeps of kind "shear": one-line errors, and a tiny sweep end to end (run -> report), whose
  page is written between the markers of an existing markdown file, whose spectrum sweep's
  lambda_1 equals the one-vector sweep's record mean of lambda_all on the same runs, and whose
  JSON holds every number of the tables.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from granchaos import cell_study as cs
from granchaos.sweep import SweepError, load_spec

rng = np.random.default_rng(2)


def test_zero_crossing_of_synthetic_lines():
    phi = np.array([0.76, 0.78, 0.80, 0.82, 0.84])
    a, phi0, sigma, n = 100.0, 0.81, 2.0, 40
    found, errs = [], []
    for rep in range(20):
        per_run = [a * (p - phi0) + sigma * rng.standard_normal(n) for p in phi]
        c = cs.zero_crossing(phi, per_run, n_boot=300, seed=rep)
        assert c["bracket"] == [0.80, 0.82]
        found.append(c["value"])
        errs.append(c["err"])
        assert abs(c["value"] - phi0) <= 3 * c["err"]
    # halfway between two values each mean's noise s = sigma / sqrt(n) moves the interpolated root
    # by s / (2 a) (d phi* / d y = h y_other / (y_1 - y_0)^2 = 1 / (2 a)): both, s / (sqrt(2) a)
    expected = sigma / np.sqrt(n) / (np.sqrt(2) * a)
    assert np.median(errs) == pytest.approx(expected, rel=0.3)
    flat = cs.zero_crossing(phi, [5.0 + rng.standard_normal(n) for _ in phi], n_boot=50)
    assert flat["value"] is None and flat["bracket"] is None


def _sawtooth(n_blocks: int, dt: float, drops: list[tuple[int, float]], base: float, noise: float):
    """A stress series loading at a constant rate and dropping by `size` at block `i`."""
    x = np.full(n_blocks, base)
    rate = 0.0175 * base  # the four big drops below are unloaded again over the record
    level = base
    for k in range(n_blocks):
        level += rate
        for i, size in drops:
            if k == i:
                level -= size
        x[k] = level
    return x + noise * rng.standard_normal(n_blocks)


def test_slips_of_synthetic_stress_series():
    dt, n = 0.05, 400
    t = (np.arange(n) + 0.5) * dt
    base = 1e-2
    big = [(60, 1.8 * base), (150, 1.5 * base), (260, 2.0 * base), (330, 1.7 * base)]
    small = [(100, 0.1 * base), (200, 0.15 * base)]  # far below the threshold: not slips
    stress = np.stack([_sawtooth(n, dt, big + small, base, 1e-5),
                       np.full(n, 3e-9) + 1e-10 * rng.standard_normal(n)])  # run 1 at rest
    lam_all = rng.standard_normal((2, n)) + np.array([[2.0], [-1.0]])
    rec = cs.CellRecords(t, {"lambda": lam_all, "lambda_all": lam_all,
                             "V": 0.01 + 1e-4 * rng.standard_normal((2, n)),
                             "stress": stress, "T_ring1": -stress}, np.array([0, 1]))
    params = cs.CellEventParams(drop_fraction=0.5)
    threshold = params.drop_fraction * np.median(stress[0])
    assert min(d for _, d in big) > 1.5 * threshold and max(d for _, d in small) < 0.5 * threshold
    found = cs.detect_cell_events(rec, params)
    # the drop is the maximum just before block i (the last sample before the fall)
    assert np.allclose(found["slips"][0], [t[i - 1] for i, _ in big], atol=dt + 1e-12)
    assert found["slips"][1].size == 0 and found["bursts"][1].size == 0
    a = cs.run_averages(rec)
    assert np.array_equal(a["sheared"], [True, False])
    assert a["lambda_1"] == pytest.approx(lam_all.mean(axis=1))


def test_period_average_removes_the_bump_period():
    """A sinusoid of period P samples (P not an integer) averages to below 2 % of its amplitude
    away from the edges (the discrete boxcar's leak), a constant and a line stay as they are;
    the bump period of a cell is 2 pi / (n omega)."""
    from granchaos import Config
    from granchaos.config import GeometryParams

    n = 400
    k = np.arange(n)
    for period in (9.31, 4.6, 12.0):
        y = cs.period_average(3.0 + 0.01 * k + np.sin(2 * np.pi * k / period), period)
        inner = slice(20, n - 20)
        assert np.allclose(y[inner], (3.0 + 0.01 * k)[inner], atol=0.02)
    assert np.allclose(cs.period_average(np.full((2, n), 5.0), 7.7), 5.0, rtol=1e-14)
    cfg = Config(geometry=GeometryParams(kind="couette", r_inner=0.05, r_outer=0.15,
                                         d_wall=0.012, inner_omega=0.5))
    assert cs.bump_period(cfg) == pytest.approx(2 * np.pi / (27 * 0.5))


def test_shear_sweep_errors(tmp_path):
    spec = tmp_path / "s.toml"
    head = ('[sweep]\nname = "x"\nparameter = "geometry.phi"\nvalues = [0.7]\nruns = 3\n'
            'seed = 0\nbin = 0.1\nout = "d"\n')
    cell = '[geometry]\nkind = "couette"\n'
    for extra, needle in (('kind = "nope"\n', "unknown protocol"),
                          ('kind = "shear"\n[sweep.analysis]\nwindow = 0.5\n', "window rule"),
                          ('[sweep.report]\nspectrum = "a.toml"\n', "non-pair")):
        spec.write_text(head + extra + cell)
        with pytest.raises(SweepError) as e:
            load_spec(spec)
        assert needle in str(e.value) and "\n" not in str(e.value)


CELL_TOML = """
[protocol]
block = 0.05
[geometry]
kind = "couette"
r_inner = 0.03
r_outer = 0.084
d_wall = 0.012
phi = 0.80
inner_omega = 0.5
compress_overlap = 0.06
shear_lead_in = 0.5
shear_duration = 3.0
"""


def _sweep(tmp_path, name, extra_cfg="", **keys):
    (tmp_path / f"{name}-cell.toml").write_text(CELL_TOML + extra_cfg)
    body = "\n".join(f"{k} = {v}" for k, v in keys.items())
    (tmp_path / f"{name}.toml").write_text(
        f'[sweep]\nname = "{name}"\nkind = "shear"\nparameter = "geometry.phi"\n'
        f'values = [0.78, 0.80]\nseed = 0\nconfig = "{name}-cell.toml"\nout = "data/{name}"\n'
        + body + "\n")
    return tmp_path / f"{name}.toml"


def test_tiny_shear_sweep_end_to_end(tmp_path):
    from granchaos.cell_study_page import BEGIN, END, cell_report
    from granchaos.sweep import run_sweep

    spectrum = _sweep(tmp_path, "spectrum", "[lyapunov]\nvectors = 2\nqr_every = 5\n",
                      runs=3, bin=3.0)
    main = _sweep(tmp_path, "phi", runs=3, bin=0.5)
    (tmp_path / "phi.toml").write_text((tmp_path / "phi.toml").read_text()
                                       + '[sweep.report]\nspectrum = "spectrum.toml"\n')
    for path in (spectrum, main):
        prog = run_sweep(load_spec(path), scheduler="serial", progress=False)
        assert prog.runs_new == 6
    page = tmp_path / "page.md"
    page.write_text(f"# Kept title\n\nkept text\n\n{BEGIN}\nold\n{END}\n\nkept tail\n")
    r = cell_report(load_spec(main), tmp_path / "out", markdown=page, command="test")
    text = page.read_text()
    assert text.startswith("# Kept title\n\nkept text") and text.endswith("kept tail\n")
    assert "old" not in text and "| 0.8 | 90 | 3 |" in text and "s/run" in text
    data = json.loads((tmp_path / "out" / "cell.json").read_text())
    rows = {g["label"]: g for g in data["global"]}
    assert set(rows) == {"0.78", "0.8"} and all(g["runs"] == 3 for g in rows.values())
    for row in r["spectrum"]["rows"]:
        one = row["lambda_1_one_vector"]
        # the same vector 0 renormalised every 5 steps instead of every step: the same growth
        assert row["exponents"][0]["value"] == pytest.approx(one, rel=1e-9, abs=1e-9)
    assert (tmp_path / "out" / "exponents.png").is_file()
