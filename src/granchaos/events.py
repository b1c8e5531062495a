"""Reorganization events in time series, and averages of other series triggered on them.

Geometry-agnostic: every function takes uniformly sampled series (times t [s], values in any
unit) and knows nothing of drums or cells.  docs/events.md states and justifies each definition.

Detectors (each returns an :class:`Events`):

* :func:`avalanche_onset` -- the one onset of a run: the first time the smoothed series (Eq. (2)
  moving average) rises a fraction ``rise`` above its resting level (median over the first
  ``rest`` seconds).
* :func:`bursts` -- upward excursions of a series above a running-median baseline by more than
  ``k`` robust spreads (1.4826 x MAD of the residual), with a refractory time.
* :func:`drops` -- drops of a series (e.g. a wall torque) from a local maximum to the next local
  minimum, extrema defined with a hysteresis equal to the threshold (the zigzag construction),
  kept when the drop is at least the threshold.

Averages: :func:`triggered_average` averages series of many runs over the events of every run as
functions of the lag t - t_event in [-T, +T], with bootstrap errors over runs
(:func:`granchaos.analysis.bootstrap_runs`); :func:`crossing_before_peak` and
:func:`window_mean` are statistics of such an average, :func:`bootstrap_statistic` gives their
errors and :func:`smoothed_average` the Eq. (2) average with its band.

Every invalid input raises :class:`EventError` (a ValueError) with a one-line message naming it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.ndimage
import scipy.stats

from .analysis import AnalysisError, bootstrap_runs, moving_average, window_samples
from .kernels.events import zigzag_extrema

MAD_TO_SIGMA = 1.0 / scipy.stats.norm.ppf(0.75)
"""1.4826...: the MAD of a Gaussian times this is its standard deviation."""


class EventError(AnalysisError):
    """Invalid input to an event function; the message names the field in one line."""


@dataclass(frozen=True)
class Events:
    """Events found in one series.

    times: (n,) event times [s] (the trigger used by :func:`triggered_average`);
    index: (n,) sample index of each event time; ends: (n,) times [s] where each event ends
    (burst: last sample above threshold; drop: the trough; onset: = times);
    size: (n,) the event's amplitude in the series' unit (burst: peak residual above the
    baseline; drop: peak - trough; onset: flowing - resting level); threshold: the level the
    detector used, in the series' unit (burst: k x spread; drop: the drop threshold; onset: the
    crossing level); spread: the robust spread [series' unit] it was scaled by (NaN if none).
    """

    times: np.ndarray
    index: np.ndarray
    ends: np.ndarray
    size: np.ndarray
    threshold: float
    spread: float = float("nan")

    @property
    def count(self) -> int:
        return int(self.times.size)

    @classmethod
    def none(cls, threshold: float, spread: float = float("nan")) -> "Events":
        empty = np.zeros(0)
        return cls(empty, np.zeros(0, np.int64), empty, empty, float(threshold), float(spread))


def _series(t, x, name: str = "x") -> tuple[np.ndarray, np.ndarray, float]:
    """(t, x, dt) checked: 1-D, same length >= 3, t finite and uniformly spaced (to 1e-6 dt)."""
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    if t.ndim != 1 or t.size < 3:
        raise EventError(f"t must be a 1-D array of at least 3 times [s], got shape {t.shape}")
    if x.shape != t.shape:
        raise EventError(f"{name} must have the shape of t {t.shape}, got {x.shape}")
    if not np.all(np.isfinite(t)):
        raise EventError("t holds non-finite times")
    step = np.diff(t)
    dt = float(np.median(step))
    if not dt > 0 or np.max(np.abs(step - dt)) > 1e-6 * dt:
        raise EventError("t must be increasing and uniformly spaced")
    return t, x, dt


def _positive(name: str, value) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise EventError(f"{name} must be positive and finite, got {value}")
    return value


def robust_spread(x) -> float:
    """1.4826 x the median absolute deviation of the finite samples of x (the standard deviation
    for Gaussian samples; insensitive to the few large excursions that are the events)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise EventError("no finite samples to estimate a spread from")
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


# ------------------------------------------------------------------------- avalanche onset

def avalanche_onset(t, V, *, rest: float = 1.0, rise: float = 0.25, smooth: float = 0.2,
                    start: float | None = None) -> Events:
    """The avalanche onset of one run: when the smoothed V first rises a fraction `rise` above
    its resting level.

    t: (n,) uniformly spaced times [s]; V: (n,) e.g. the global speed [m/s] (the result is in
    the unit of V).  V_rest = median of V over the first `rest` seconds (a pile turning rigidly
    at the start of the record); the crossing level is V_c = (1 + rise) V_rest.  The onset is
    the first sample at or after `start` [s] (default t[0] + rest) at which the Eq. (2) moving
    average of V (width `smooth` [s], shrinking windows at the ends) reaches V_c, its time
    interpolated linearly between that sample and the one before.  The median makes V_rest
    insensitive to a few outlying samples; the smoothing, to single-bin spikes; a relative
    level suits a resting level set by the rigid rotation rather than by noise.
    Returns Events with one event (or none if the smoothed V never reaches V_c);
    size = the largest smoothed V after the onset minus V_rest, threshold = V_c.
    """
    t, V, dt = _series(t, V, "V")
    rest, rise, smooth = (_positive(n, v) for n, v in (("rest", rest), ("rise", rise),
                                                       ("smooth", smooth)))
    if rest > t[-1] - t[0]:
        raise EventError(f"rest = {rest:g} s exceeds the series' {t[-1] - t[0] + dt:g} s")
    v_rest = np.nanmedian(V[: max(1, int(round(rest / dt)))])
    if not (np.isfinite(v_rest) and v_rest > 0):
        raise EventError(f"the resting level of V over the first {rest:g} s is {v_rest}; "
                         "it must be positive")
    v_c = (1.0 + rise) * v_rest
    smooth_v = moving_average(V, window_samples(smooth, dt))
    t_from = t[0] + rest if start is None else float(start)
    above = np.nonzero((smooth_v >= v_c) & (t >= t_from))[0]
    if above.size == 0:
        return Events.none(v_c)
    i = int(above[0])
    t_on = float(t[i])
    if i > 0 and smooth_v[i - 1] < v_c:  # interpolate between the last sample below and this
        lo, hi = smooth_v[i - 1], smooth_v[i]
        t_on = float(t[i - 1] + (v_c - lo) / (hi - lo) * dt)
    size = float(np.nanmax(smooth_v[i:]) - v_rest)
    return Events(np.array([t_on]), np.array([i]), np.array([t_on]), np.array([size]), float(v_c))


# ------------------------------------------------------------------------------- bursts

def bursts(t, x, *, k: float = 4.0, baseline: float = 2.0, refractory: float = 0.5,
           span: tuple[float, float] | None = None) -> Events:
    """Upward bursts of x above its running baseline by more than k robust spreads.

    t: (n,) uniformly spaced times [s]; x: (n,) the series (e.g. V [m/s]).  The baseline is the
    running median of x over `baseline` seconds (centred, odd number of samples, edges
    reflected); the residual is r = x - baseline, its spread s = 1.4826 MAD(r) over the samples
    inside `span` (robust: the bursts themselves barely move it).  A burst starts at a sample i
    where r[i] > k s and r[i-1] <= k s (an upward crossing; the time is interpolated linearly to
    the crossing), at least `refractory` seconds after the previous burst's start; it ends at
    the last sample before r falls back to <= k s.  span: (t0, t1) [s] restricts detection (and
    the spread) to t0 <= t <= t1, default the whole series.  NaN samples are never above the
    threshold.  For independent Gaussian noise of any spread the expected number of bursts
    per sample is at most Phi(k) (1 - Phi(k)) (3.2e-5 for k = 4).
    Returns Events; size = the peak residual of each burst, threshold = k s, spread = s.
    """
    t, x, dt = _series(t, x)
    k, baseline = _positive("k", k), _positive("baseline", baseline)
    refractory = float(refractory)
    if not (np.isfinite(refractory) and refractory >= 0):
        raise EventError(f"refractory must be >= 0 and finite, got {refractory}")
    width = 2 * int(round(baseline / (2 * dt))) + 1
    if width < 3:
        raise EventError(f"baseline = {baseline:g} s is shorter than 3 samples of {dt:g} s")
    inside = _span_mask(t, span)
    finite = np.isfinite(x)
    filled = np.where(finite, x, np.interp(t, t[finite], x[finite]) if finite.any() else 0.0)
    base = scipy.ndimage.median_filter(filled, size=width, mode="reflect")
    r = np.where(finite, x - base, np.nan)
    spread = robust_spread(r[inside])
    if not spread > 0:
        raise EventError("the residual of x about its running median has zero spread")
    level = k * spread
    above = np.where(inside & finite, r > level, False)
    starts = np.nonzero(above[1:] & ~above[:-1])[0] + 1
    if above[0]:
        starts = np.concatenate(([0], starts))
    ends = np.nonzero(above[:-1] & ~above[1:])[0]
    if above[-1]:
        ends = np.concatenate((ends, [x.size - 1]))
    keep = _refractory(t[starts], refractory)
    starts, ends = starts[keep], _merge_ends(starts, ends, keep)
    times = np.array([_crossing_time(t, r, level, i) for i in starts])
    peaks = np.array([np.nanmax(r[s:e + 1]) for s, e in zip(starts, ends)])
    return Events(times.reshape(-1), starts.astype(np.int64), t[ends].reshape(-1),
                  peaks.reshape(-1), float(level), spread)


def _span_mask(t, span) -> np.ndarray:
    if span is None:
        return np.ones(t.size, bool)
    t0, t1 = (float(s) for s in span)
    if not t0 < t1:
        raise EventError(f"span must have t0 < t1, got ({t0}, {t1})")
    mask = (t >= t0) & (t <= t1)
    if np.count_nonzero(mask) < 3:
        raise EventError(f"span ({t0:g}, {t1:g}) s holds fewer than 3 samples")
    return mask


def _refractory(times, refractory: float) -> np.ndarray:
    """Mask of the candidate start times kept: each at least `refractory` after the last kept."""
    keep = np.zeros(times.size, bool)
    last = -np.inf
    for j, tj in enumerate(times):  # loops over candidate events, not over samples
        if tj - last >= refractory:
            keep[j], last = True, tj
    return keep


def _merge_ends(starts, ends, keep) -> np.ndarray:
    """End sample of each kept burst: the end of the last excursion before the next kept start
    (excursions inside a refractory time belong to the burst that opened it)."""
    kept = np.nonzero(keep)[0]
    if kept.size == 0:  # no burst at all
        return np.zeros(0, dtype=np.int64)
    nxt = np.append(kept[1:], starts.size)
    return np.array([ends[n - 1] for n in nxt], dtype=np.int64)


def _crossing_time(t, r, level, i) -> float:
    if i == 0 or not (np.isfinite(r[i - 1]) and r[i - 1] <= level):  # e.g. at a span's start
        return float(t[i])
    return float(t[i - 1] + (level - r[i - 1]) / (r[i] - r[i - 1]) * (t[i] - t[i - 1]))


# -------------------------------------------------------------------------------- drops

def drops(t, x, *, threshold: float | None = None, k: float | None = None,
          span: tuple[float, float] | None = None) -> Events:
    """Drops of x (e.g. the torque on a wall [N m]) by at least `threshold` from a local maximum
    to the following local minimum.

    t: (n,) uniformly spaced times [s]; x: (n,) the series.  The extrema are those of the
    zigzag with hysteresis h = threshold (:func:`granchaos.kernels.events.zigzag_extrema`): a
    maximum is confirmed once x has fallen h below it, a minimum once x has risen h above it,
    so fluctuations smaller than h never split a drop or make one, and every fall of at least
    h between two rises of at least h is found.  Give the threshold in the unit of x, or
    `k` instead: threshold = k s with s = 1.4826 MAD(diff(x)) / sqrt(2), the spread of
    independent noise on x estimated from its increments (drops and the slow loading barely
    move the median).  span: (t0, t1) [s] keeps the drops whose maximum lies inside it.  NaN
    samples are skipped.  For independent Gaussian noise of spread s and n samples the
    probability of any drop is at most n^2/2 (1 - Phi(k / sqrt(2))) (union bound over pairs).
    Returns Events: times = the maxima (the slip starts), ends = the minima, size = x_max - x_min.
    """
    t, x, dt = _series(t, x)
    if (threshold is None) == (k is None):
        raise EventError("drops needs exactly one of threshold (in the unit of x) or k (spreads)")
    spread = float("nan")
    finite = np.isfinite(x)
    if k is not None:
        spread = robust_spread(np.diff(x[finite])) / np.sqrt(2.0)
        if not spread > 0:
            raise EventError("the increments of x have zero spread; give threshold instead of k")
        threshold = _positive("k", k) * spread
    threshold = _positive("threshold", threshold)
    idx = np.nonzero(finite)[0]
    extrema = zigzag_extrema(x[idx], threshold)
    kinds = np.sign(extrema[:, 1]).astype(int) if extrema.size else np.zeros(0, int)
    pos = idx[extrema[:, 0].astype(np.int64)] if extrema.size else np.zeros(0, np.int64)
    peaks = [j for j in range(pos.size - 1) if kinds[j] > 0 and kinds[j + 1] < 0]
    p, q = pos[peaks].astype(np.int64), pos[[j + 1 for j in peaks]].astype(np.int64)
    keep = _span_mask(t, span)[p] if span is not None else np.ones(p.size, bool)
    p, q = p[keep], q[keep]
    return Events(t[p], p, t[q], x[p] - x[q], float(threshold), spread)


# ---------------------------------------------------------------------- triggered averages

@dataclass
class TriggeredAverage:
    """Series averaged over events and runs as functions of the lag t - t_event.

    lag: (m,) lags [s], -T .. +T in steps of the sample spacing; mean: {name: (m,)} the average
    over all events of all runs (each event one sample per lag; lags outside a run's record are
    left out); err: {name: (m,)} bootstrap standard error over runs (runs drawn with
    replacement, all their events together); low/high: {name: (m,)} the central 68 % interval of
    the replicates; count: (m,) events contributing at each lag (first series); runs: runs
    with >= 1 event; events: total events; n_boot; units: {name: unit} as given; sums, counts:
    {name: (runs, m)} each run's sum over its events and number of finite samples per lag
    (what the bootstrap redraws).
    """

    lag: np.ndarray
    mean: dict[str, np.ndarray]
    err: dict[str, np.ndarray]
    low: dict[str, np.ndarray]
    high: dict[str, np.ndarray]
    count: np.ndarray
    runs: int
    events: int
    n_boot: int
    units: dict[str, str] = field(default_factory=dict)
    sums: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    counts: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


def event_windows(t, x, event_times, half_width: float) -> np.ndarray:
    """x around each event: (n_events, 2K+1) with K = round(half_width / dt), row j holding
    x[i_j - K .. i_j + K] where i_j is the sample nearest event j (NaN beyond the series)."""
    t, x, dt = _series(t, x)
    K = int(round(_positive("half_width", half_width) / dt))
    centre = np.rint((np.asarray(event_times, dtype=float) - t[0]) / dt).astype(np.int64)
    cols = centre[:, None] + np.arange(-K, K + 1)[None, :]
    inside = (cols >= 0) & (cols < x.size)
    return np.where(inside, x[np.clip(cols, 0, x.size - 1)], np.nan)


def triggered_average(t, series: dict, events: list, half_width: float, *, n_boot: int = 1000,
                      seed=0, units: dict | None = None) -> TriggeredAverage:
    """Average every series over the events of every run, against t - t_event in [-T, +T].

    t: (n,) sample times [s] shared by all runs; series: {name: (runs, n)} e.g. lambda [1/s]
    and V [m/s]; events: a list (one entry per run) of event times [s] (arrays, possibly empty);
    half_width: T [s].  The average at each lag is sum over all events of x / number of events
    with a finite sample there: per run the sums S_r and counts C_r, then mean = sum S / sum C,
    which is the ratio of the run means of S and C, so :func:`granchaos.analysis.bootstrap_runs`
    resamples runs (with all their events; events of one run are not independent) with one
    draw shared by every series and lag.  Runs without events carry no weight but are drawn.
    Needs at least 3 runs with events.  Returns a :class:`TriggeredAverage`.
    """
    t = np.asarray(t, dtype=float)
    if not series:
        raise EventError("triggered_average needs at least one series")
    runs = len(events)
    for name, x in series.items():
        x = np.asarray(x)
        if x.ndim != 2 or x.shape != (runs, t.size):
            raise EventError(f"series {name!r} must have shape (runs, n) = ({runs}, {t.size}), "
                             f"got {x.shape}")
    names = list(series)
    K = int(round(_positive("half_width", half_width) / _series(t, t, "t")[2]))
    sums = {q: np.zeros((runs, 2 * K + 1)) for q in names}
    counts = {q: np.zeros((runs, 2 * K + 1)) for q in names}
    for r, ev in enumerate(events):
        ev = np.atleast_1d(np.asarray(ev, dtype=float))
        if ev.size == 0:
            continue
        for q in names:
            w = event_windows(t, np.asarray(series[q][r], dtype=float), ev, half_width)
            sums[q][r] = np.nansum(w, axis=0)
            counts[q][r] = np.count_nonzero(np.isfinite(w), axis=0)
    with_events = int(sum(np.atleast_1d(e).size > 0 for e in events))
    if with_events < 3:
        raise EventError(f"triggered_average needs events in at least 3 runs, got {with_events}")
    dt = _series(t, t, "t")[2]
    lag = dt * np.arange(-K, K + 1)
    mean, err, low, high = {}, {}, {}, {}
    for q in names:
        total = counts[q].sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean[q] = np.where(total > 0, sums[q].sum(axis=0) / total, np.nan)
        boot = bootstrap_runs(_ratio, [sums[q], counts[q]], n_boot=n_boot, seed=seed)
        err[q], low[q], high[q] = _spread_of(boot)
    n_events = int(sum(np.atleast_1d(e).size for e in events))
    return TriggeredAverage(lag, mean, err, low, high, counts[names[0]].sum(axis=0), with_events,
                            n_events, int(n_boot), dict(units or {}), sums, counts)


def _ratio(mean_sums, mean_counts):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mean_counts > 0, mean_sums / mean_counts, np.nan)


