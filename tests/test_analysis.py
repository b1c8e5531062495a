"""Tests of granchaos.analysis: Eq. (2), the low-pass filter, the fits of Figs. 3-4 and their errors."""
import numpy as np
import pytest

from granchaos import analysis as A

# 1-sigma coverage over N_REALIZATIONS fits: expected 0.683, binomial sd 0.033, band ~ +-2.5 sd.
N_REALIZATIONS = 200
COVERAGE_BAND = (0.60, 0.76)


# ---------------------------------------------------------------- moving average, Eq. (2)

def test_moving_average_interior_equals_convolution():
    y = np.random.default_rng(0).normal(size=300)
    q = 7
    out = A.moving_average(y, q)
    direct = np.convolve(y, np.ones(2 * q + 1) / (2 * q + 1), mode="valid")
    np.testing.assert_allclose(out[q:-q], direct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(A.moving_average(y, q, edges="nan")[q:-q], direct, rtol=0, atol=1e-12)


def test_moving_average_shrink_edges_average_existing_samples():
    y = np.random.default_rng(1).normal(size=50)
    q = 5
    out = A.moving_average(y, q, edges="shrink")
    for i in range(q):
        assert out[i] == pytest.approx(y[: i + q + 1].mean(), abs=1e-12)
        assert out[-1 - i] == pytest.approx(y[y.size - 1 - i - q:].mean(), abs=1e-12)
    # No zero padding: a constant series stays constant up to the very ends.
    np.testing.assert_allclose(A.moving_average(np.full(20, 3.0), 4), 3.0, atol=1e-12)


def test_moving_average_nan_edges_where_window_does_not_fit():
    y = np.arange(20.0)
    out = A.moving_average(y, 3, edges="nan")
    assert np.isnan(out[:3]).all() and np.isnan(out[-3:]).all()
    np.testing.assert_allclose(out[3:-3], y[3:-3], atol=1e-12)  # a linear ramp is its own average


def test_moving_average_q0_is_identity():
    y = np.random.default_rng(2).normal(size=10)
    np.testing.assert_allclose(A.moving_average(y, 0), y, atol=1e-15)


def test_moving_average_ignores_nan_samples():
    y = np.random.default_rng(3).normal(size=100)
    y[50] = np.nan
    q = 5
    out = A.moving_average(y, q)
    for i in (45, 50, 55):
        assert out[i] == pytest.approx(np.nanmean(y[i - q: i + q + 1]), abs=1e-12)
    clean = A.moving_average(np.where(np.isnan(y), 0.0, y), q)
    np.testing.assert_allclose(out[:45], clean[:45], atol=1e-12)  # windows without the NaN unchanged
    all_nan = np.ones(30)
    all_nan[10:20] = np.nan
    out = A.moving_average(all_nan, 2)
    assert np.isnan(out[12:18]).all() and np.isfinite(out[:12]).all() and out[11] == 1.0


def test_window_samples_width_is_closest_odd_multiple_of_dt():
    assert A.window_samples(0.5, 4e-5) == 6250  # 12500 samples: even, ties go to the wider window
    assert A.window_samples(dt=1e-3) == 250  # default width 0.5 s -> 501 samples
    for dt in (1e-3, 3.7e-3, 0.02, 0.11):
        for width in (0.05, 0.5, 1.3):
            if width < dt:
                continue
            q = A.window_samples(width, dt)
            best = min(abs((2 * k + 1) * dt - width) for k in range(0, int(width / dt) + 2))
            assert abs((2 * q + 1) * dt - width) == pytest.approx(best, abs=1e-12)


# ---------------------------------------------------------------- low-pass filter

def _direct_lowpass(y, n_keep):
    spectrum = np.fft.rfft(y)
    spectrum[n_keep:] = 0
    return np.fft.irfft(spectrum, n=y.size)


def test_lowpass_equals_direct_rfft_computation():
    rng = np.random.default_rng(4)
    n = 10_000
    x = np.arange(n) / n
    y = np.sin(2 * np.pi * 2 * x) + 0.5 * rng.normal(size=n)
    # n//2 + 1 = 5001 bins; 1e-3 of them -> 5.001 -> 5 bins kept.
    np.testing.assert_allclose(A.lowpass(y, keep_fraction=1e-3), _direct_lowpass(y, 5), atol=1e-12)
    # Odd length: 5000 bins; 1.1e-3 -> 5.5 rounds half up to 6.
    np.testing.assert_allclose(A.lowpass(y[:-1], keep_fraction=1.1e-3), _direct_lowpass(y[:-1], 6), atol=1e-12)


def test_lowpass_default_fraction_keeps_lowest_0008_percent():
    n = 625_000  # 25 s at dt = 4e-5 s: 312501 bins, 8e-5 of them = 25.00008 -> 25 kept (0..24)
    x = np.arange(n) / n
    inside = 0.3 + np.sin(2 * np.pi * 24 * x + 0.4)
    outside = np.sin(2 * np.pi * 25 * x)
    np.testing.assert_allclose(A.lowpass(inside), inside, atol=1e-9)
    np.testing.assert_allclose(A.lowpass(inside + outside), inside, atol=1e-9)


def test_lowpass_keeps_at_least_dc_bin():
    y = np.random.default_rng(5).normal(size=2000)
    np.testing.assert_allclose(A.lowpass(y), y.mean(), atol=1e-12)


def test_lowpass_nan_raise_or_interpolate():
    n = 4000
    x = np.arange(n) / n
    y = np.cos(2 * np.pi * 3 * x)
    y_gaps = y.copy()
    y_gaps[[100, 1500, 1501]] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        A.lowpass(y_gaps)
    out = A.lowpass(y_gaps, keep_fraction=2e-3, nan_policy="interpolate")  # 4 bins kept
    np.testing.assert_allclose(out, y, atol=1e-4)


# ---------------------------------------------------------------- fits and their 1-sigma errors

def _coverage(estimates, errors, truth):
    return float(np.mean(np.abs(np.asarray(estimates) - truth) <= np.asarray(errors)))


def _line_realizations(weighted, seed):
    """Lambda-like line through t* = 14.5 s on 10-20 s (Fig. 3) with Gaussian noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(8.0, 22.0, 141)
    sigma = 0.2 + 0.08 * (t - 8.0) if weighted else np.full(t.size, 1.0)
    fits = [A.linear_zero_crossing(t, 0.5 * (t - 14.5) + rng.normal(size=t.size) * sigma, (10.0, 20.0),
                                   sigma=sigma if weighted else None)
            for _ in range(N_REALIZATIONS)]
    return np.array([f.t_star for f in fits]), np.array([f.t_star_err for f in fits]), fits


@pytest.mark.parametrize("weighted", [False, True])
def test_zero_crossing_recovered_with_calibrated_error(weighted):
    t_star, err, fits = _line_realizations(weighted, seed=10 + weighted)
    assert all(f.n == 101 for f in fits)
    # Unbiased: mean within 3 standard errors of the truth.
    assert abs(t_star.mean() - 14.5) < 3 * err.mean() / np.sqrt(N_REALIZATIONS)
    cov = _coverage(t_star, err, 14.5)
    assert COVERAGE_BAND[0] <= cov <= COVERAGE_BAND[1], cov
    slopes = np.array([f.slope for f in fits])
    assert abs(slopes.mean() - 0.5) < 3 * np.sqrt(np.mean([f.cov[0, 0] for f in fits]) / N_REALIZATIONS)


def test_zero_crossing_exact_line():
    t = np.linspace(0, 10, 11)
    fit = A.linear_zero_crossing(t, -2.0 * t + 8.13 * 2.0, (6.0, 10.0))
    assert fit.t_star == pytest.approx(8.13, abs=1e-12)
    assert fit.slope == pytest.approx(-2.0) and fit.intercept == pytest.approx(16.26)
    assert fit.t_star_err < 1e-10 and fit.n == 5
    np.testing.assert_allclose(fit.evaluate([8.13]), 0.0, atol=1e-12)


def _parabola_realizations(weighted, seed):
    """V-like parabola with minimum at 2.628 s on 1-4 s (Fig. 3) with Gaussian noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 5.0, 201)
    sigma = 0.02 + 0.02 * t if weighted else np.full(t.size, 0.05)
    fits = [A.parabola_minimum(t, 0.3 * (t - 2.628) ** 2 + 0.2 + rng.normal(size=t.size) * sigma, (1.0, 4.0),
                               sigma=sigma if weighted else None)
            for _ in range(N_REALIZATIONS)]
    return np.array([f.t_min for f in fits]), np.array([f.t_min_err for f in fits]), fits


