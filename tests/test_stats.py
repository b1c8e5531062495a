"""Streaming statistics: Chan merges against two-pass NumPy, block means."""
import numpy as np
import pytest

from granchaos.stats import RunningStats, block_means, merge, steps_per_block


def _data(runs=9, k=50, seed=0, nan_fraction=0.1):
    rng = np.random.default_rng(seed)
    x = rng.normal(3.0, 2.0, size=(runs, k)) * rng.uniform(0.1, 10.0, size=k)
    x[rng.random(x.shape) < nan_fraction] = np.nan
    x[:, 0] = np.nan  # a step without any sample
    x[1:, 1] = np.nan  # a step with one sample
    return x


def _fold(rows) -> RunningStats:
    s = RunningStats.empty(rows.shape[1])
    for row in rows:
        s.add(row)
    return s


def _check_against_numpy(s: RunningStats, x):
    n = np.isfinite(x).sum(axis=0)
    assert np.array_equal(s.count, n)
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        mean, var0, var1 = np.nanmean(x, axis=0), np.nanvar(x, axis=0), np.nanvar(x, axis=0, ddof=1)
    np.testing.assert_allclose(s.mean_or_nan(), mean, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(s.variance(ddof=0), np.where(n > 0, var0, np.nan), rtol=1e-12, atol=0,
                               equal_nan=True)
    np.testing.assert_allclose(s.variance(ddof=1), np.where(n > 1, var1, np.nan), rtol=1e-12, atol=0,
                               equal_nan=True)


def test_welford_equals_numpy_with_missing_samples():
    x = _data()
    _check_against_numpy(_fold(x), x)


@pytest.mark.parametrize("split", [1, 3, 5, 8])
def test_chan_merge_of_any_split_equals_numpy(split):
    x = _data()
    a, b = _fold(x[:split]), _fold(x[split:])
    merged = merge(a, b)
    _check_against_numpy(merged, x)
    _check_against_numpy(merge(b, a), x)
    # the inputs are untouched
    _check_against_numpy(a, x[:split])


def test_merge_is_associative_and_tree_order_independent():
    x = _data(runs=16, seed=3)
    parts = [_fold(x[i:i + 2]) for i in range(0, 16, 2)]
    while len(parts) > 1:  # pairwise tree
        parts = [merge(parts[i], parts[i + 1]) for i in range(0, len(parts), 2)]
    linear = RunningStats.empty(x.shape[1])
    for i in range(0, 16, 4):
        linear.merge(_fold(x[i:i + 4]))
    np.testing.assert_allclose(parts[0].mean, linear.mean, rtol=1e-12)
    np.testing.assert_allclose(parts[0].m2, linear.m2, rtol=1e-12)
    _check_against_numpy(parts[0], x)


def test_two_pass_reference_and_empty_merge():
    x = _data(nan_fraction=0.0)
    ref = RunningStats.from_samples(x)
    _check_against_numpy(ref, x)
    s = RunningStats.empty(x.shape[1]).merge(ref).merge(RunningStats.empty(x.shape[1]))
    assert np.array_equal(s.mean, ref.mean) and np.array_equal(s.m2, ref.m2)  # exact, no rounding


def test_single_run_is_exact():
    x = _data(runs=1)[0]
    s = RunningStats.empty(x.size).add(x)
    finite = np.isfinite(x)
    assert np.array_equal(s.mean_or_nan()[finite], x[finite])
    assert np.all(s.m2 == 0)
    assert np.all(np.isnan(s.variance(ddof=1)))


def test_merge_rejects_other_length():
    with pytest.raises(ValueError, match="steps"):
        RunningStats.empty(3).merge(RunningStats.empty(4))


def test_block_means():
    x = np.arange(10.0)
    assert np.array_equal(block_means(x, 3), [1.0, 4.0, 7.0])  # the partial block is dropped
    y = x.copy()
    y[3:6] = np.nan
    y[7] = np.inf
    out = block_means(y, 3)
    assert np.isnan(out[1]) and out[0] == 1.0 and out[2] == 7.0  # (6 + 8) / 2
    assert steps_per_block(0.1, 4e-5) == 2500
    assert steps_per_block(1e-6, 4e-5) == 1


def test_in_order_release_is_ordered_and_bounded():
    """Finished batches come out in submission order; more than `cap` waiting ones are released
    early (bounded memory), and every batch is released exactly once."""
    from granchaos.ensemble import _InOrder

    q = _InOrder(cap=2)
    q.add(2, "c")
    q.add(1, "b")
    assert q.release() == [] and len(q) == 2
    q.add(0, "a")
    assert q.release() == ["a", "b", "c"]
    for k in (4, 5, 6):  # 3 waiting behind batch 3 > cap: released early, in order
        q.add(k, str(k))
    assert q.release() == ["4", "5", "6"] and q.released_early == 3
    q.add(3, "3")
    q.add(7, "7")
    assert q.release() == ["3", "7"] and len(q) == 0