def crossing_before_peak(lag, y, window: tuple[float, float], *, level: float | None = None,
                         smooth: float = 0.5) -> float:
    """Lag [s] at which the smoothed y last rises through `level` before its peak in `window`.

    lag: (m,) uniformly spaced lags [s]; y: (m,) e.g. a triggered lambda-bar [1/s] or V-bar
    [m/s]; ys = its Eq. (2) moving average of width `smooth` [s].  The peak is the largest ys
    at l0 <= lag <= l1 of window = (l0, l1); level: the crossing level in the unit of y (0 for
    "turns positive"), or None for half-rise: halfway between ys at l0 and at the peak.
    Returns the last upward crossing of the level before the peak (interpolated linearly
    between the lags on either side), l0 if ys is above the level from l0 on, NaN if the peak
    itself does not exceed the level."""
    lag, y = np.asarray(lag, dtype=float), np.asarray(y, dtype=float)
    dt = _series(lag, y, "y")[2]
    ys = moving_average(y, window_samples(smooth, dt))
    inside = (lag >= window[0]) & (lag <= window[1]) & np.isfinite(ys)
    if np.count_nonzero(inside) < 2:
        raise EventError(f"window {tuple(window)} s holds fewer than 2 finite lags")
    lw, yw = lag[inside], ys[inside]
    peak = int(np.argmax(yw))
    lev = 0.5 * (yw[0] + yw[peak]) if level is None else float(level)
    if not yw[peak] > lev:
        return float("nan")
    below = np.nonzero(yw[: peak + 1] <= lev)[0]
    if below.size == 0:
        return float(lw[0])
    j = int(below[-1])
    return float(lw[j] + (lev - yw[j]) / (yw[j + 1] - yw[j]) * (lw[j + 1] - lw[j]))