@pytest.mark.parametrize("weighted", [False, True])
def test_parabola_minimum_recovered_with_calibrated_error(weighted):
    t_min, err, fits = _parabola_realizations(weighted, seed=20 + weighted)
    assert all(f.n == 121 for f in fits)
    assert abs(t_min.mean() - 2.628) < 3 * err.mean() / np.sqrt(N_REALIZATIONS)
    cov = _coverage(t_min, err, 2.628)
    assert COVERAGE_BAND[0] <= cov <= COVERAGE_BAND[1], cov
    coeffs = np.mean([f.coeffs for f in fits], axis=0)
    np.testing.assert_allclose(coeffs, [0.3, -2 * 0.3 * 2.628, 0.3 * 2.628**2 + 0.2], rtol=0.05)


def test_parabola_exact_vertex_and_coefficients():
    t = np.linspace(1, 4, 31)
    fit = A.parabola_minimum(t, np.polyval([2.0, -3.0, 1.0], t))
    np.testing.assert_allclose(fit.coeffs, [2.0, -3.0, 1.0], atol=1e-10)
    assert fit.t_min == pytest.approx(0.75)  # the vertex need not lie inside the window
    assert fit.cov.shape == (3, 3)


# ---------------------------------------------------------------- bootstrap over runs

def test_bootstrap_std_matches_fit_error_and_true_scatter():
    rng = np.random.default_rng(30)
    runs, noise = 200, 3.0
    block_t = np.linspace(0.0, 25.0, 51)
    truth = 0.5 * (block_t - 14.5)
    blocks = truth + noise * rng.normal(size=(runs, block_t.size))
    mean_boot, std_boot, samples = A.bootstrap_zero_crossing(block_t, blocks, (10.0, 20.0), n_boot=1000, seed=1)
    assert samples.shape == (1000,)
    sem = blocks.std(axis=0, ddof=1) / np.sqrt(runs)
    fit = A.linear_zero_crossing(block_t, blocks.mean(axis=0), (10.0, 20.0), sigma=sem)
    assert 0.8 <= std_boot / fit.t_star_err <= 1.25, (std_boot, fit.t_star_err)
    assert abs(mean_boot - fit.t_star) < 0.2 * std_boot
    # True scatter of t* over independent pooled data sets (run means drawn directly).
    pooled = truth + noise / np.sqrt(runs) * rng.normal(size=(400, block_t.size))
    true_sd = np.std([A.linear_zero_crossing(block_t, p, (10.0, 20.0)).t_star for p in pooled], ddof=1)
    assert 0.8 <= std_boot / true_sd <= 1.25, (std_boot, true_sd)


