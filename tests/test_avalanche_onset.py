"""The drum-frame avalanche onset (granchaos.avalanche_onset) on synthetic block series with
known crossings, at the rotation periods of the study."""
from __future__ import annotations

import math

import numpy as np
import pytest

from granchaos.avalanche_onset import (drum_frame_onset, flowing_state, robust_upcrossing, smooth,
                                       smoothing_samples)

PERIODS = (900.0, 450.0, 225.0, 112.5, 56.25)
BLOCK_S = 0.1


def _ramps(period: float, runs: int = 6, onset_deg: float = 6.0, sign_deg: float = 4.0,
           record_deg: float = 20.0):
    """Block series whose R = <V_drum>/<V> = 0.1 + (0.4 / onset_deg) * angle crosses 0.5 at
    onset_deg, and whose lambda-bar = (angle - sign_deg) [1/s per deg] crosses 0 at sign_deg; each
    run has its own constant V, so R is exact only as a ratio of means."""
    omega = 2 * math.pi / period
    n = int(round(math.radians(record_deg) / omega / BLOCK_S))
    t = (np.arange(n) + 0.5) * BLOCK_S
    angle = np.degrees(omega) * t
    v = (1.0 + 0.1 * np.arange(runs))[:, None] * np.ones(n)
    ratio = 0.1 + 0.4 / onset_deg * angle
    lam = np.tile(angle - sign_deg, (runs, 1))
    return omega, t, ratio * v, v, lam


@pytest.mark.parametrize("period", PERIODS)
def test_known_onset_sign_change_and_lag_at_every_speed(period):
    """Linear ramps: linear interpolation and the centred moving average are exact, so t_a, t_l
    and the lag are the analytic ones to rounding; as angles they are the same at every T."""
    omega, t, vd, v, lam = _ramps(period)
    r = drum_frame_onset(t, vd, v, lam, omega, n_boot=50, seed=1)
    deg = np.degrees(omega)
    assert r["runs"] == 6 and r["runs_without_V_drum"] == 0
    assert r["onset"]["value"] == pytest.approx(6.0 / deg, rel=1e-9)
    assert r["sign_change"]["value"] == pytest.approx(4.0 / deg, rel=1e-9)
    assert r["lag"]["value"] == pytest.approx(-2.0 / deg, rel=1e-9)
    assert r["onset"]["deg"] == pytest.approx(6.0, rel=1e-9)
    assert r["lag"]["deg"] == pytest.approx(-2.0, rel=1e-9)
    # every replicate resamples runs that differ only by a factor of V: R and lambda-bar unchanged
    for key in ("onset", "sign_change", "lag"):
        assert r[key]["err"] < 1e-9 / deg and r[key]["unresolved_share"] == 0.0


def test_a_level_sets_its_crossing():
    omega, t, vd, v, lam = _ramps(225.0)
    r = drum_frame_onset(t, vd, v, lam, omega, level=0.3, n_boot=10)
    assert r["onset"]["deg"] == pytest.approx(0.2 / 0.4 * 6.0, rel=1e-9) and r["level"] == 0.3


def test_an_excursion_shorter_than_the_hold_is_not_the_onset():
    """R above R* for 0.5 deg (the hold is 1 deg) at 2 deg, then for good from 6 deg."""
    omega, t, vd, v, lam = _ramps(450.0)
    angle = np.degrees(omega) * t
    spike = (angle > 2.0) & (angle < 2.5)
    vd = np.where(spike, 0.8 * v, vd)
    r = drum_frame_onset(t, vd, v, lam, omega, n_boot=10)
    assert r["onset"]["deg"] == pytest.approx(6.0, rel=1e-9)
    assert drum_frame_onset(t, vd, v, lam, omega, hold_deg=0.3, n_boot=10)["onset"]["deg"] < 2.1


def test_runs_without_v_drum_are_left_out_and_counted():
    omega, t, vd, v, lam = _ramps(112.5)
    rng = np.random.default_rng(4)
    vd = vd * (1 + 0.05 * rng.standard_normal(vd.shape))
    old = np.full((3, t.size), np.nan)
    with_old = drum_frame_onset(t, np.vstack([old, vd]), np.vstack([v[:3] * 7.0, v]),
                                np.vstack([lam[:3] + 50.0, lam]), omega, n_boot=200, seed=2)
    alone = drum_frame_onset(t, vd, v, lam, omega, n_boot=200, seed=2)
    assert with_old["runs"] == 6 and with_old["runs_without_V_drum"] == 3
    for key in ("onset", "sign_change", "lag"):
        assert with_old[key]["value"] == alone[key]["value"]
    assert drum_frame_onset(t, old, v[:3], lam[:3], omega) is None