def peak_lag(lag, y, window: tuple[float, float], *, smooth: float = 0.5) -> float:
    """Lag [s] of the largest Eq. (2) moving average (width `smooth` [s]) of y within window."""
    lag, y = np.asarray(lag, dtype=float), np.asarray(y, dtype=float)
    ys = moving_average(y, window_samples(smooth, _series(lag, y, "y")[2]))
    inside = (lag >= window[0]) & (lag <= window[1]) & np.isfinite(ys)
    if not inside.any():
        raise EventError(f"window {tuple(window)} s holds no finite value")
    return float(lag[inside][np.argmax(ys[inside])])


def window_mean(lag, y, window: tuple[float, float]) -> float:
    """Mean of the finite y [unit of y] at lags l0 <= lag <= l1 of window = (l0, l1) [s]."""
    lag, y = np.asarray(lag, dtype=float), np.asarray(y, dtype=float)
    inside = (lag >= window[0]) & (lag <= window[1]) & np.isfinite(y)
    if not inside.any():
        raise EventError(f"window {tuple(window)} s holds no finite value")
    return float(np.mean(y[inside]))


def bootstrap_statistic(avg: TriggeredAverage, names, statistic, *, n_boot: int | None = None,
                        seed=0) -> tuple[float, float, np.ndarray]:
    """A statistic of triggered averages with its bootstrap error over runs.

    names: a series name or a sequence of them; statistic(lag, *means) -> float, called with
    the (m,) averages of those series (e.g. lambda: ``window_mean(lag, m, (0, 2))``); it is
    evaluated on the averages themselves and on n_boot replicates (default avg.n_boot) that
    redraw runs as :func:`triggered_average` does, one draw for all the named series.
    Returns (value, error, replicates (n_boot,)): the error is half the width of the central
    68 % interval of the finite replicates (the project's convention: the standard error for
    Gaussian replicates, and robust to the heavy tails of e.g. the root of a fitted line whose
    slope comes close to 0 in a few replicates); NaN replicates (statistic undefined) are kept
    in the replicates and left out of the error."""
    names = [names] if isinstance(names, str) else list(names)
    for name in names:
        if name not in avg.sums:
            raise EventError(f"no series {name!r} in the triggered average")
    value = float(statistic(avg.lag, *(avg.mean[q] for q in names)))

    def replicate(*parts):
        return statistic(avg.lag, *(_ratio(parts[2 * j], parts[2 * j + 1])
                                    for j in range(len(names))))

    blocks = [a for q in names for a in (avg.sums[q], avg.counts[q])]
    boot = bootstrap_runs(replicate, blocks, n_boot=n_boot or avg.n_boot, seed=seed)[:, 0]
    good = boot[np.isfinite(boot)]
    err = float(0.5 * np.subtract(*np.percentile(good, [84.0, 16.0]))) if good.size > 1 else float("nan")
    return value, err, boot