def test_bootstrap_is_reproducible_and_ignores_nan_blocks():
    rng = np.random.default_rng(31)
    block_t = np.linspace(0.0, 10.0, 21)
    blocks = block_t - 8.13 + rng.normal(size=(20, block_t.size))
    blocks[3, 15] = np.nan
    first = A.bootstrap_zero_crossing(block_t, blocks, (7.0, 9.0), n_boot=50, seed=7)
    second = A.bootstrap_zero_crossing(block_t, blocks, (7.0, 9.0), n_boot=50, seed=7)
    np.testing.assert_array_equal(first[2], second[2])
    assert np.isfinite(first[2]).all() and abs(first[0] - 8.13) < 1.0


# ---------------------------------------------------------------- Fig. 5 monotonicity, speeds

def test_spearman_monotonic():
    V = np.linspace(0.01, 1.0, 50)
    lam = np.log(V) + 3
    lam[7] = np.nan
    rho, p = A.spearman_monotonic(V, lam)
    assert rho == pytest.approx(1.0) and p < 1e-10
    rho, _ = A.spearman_monotonic(V, -V**3)
    assert rho == pytest.approx(-1.0)


def test_disk_speeds():
    np.testing.assert_allclose(A.disk_speeds([[3.0, 4.0], [0.0, -2.0]]), [5.0, 2.0])


