"""Event detectors and event-triggered averages (granchaos.events, Issue 22 item 4) on synthetic
series whose events are known: positions and counts, no miss above threshold, false-event rates
in pure noise against their analytic bounds, and a known response shape recovered by the
triggered average within its bootstrap error."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from granchaos import events as ev
from granchaos.analysis import moving_average, window_samples

DT = 0.01  # s, the sample spacing of the drum's per-run records


def _times(n: int) -> np.ndarray:
    return DT * np.arange(n)


# ------------------------------------------------------------------------- avalanche onset

def _logistic_run(rng, t_on, v_rest=0.056, rise=1.5, tau=0.3, noise=0.002, n=2500):
    """V(t) = v_rest (1 + rise * logistic((t - t50) / tau)) + white noise, where t50 is placed
    so that the noiseless smoothed curve crosses 1.25 v_rest exactly at t_on."""
    t = _times(n)
    # logistic(u) = 0.25 / rise  <=>  u = -ln(4 rise - 1); the Eq. (2) average of a logistic
    # deviates from it by O((width / tau)^2): exact level crossing computed numerically below.
    clean = lambda t50: v_rest * (1 + rise / (1 + np.exp(-(t - t50) / tau)))  # noqa: E731
    t50 = t_on + tau * np.log(4 * rise - 1)
    q = window_samples(0.5, DT)
    smooth = moving_average(clean(t50), q)
    i = np.nonzero(smooth >= 1.25 * v_rest)[0][0]
    exact = t[i - 1] + (1.25 * v_rest - smooth[i - 1]) / (smooth[i] - smooth[i - 1]) * DT
    return t, clean(t50) + rng.normal(scale=noise, size=n), exact, smooth, q


def test_avalanche_onset_recovers_the_crossing_of_a_noisy_rise():
    rng = np.random.default_rng(11)
    errors = []
    for t_on in rng.uniform(3.0, 20.0, size=40):
        t, V, exact, smooth, q = _logistic_run(rng, t_on)
        found = ev.avalanche_onset(t, V, rest=1.0, rise=0.25, smooth=0.5)
        assert found.count == 1
        errors.append(found.times[0] - exact)
    # timing error = smoothed noise / slope of the smoothed curve at the crossing, plus the
    # O(noise / sqrt(rest samples)) error of the median level
    slope = np.max(np.gradient(smooth, DT))  # [m/s per s], an upper bound of the local slope
    sigma_t = 0.002 / np.sqrt(2 * q + 1) / (0.25 * slope)
    assert np.max(np.abs(errors)) < 5 * sigma_t + DT
    assert abs(np.mean(errors)) < 5 * sigma_t / np.sqrt(len(errors)) + 0.5 * DT


def test_avalanche_onset_ignores_a_pile_that_never_rises():
    rng = np.random.default_rng(2)
    t = _times(2500)
    V = 0.056 * (1 + 0.03 * np.sin(2 * np.pi * t / 7)) + rng.normal(scale=0.002, size=t.size)
    assert ev.avalanche_onset(t, V).count == 0


def test_avalanche_onset_is_not_fooled_by_single_bin_spikes():
    rng = np.random.default_rng(3)
    t, V, exact, _, _ = _logistic_run(rng, 12.0)
    V[300] = 5 * V[300]  # a 0.01 s spike at 3 s, far above the crossing level
    found = ev.avalanche_onset(t, V)  # default 0.2 s average: 21 samples
    # the spike raises the average by 4 V_rest / 21 = 0.19 V_rest < 0.25 V_rest; the onset
    # found is the real one (the default smoothing moves it from the 0.5 s one by < 0.1 s)
    assert found.count == 1 and abs(found.times[0] - exact) < 0.1
    V[300] = 7 * V[300] / 5  # 6 V_rest / 21 = 0.29 V_rest: now the spike is the "onset"
    assert ev.avalanche_onset(t, V).times[0] == pytest.approx(3.0, abs=0.11)


def test_avalanche_onset_rejects_bad_input():
    t = _times(100)
    with pytest.raises(ev.EventError, match="rise"):
        ev.avalanche_onset(t, np.ones(100), rise=-1)
    with pytest.raises(ev.EventError, match="shape"):
        ev.avalanche_onset(t, np.ones(99))
    with pytest.raises(ev.EventError, match="resting level"):
        ev.avalanche_onset(t, np.zeros(100), rest=0.5)


# ---------------------------------------------------------------------------------- bursts

def _pulse_train(rng, starts, amplitudes, n, noise=1.0, decay=0.05, drift=True):
    """White noise + a slow drift + pulses a * exp(-(t - t_i)/decay) starting at t_i exactly."""
    t = _times(n)
    x = rng.normal(scale=noise, size=n)
    if drift:
        x += 3.0 * np.sin(2 * np.pi * t / 60.0)  # slow against the 2 s running median
    for t0, a in zip(starts, amplitudes):
        i = int(round(t0 / DT))
        x[i:] += a * np.exp(-(t[i:] - t[i]) / decay)
    return t, x


def test_bursts_finds_every_pulse_above_threshold_at_its_start():
    rng = np.random.default_rng(5)
    n = 60_000  # 600 s
    starts = np.sort(rng.choice(np.arange(5.0, 595.0, 5.0), size=100, replace=False))
    # every peak at least 4 noise spreads above the k = 5 threshold: P(miss) <= Phi(-4) = 3e-5
    amplitudes = rng.uniform(9.0, 20.0, size=starts.size)
    t, x = _pulse_train(rng, starts, amplitudes, n)
    found = ev.bursts(t, x, k=5.0, baseline=2.0, refractory=0.5)
    assert found.spread == pytest.approx(1.0, rel=0.05)  # MAD of the residual = noise sigma
    # false bursts in 6e4 samples at k = 5: expected <= 6e4 Phi(5)(1 - Phi(5)) = 0.017
    assert found.count == starts.size
    # the upward crossing lies between the sample before the pulse and the pulse itself
    assert np.all(found.times > starts - DT - 1e-9) and np.all(found.times <= starts + 1e-9)
    # the peak residual is the amplitude plus one noise sample (and the running median's
    # small shift): within 5 noise spreads
    assert np.max(np.abs(found.size - amplitudes)) < 5.0


def test_bursts_false_rate_in_pure_noise_is_below_the_analytic_bound():
    rng = np.random.default_rng(6)
    n, k = 200_000, 4.0
    t = _times(n)
    found = ev.bursts(t, rng.normal(size=n), k=k, baseline=2.0, refractory=0.0)
    # upward crossings of k sigma by independent Gaussians: n Phi(k) (1 - Phi(k)) expected;
    # a count above the Poisson 99.9 % quantile of that mean would break the stated rate
    expected = n * scipy.stats.norm.cdf(k) * scipy.stats.norm.sf(k)
    assert found.count <= scipy.stats.poisson.ppf(0.999, expected)
    # and with the same noise at k = 3 the count matches the formula (it is not trivially 0)
    found3 = ev.bursts(t, rng.normal(size=n), k=3.0, baseline=2.0, refractory=0.0)
    mean3 = n * scipy.stats.norm.cdf(3.0) * scipy.stats.norm.sf(3.0)
    assert abs(found3.count - mean3) < 5 * np.sqrt(mean3) + 0.05 * mean3


def test_bursts_of_a_series_without_any_burst_is_empty():
    """Gaussian noise with k = 50 spreads (a crossing is impossible in 2000 samples): no burst,
    an empty Events (not an error)."""
    rng = np.random.default_rng(8)
    t = _times(2000)
    found = ev.bursts(t, rng.normal(size=t.size), k=50.0)
    assert found.count == 0 and found.times.size == 0 and found.ends.size == 0


def test_bursts_refractory_time_merges_close_pulses():
    rng = np.random.default_rng(7)
    t, x = _pulse_train(rng, [10.0, 10.3, 20.0], [15.0, 15.0, 15.0], 3000, drift=False)
    merged = ev.bursts(t, x, k=5.0, refractory=0.5)
    split = ev.bursts(t, x, k=5.0, refractory=0.2)
    assert merged.count == 2 and split.count == 3
    assert merged.times[0] == pytest.approx(10.0, abs=DT) and merged.ends[0] > 10.3


def test_bursts_span_restricts_detection():
    rng = np.random.default_rng(8)
    t, x = _pulse_train(rng, [5.0, 15.0, 25.0], [15.0] * 3, 3000, drift=False)
    found = ev.bursts(t, x, k=5.0, span=(10.0, 30.0))
    assert found.count == 2 and np.all(found.times > 10.0)


# ------------------------------------------------------------------------------- drops

def _sawtooth(rng, drop_times, drop_sizes, n, rate=2.0, noise=0.01):
    """Torque rising at `rate` [unit/s] and dropping instantaneously by each size at each time,
    plus white noise of spread `noise` (rate * DT = 2 noise spreads per sample)."""
    t = _times(n)
    x = rate * t
    for t0, s in zip(drop_times, drop_sizes):
        x[t >= t0] -= s
    return t, x + rng.normal(scale=noise, size=n)


def test_drops_finds_every_drop_above_threshold_and_no_small_one():
    rng = np.random.default_rng(9)
    n = 40_000  # 400 s
    big_t = np.arange(4.0, 396.0, 4.0) + rng.uniform(-0.5, 0.5, size=98)
    big = rng.uniform(0.5, 6.0, size=big_t.size)       # all >= 0.5 = 50 noise spreads
    small_t = big_t[:-1] + 2.0
    small = rng.uniform(0.05, 0.25, size=small_t.size)  # all < 0.3 = threshold
    t, x = _sawtooth(rng, np.concatenate([big_t, small_t]), np.concatenate([big, small]), n)
    found = ev.drops(t, x, threshold=0.3)
    assert found.count == big_t.size
    # the peak is the last sample before the drop, or one of the few before it that noise
    # lifts above it (each sample back is 2 spreads lower: P(3 back) = Phi(-6/sqrt 2) = 1e-5)
    t_last = np.floor(big_t / DT - 1e-9) * DT
    assert np.all(np.abs(found.times - t_last) <= 3 * DT + 1e-9)
    assert np.all(found.ends - found.times <= 3 * DT + 1e-9)
    # size = drop + the rise over the sample(s) between peak and trough +- noise
    assert np.max(np.abs(found.size - big)) < 2 * 2.0 * DT + 8 * 0.01


def test_drops_threshold_in_noise_spreads():
    rng = np.random.default_rng(10)
    t, x = _sawtooth(rng, [10.0, 20.0, 30.0], [1.0, 1.0, 1.0], 4000)
    found = ev.drops(t, x, k=20.0)  # threshold = 20 x 0.01 (spread from the increments)
    # the increments are rate*dt + noise differences: their MAD / sqrt(2) is the noise spread
    # (the constant rate*dt shifts the median, not the MAD)
    assert found.spread == pytest.approx(0.01, rel=0.05)
    assert found.count == 3 and found.threshold == pytest.approx(20 * found.spread)


def test_drops_in_pure_noise_stay_below_the_union_bound():
    rng = np.random.default_rng(12)
    n, k = 10_000, 10.0
    # P(any drop) <= n^2 / 2 * P(Z > k / sqrt 2) = 3.9e-5 per series
    bound = n**2 / 2 * scipy.stats.norm.sf(k / np.sqrt(2))
    assert bound < 1e-4
    total = sum(ev.drops(_times(n), rng.normal(size=n), k=k).count for _ in range(10))
    assert total == 0
    # at k = 4 the zigzag does find noise "drops" (the detector is not inert)
    assert ev.drops(_times(n), rng.normal(size=n), k=4.0).count > 10


def test_drops_needs_one_threshold():
    t = _times(10)
    with pytest.raises(ev.EventError, match="exactly one"):
        ev.drops(t, np.arange(10.0))
    with pytest.raises(ev.EventError, match="exactly one"):
        ev.drops(t, np.arange(10.0), threshold=1.0, k=2.0)


# ---------------------------------------------------------------------- triggered averages

def _response(lag):
    """A known response: a dip before the event, a peak after it, zero beyond |lag| > 1.5 s."""
    return np.where(np.abs(lag) < 1.5,
                    -0.8 * np.exp(-((lag + 0.5) / 0.2) ** 2) + 1.5 * np.exp(-((lag - 0.3) / 0.25) ** 2),
                    0.0)


def test_triggered_average_recovers_a_known_response_within_its_bootstrap_error():
    rng = np.random.default_rng(13)
    runs, n, noise, T = 30, 3000, 1.0, 1.0
    t = _times(n)
    x = rng.normal(scale=noise, size=(runs, n))
    y = np.zeros((runs, n))  # a second series, its response the negative of the first
    events = []
    for r in range(runs):
        # 1-4 events per run at least 3 s apart (their responses never overlap), off the grid
        k = rng.integers(1, 5)
        ev_t = np.sort(rng.choice(np.arange(3.0, 28.0, 3.0), size=k, replace=False))
        ev_t = ev_t + rng.uniform(-0.4, 0.4, size=k) * DT
        events.append(ev_t)
        for te in ev_t:
            i = int(np.rint(te / DT))
            x[r] += _response(t - t[i])
            y[r] -= _response(t - t[i])
    y += rng.normal(scale=noise, size=(runs, n))
    avg = ev.triggered_average(t, {"x": x, "y": y}, events, T, n_boot=400, seed=1,
                               units={"x": "1", "y": "1"})
    n_events = sum(e.size for e in events)
    assert avg.events == n_events and avg.runs == runs
    assert np.all(avg.count == n_events)  # every window lies inside its record
    truth = _response(avg.lag)
    # each lag: mean of n_events independent noise samples -> error noise / sqrt(n_events)
    assert np.median(avg.err["x"]) == pytest.approx(noise / np.sqrt(n_events), rel=0.2)
    z = (avg.mean["x"] - truth) / avg.err["x"]
    assert np.max(np.abs(z)) < 4.5  # 201 lags: P(any |z| > 4.5) ~ 1e-3
    assert 0.55 < np.mean(np.abs(z) < 1.0) < 0.80  # calibrated 1-sigma coverage
    assert np.max(np.abs((avg.mean["y"] + truth) / avg.err["y"])) < 4.5
    # the statistics of the average: the mean over lags 0..0.6 s and the lag of the rise
    value, err, _ = ev.bootstrap_statistic(
        avg, "x", lambda lag, m: ev.window_mean(lag, m, (0.0, 0.6)), n_boot=400, seed=2)
    exact = ev.window_mean(avg.lag, truth, (0.0, 0.6))
    assert abs(value - exact) < 4 * err
    assert err == pytest.approx(noise / np.sqrt(n_events * 61), rel=0.3)
    # a statistic of two series drawn jointly: x + y has no response and half the noise var
    # of 2 independent series -> its window mean is 0 within its error
    both, both_err, _ = ev.bootstrap_statistic(
        avg, ["x", "y"], lambda lag, a, b: ev.window_mean(lag, a + b, (0.0, 0.6)), n_boot=400)
    assert abs(both) < 4 * both_err
    assert both_err == pytest.approx(np.sqrt(2) * err, rel=0.3)
    # the smoothed average and its band follow the smoothed truth
    sm = ev.smoothed_average(avg, "x", 0.21, n_boot=400)
    truth_sm = moving_average(truth, window_samples(0.21, DT))
    assert np.max(np.abs(sm["mean"] - truth_sm) / sm["err"]) < 4.5
    assert np.median(sm["err"]) < 0.5 * np.median(avg.err["x"])  # 21 lags averaged


def test_triggered_average_windows_past_the_record_ends_count_fewer_events():
    t = _times(1000)
    x = np.tile(t, (3, 1))  # x = t: the average at lag L is mean(t_event) + L exactly
    events = [np.array([0.2]), np.array([5.0]), np.array([9.9])]
    avg = ev.triggered_average(t, {"x": x}, events, 0.5, n_boot=10)
    lag0 = np.nonzero(np.isclose(avg.lag, 0.0))[0][0]
    assert avg.count[0] == 2 and avg.count[lag0] == 3 and avg.count[-1] == 2
    assert avg.mean["x"][lag0] == pytest.approx((0.2 + 5.0 + 9.9) / 3, abs=1e-12)
    assert avg.mean["x"][0] == pytest.approx((5.0 + 9.9) / 2 - 0.5, abs=1e-12)


def test_triggered_average_needs_events_in_three_runs():
    t = _times(100)
    with pytest.raises(ev.EventError, match="at least 3 runs"):
        ev.triggered_average(t, {"x": np.zeros((3, 100))}, [[0.5], [], [0.2]], 0.1)


def test_crossing_before_peak_of_known_shapes():
    lag = DT * np.arange(-300, 301)
    bump = np.exp(-((lag - 1.0) / 0.5) ** 2)  # peak at 1 s
    # through zero: y = bump - 0.5 crosses at 1 - 0.5 sqrt(ln 2) (smoothing with a 0.05 s window
    # moves it by O(width^2 y'' / 24 / y') < 1e-3 s)
    t0 = 1.0 - 0.5 * np.sqrt(np.log(2.0))
    got = ev.crossing_before_peak(lag, bump - 0.5, (-3.0, 3.0), level=0.0, smooth=0.05)
    assert got == pytest.approx(t0, abs=2e-3)
    # half rise from the value at the window start (~0) to the peak (1): the same point
    assert ev.crossing_before_peak(lag, bump, (-3.0, 3.0), smooth=0.05) == pytest.approx(t0, abs=2e-3)
    assert np.isnan(ev.crossing_before_peak(lag, bump - 2.0, (-3.0, 3.0), level=0.0, smooth=0.05))
    assert ev.crossing_before_peak(lag, bump + 1.0, (-3.0, 3.0), level=0.0) == pytest.approx(-3.0)


def test_window_profile_of_a_step_response():
    rng = np.random.default_rng(14)
    runs, n = 20, 2000
    t = _times(n)
    events = [np.array([10.0]) for _ in range(runs)]
    x = np.where(t >= 10.0, 1.0, -1.0)[None, :] + rng.normal(scale=0.5, size=(runs, n))
    avg = ev.triggered_average(t, {"x": x}, events, 2.0, n_boot=300)
    means, errs = ev.window_profile(avg, "x", [-2.0, -1.0, 0.0, 1.0, 2.0], n_boot=300)
    # windows of 100 lags (101 in the last) of 20 runs: error 0.5 / sqrt(20 * 100)
    np.testing.assert_allclose(errs, 0.5 / np.sqrt(20 * 100), rtol=0.3)
    assert np.all(np.abs(means - [-1.0, -1.0, 1.0, 1.0]) < 4 * errs)