def test_bootstrap_error_shrinks_as_one_over_root_n():
    """Independent noise per run: the onset's bootstrap error at 4N is about half that at N."""
    def err(runs, seed):
        omega, t, vd, v, lam = _ramps(225.0, runs=runs)
        rng = np.random.default_rng(seed)
        vd = vd * (1 + 0.3 * rng.standard_normal(vd.shape))
        return drum_frame_onset(t, vd, v, lam, omega, n_boot=400, seed=seed)["onset"]["err"]

    ratio = np.median([err(64, s) for s in range(3)]) / np.median([err(16, s) for s in range(3)])
    assert 0.35 < ratio < 0.7


def test_too_few_runs_have_no_error_and_a_record_without_crossing_gives_none():
    omega, t, vd, v, lam = _ramps(56.25, runs=2)
    r = drum_frame_onset(t, vd, v, lam, omega)
    assert r["onset"]["err"] is None and r["onset"]["value"] is not None
    short = t < 0.9 * r["onset"]["value"]
    r = drum_frame_onset(t[short], vd[:, short], v[:, short], lam[:, short], omega)
    assert r["onset"]["value"] is None and r["lag"]["value"] is None


def test_robust_upcrossing_and_smooth_primitives():
    t = np.arange(10.0)
    y = np.array([-1, -1, 1, -1, -1, 1, 2, 3, 4, 5], float)
    assert robust_upcrossing(t, y, 0.0, hold_s=2.0) == pytest.approx(4.5)
    assert robust_upcrossing(t, y, 0.0, hold_s=0.5) == pytest.approx(1.5)
    assert robust_upcrossing(t, y, 6.0, hold_s=0.5) is None
    assert np.allclose(smooth(2.0 * t + 1.0, 5)[2:-2], (2.0 * t + 1.0)[2:-2], rtol=0, atol=1e-12)
    assert smooth(np.ones(7), 5) == pytest.approx(np.ones(7))


def test_smoothing_samples_is_the_odd_sample_count_of_the_window():
    """Eq. (2)'s 0.5 s window: 5 blocks of 0.1 s, 51 bins of 0.01 s (50 made odd), 3 blocks of
    0.25 s (2 made odd); a window below one block is one sample (no smoothing)."""
    for dt, want in ((0.1, 5), (0.01, 51), (0.25, 3), (1.0, 1)):
        t = 0.5 * dt + dt * np.arange(40)
        assert smoothing_samples(0.5, t) == want
        assert smoothing_samples(0.5, t) % 2 == 1
    assert smoothing_samples(0.5, [3.0]) == 1


def test_flowing_state_averages_the_last_window_per_run():
    """Blocks of 0.1 s over 25 s: V = 1, V_drum = 1.5 (run 0) and 1.3 (run 1) over the last 5 s
    and 0.1 before, lambda = 2 and 4 there (-1 before): R = 1.4 +- 0.1, lambda = 3 +- 1 (mean and
    standard error over the two runs); the blocks before the window do not enter."""
    t = 0.05 + 0.1 * np.arange(250)
    late = t >= t[-1] - 5.0
    v = np.ones((2, t.size))
    v_drum = np.where(late, np.array([[1.5], [1.3]]), 0.1)
    lam = np.where(late, np.array([[2.0], [4.0]]), -1.0)
    f = flowing_state(t, v_drum, v, lam)
    assert f["runs"] == 2 and f["window_s"] == 5.0
    assert f["ratio"]["value"] == pytest.approx(1.4, rel=1e-12)
    assert f["ratio"]["err"] == pytest.approx(0.1, rel=1e-12)
    assert f["lambda"]["value"] == pytest.approx(3.0, rel=1e-12)
    assert f["lambda"]["err"] == pytest.approx(1.0, rel=1e-12)
    one = flowing_state(t, v_drum[:1], v[:1], lam[:1])
    assert one["ratio"]["value"] == pytest.approx(1.5) and math.isnan(one["ratio"]["err"])