# ---------------------------------------------------------------- bad input

T = np.linspace(0.0, 10.0, 101)

BAD_CALLS = [
    (lambda: A.moving_average(np.ones((3, 3)), 1), "1-D"),
    (lambda: A.moving_average(np.ones(5), -1), "non-negative integer"),
    (lambda: A.moving_average(np.ones(5), 1.5), "non-negative integer"),
    (lambda: A.moving_average(np.ones(5), 1, edges="zero"), "edges"),
    (lambda: A.window_samples(1e-3, 4e-3), "shorter than one sample"),
    (lambda: A.window_samples(0.5), "dt"),
    (lambda: A.window_samples(0.5, -1.0), "dt must be positive"),
    (lambda: A.lowpass(np.ones(10), keep_fraction=0.0), "keep_fraction"),
    (lambda: A.lowpass(np.full(10, np.nan), nan_policy="interpolate"), "no finite samples"),
    (lambda: A.lowpass(np.ones(10), nan_policy="drop"), "nan_policy"),
    (lambda: A.linear_zero_crossing(T, T, (20.0, 30.0)), "outside"),
    (lambda: A.linear_zero_crossing(T, T, (1.0, 1.15)), "at least 3"),
    (lambda: A.linear_zero_crossing(T, np.full(T.size, 2.0), (1.0, 5.0)), "slope is zero"),
    (lambda: A.linear_zero_crossing(T, T[:-1], (1.0, 5.0)), "same shape"),
    (lambda: A.linear_zero_crossing(T, T, (5.0, 1.0)), "t0 < t1"),
    (lambda: A.linear_zero_crossing(T, T, (1.0, 5.0), sigma=0.0), "sigma must be positive"),
    (lambda: A.parabola_minimum(T, -(T - 2) ** 2, (1.0, 4.0)), "no minimum"),
    (lambda: A.parabola_minimum(T, np.ones(T.size), (1.0, 4.0)), "no minimum"),
    (lambda: A.parabola_minimum(T, T**2, (1.0, 1.25)), "at least 4"),
    (lambda: A.bootstrap_zero_crossing(T, np.ones((2, T.size)), (1.0, 5.0)), "at least 3 runs"),
    (lambda: A.bootstrap_zero_crossing(T, np.ones((5, 7)), (1.0, 5.0)), "shape"),
    (lambda: A.bootstrap_zero_crossing(T, np.ones((5, T.size)), (1.0, 5.0), n_boot=1), "n_boot"),
    (lambda: A.spearman_monotonic(T, T[:-1]), "same shape"),
    (lambda: A.spearman_monotonic([1.0, np.nan, 2.0], [1.0, 2.0, 3.0]), "at least 3"),
    (lambda: A.spearman_monotonic(T, np.ones(T.size)), "constant"),
    (lambda: A.disk_speeds(np.ones(4)), r"\(M, 2\)"),
]


@pytest.mark.parametrize("call, message", BAD_CALLS)
def test_bad_input_raises_one_line_value_error(call, message):
    with pytest.raises(ValueError, match=message) as info:
        call()
    assert "\n" not in str(info.value)
