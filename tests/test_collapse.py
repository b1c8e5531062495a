"""The collapse test of lambda-bar against a speed over a sweep (granchaos.collapse), on
synthetic block series built from one known curve lambda = f(log10 x)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from granchaos.collapse import collapse

PERIODS = (450.0, 225.0, 112.5, 56.25)


def _values(shifts, runs=12, noise=0.0, seed=0, nan_rows=0):
    """One value per period: x rises from 0.02 to ~1 m/s over 20 deg; lambda = -1 + 4 u + u^2
    (u = log10 x) + shift, per run with multiplicative noise on x and additive on lambda."""
    rng = np.random.default_rng(seed)
    out = []
    for period, shift in zip(PERIODS, shifts):
        omega = 2 * math.pi / period
        t = (np.arange(int(round(math.radians(20.0) / omega / 0.1))) + 0.5) * 0.1
        x = 0.02 * np.exp(np.degrees(omega) * t / 5.0)
        u = np.log10(x)
        lam = -1.0 + 4.0 * u + u * u + shift
        xs = x * (1 + noise * rng.standard_normal((runs, t.size)))
        ls = lam + 5 * noise * rng.standard_normal((runs, t.size))
        if nan_rows:
            xs = np.vstack([np.full((nan_rows, t.size), np.nan), xs])
            ls = np.vstack([ls[:nan_rows] + 99.0, ls])
        out.append((f"{period:g}", omega, t, xs, ls))
    return out


def test_one_curve_gives_zero_offsets_exactly():
    r = collapse(_values([0, 0, 0, 0]), n_boot=20)
    assert np.allclose(r["offsets"], 0.0, atol=1e-9) and r["spread"] < 1e-9 and r["rms"] < 0.05
    assert r["runs"] == [12, 12, 12, 12]


def test_noisy_runs_of_one_curve_collapse_within_errors():
    r = collapse(_values([0, 0, 0, 0], noise=0.05, seed=3), n_boot=200, seed=1)
    assert r["collapses"] is True
    assert all(abs(o) <= 3 * e for o, e in zip(r["offsets"], r["offset_errs"]))


def test_shifted_curves_do_not_collapse_and_their_shifts_are_recovered():
    shifts = np.array([1.5, 0.5, -0.5, -1.5])
    r = collapse(_values(shifts, noise=0.05, seed=4), n_boot=200, seed=2)
    assert r["collapses"] is False
    assert r["offsets"] == pytest.approx(shifts - shifts.mean(), abs=0.1)
    assert r["spread"] == pytest.approx(3.0, abs=0.15) and r["spread_err"] < 0.1


def test_runs_without_the_speed_are_left_out():
    with_old = collapse(_values([0, 1, 0, 1], noise=0.05, seed=5, nan_rows=2), n_boot=20, seed=0)
    alone = collapse(_values([0, 1, 0, 1], noise=0.05, seed=5), n_boot=20, seed=0)
    assert with_old["runs"] == alone["runs"] == [12] * 4
    assert with_old["offsets"] == pytest.approx(alone["offsets"], rel=1e-12)
    assert collapse(_values([0])[:1]) is None