def smoothed_average(avg: TriggeredAverage, name: str, width: float, *, n_boot: int | None = None,
                     seed=0) -> dict[str, np.ndarray]:
    """The Eq. (2) moving average (width `width` [s], shrinking windows at the ends) of the
    triggered average of `name`, with its bootstrap over runs.

    Returns {"mean", "err" (standard error, ddof=1), "low", "high" (16th and 84th percentiles
    of the replicates)}, each (m,) in the unit of the series; the replicates smooth each
    redrawn average, so the band is that of the smoothed curve (neighbouring lags share events
    and are not independent, which averaging the raw band would ignore)."""
    if name not in avg.sums:
        raise EventError(f"no series {name!r} in the triggered average")
    q = window_samples(width, _series(avg.lag, avg.lag, "lag")[2])
    boot = bootstrap_runs(lambda s, c: moving_average(_ratio(s, c), q),
                          [avg.sums[name], avg.counts[name]], n_boot=n_boot or avg.n_boot,
                          seed=seed)
    err, low, high = _spread_of(boot)
    return {"mean": moving_average(avg.mean[name], q), "err": err, "low": low, "high": high}


def _spread_of(boot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of (n_boot, m) replicates: standard deviation (ddof=1) and the 16th and
    84th percentiles of the finite ones (NaN where fewer than 2 are finite, silently)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: lags without events
        err = np.nanstd(boot, axis=0, ddof=1)
        low, high = np.nanpercentile(boot, [16.0, 84.0], axis=0)
    return err, low, high


def window_profile(avg: TriggeredAverage, name: str, edges, *, n_boot: int | None = None,
                   seed=0) -> tuple[np.ndarray, np.ndarray]:
    """Means of the triggered average of `name` over consecutive lag windows, with errors.

    edges: (w+1,) increasing lags [s]; window j is edges[j] <= lag < edges[j+1] (the last one
    closed).  Returns (means (w,), bootstrap standard errors (w,)) in the unit of the series,
    all windows from one draw of runs per replicate; NaN for a window without finite values."""
    edges = np.asarray(edges, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise EventError("edges must be at least 2 increasing lags [s]")

    def profile(lag, y):
        out = np.full(edges.size - 1, np.nan)
        for j in range(edges.size - 1):
            hi = lag <= edges[j + 1] if j == edges.size - 2 else lag < edges[j + 1]
            inside = (lag >= edges[j]) & hi & np.isfinite(y)
            if inside.any():
                out[j] = np.mean(y[inside])
        return out

    if name not in avg.sums:
        raise EventError(f"no series {name!r} in the triggered average")
    boot = bootstrap_runs(lambda s, c: profile(avg.lag, _ratio(s, c)),
                          [avg.sums[name], avg.counts[name]], n_boot=n_boot or avg.n_boot,
                          seed=seed)
    return profile(avg.lag, avg.mean[name]), _spread_of(boot)[0]
