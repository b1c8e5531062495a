"""Streaming per-step statistics over runs, merged exactly with Chan's parallel algorithm.

An ensemble never holds every run's full series: each worker folds its runs into a
:class:`RunningStats` (per step: count, mean, sum of squared deviations M2, all float64) and the
client merges those.  For two partial sets A and B of the same step (Chan, Golub & LeVeque 1979)::

    n     = n_A + n_B
    delta = mean_B - mean_A
    mean  = mean_A + delta * n_B / n
    M2    = M2_A + M2_B + delta**2 * n_A * n_B / n

Adding one run is the special case n_B = 1, M2_B = 0 (Welford).  The variance is M2 / (n - ddof).
Non-finite samples (e.g. lambda where no growth rate exists) are missing data: they do not count,
so each step carries its own count.

:func:`block_means` gives a run's non-overlapping block averages (the per-run series kept for
bootstrap errors over runs).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RunningStats:
    """Count (int64), mean and M2 (float64) per step, shapes (K,)."""

    count: np.ndarray
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "RunningStats":
        """No samples yet at any of n steps (mean and M2 start at 0; mean() reports NaN)."""
        return cls(np.zeros(n, np.int64), np.zeros(n), np.zeros(n))

    @classmethod
    def of(cls, x) -> "RunningStats":
        """The statistics of a single run's series x (non-finite entries missing)."""
        x = np.asarray(x, dtype=np.float64)
        finite = np.isfinite(x)
        return cls(finite.astype(np.int64), np.where(finite, x, 0.0), np.zeros(x.shape))

    @classmethod
    def from_samples(cls, samples) -> "RunningStats":
        """Two-pass statistics of a (runs, K) array (reference; the ensemble never builds one)."""
        a = np.asarray(samples, dtype=np.float64)
        finite = np.isfinite(a)
        n = finite.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(finite, a, 0.0).sum(axis=0) / n
        mean = np.where(n > 0, mean, 0.0)
        m2 = np.where(finite, (np.where(finite, a, 0.0) - mean) ** 2, 0.0).sum(axis=0)
        return cls(n.astype(np.int64), mean, m2)

    def __len__(self) -> int:
        return self.count.shape[0]

    def copy(self) -> "RunningStats":
        return RunningStats(self.count.copy(), self.mean.copy(), self.m2.copy())

    def add(self, x) -> "RunningStats":
        """Fold one run's series x (shape (K,)) in place (Welford); returns self."""
        return self.merge(RunningStats.of(x))

    def merge(self, other: "RunningStats") -> "RunningStats":
        """Fold another partial set in place (Chan et al.); returns self.  Exact in the sense
        that merging is associative up to rounding (~1 ulp per merge), whatever the split."""
        if other.count.shape != self.count.shape:
            raise ValueError(f"cannot merge statistics of {len(other)} steps into {len(self)} steps")
        na = self.count.astype(np.float64)
        nb = other.count.astype(np.float64)
        n = na + nb
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(n > 0, nb / n, 0.0)
            delta = other.mean - self.mean
            mean = self.mean + delta * frac
            m2 = self.m2 + other.m2 + delta * delta * na * frac
        # Where one side is empty take the other exactly (no rounding through the formula).
        only_b = self.count == 0
        only_a = other.count == 0
        self.mean = np.where(only_b, other.mean, np.where(only_a, self.mean, mean))
        self.m2 = np.where(only_b, other.m2, np.where(only_a, self.m2, m2))
        self.count = self.count + other.count
        return self

    def mean_or_nan(self) -> np.ndarray:
        """The mean per step, NaN where no sample exists."""
        return np.where(self.count > 0, self.mean, np.nan)

    def variance(self, ddof: int = 1) -> np.ndarray:
        """M2 / (count - ddof) per step, NaN where count <= ddof."""
        denom = self.count - ddof
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(denom > 0, self.m2 / np.where(denom > 0, denom, 1), np.nan)


def merge(a: RunningStats, b: RunningStats) -> RunningStats:
    """A new RunningStats holding a and b together (neither input is changed)."""
    return a.copy().merge(b)


def steps_per_block(block_s: float, dt_s: float) -> int:
    """Time steps in one block of block_s seconds at step dt_s [s] (at least 1)."""
    return max(1, int(round(block_s / dt_s)))


def block_means(x, steps: int) -> np.ndarray:
    """Means of consecutive blocks of `steps` samples of x (a trailing partial block is dropped).

    Non-finite samples are left out of their block's mean (NaN if a block has none).  Returns
    (len(x) // steps,) float64.
    """
    x = np.asarray(x, dtype=np.float64)
    nb = x.shape[0] // steps
    a = x[: nb * steps].reshape(nb, steps)
    finite = np.isfinite(a)
    n = finite.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(finite, a, 0.0).sum(axis=1) / n, np.nan)
