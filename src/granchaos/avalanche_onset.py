"""The avalanche onset in the drum's frame, and the lag of the sign change of lambda-bar behind it.

The paper dates the avalanche onset by the minimum of a parabola fitted to the global speed V
(lab frame) over 1-4 s. At higher rotation speeds V is mostly the drum's rigid rotation, the
parabola has no minimum in its window, and that onset is not resolved (docs/rotation-speed.md).
The speed that measures flow is V_drum = sqrt(sum_i |v_i - omega z x (r_i - c)|^2) [m/s], the
global speed in the frame turning with the drum (:func:`granchaos.kernels.integrate.drum_frame_term`).
Its ratio to V,

    R(t) = <V_drum>(t) / <V>(t)        (ensemble means of the per-run block averages),

rises at every rotation speed from about 0.1 (the pile carried round with the drum) to a plateau
of about 1 (the continuous avalanche: the drum-frame flow as fast as the lab-frame motion), and
does so over the same drum angle (docs/rotation-speed.md). The rule:

* **avalanche onset** t_a [s]: the first time R crosses R* = :data:`RATIO_LEVEL` (1/2, the middle
  of that rise) upwards and stays >= R* for :data:`HOLD_DEG` of drum rotation;
* **sign change** t_l [s]: the first time lambda-bar (the mean block exponent, smoothed over the
  sweep's Eq. (2) window) crosses 0 upwards and stays >= 0 for the same angle;
* **lag** t_l - t_a [s], also as a drum angle omega (t_l - t_a) [deg].

The **flowing state** the onset leads to (:func:`flowing_state`): the per-run ratio of the block
means of V_drum and V, and the mean lambda, over the last :data:`FLOWING_WINDOW_S` of the record
(mean and standard error over runs), so that a sweep shows how the continuous avalanche changes.

Both crossings are linear interpolations between block centres; neither needs a fit window.
Errors are the standard deviation over a bootstrap of runs (the same resampled runs for t_a and
t_l, so the lag's error holds their correlation), with N >= 3. Runs computed before V_drum
existed (NaN block rows) are left out of every estimate and counted.
"""
from __future__ import annotations

import math

import numpy as np

RATIO_LEVEL = 0.5
"""R* [1]: the avalanche has begun when the drum-frame speed is half the lab-frame speed."""

SENSITIVITY_LEVELS = (0.3, 0.5, 0.7)
"""Levels R* [1] at which the onset is also reported, to show how much of a lag is the choice."""

HOLD_DEG = 1.0
"""Drum angle [deg] for which R >= R* (and lambda-bar >= 0) must hold after a crossing."""

FLOWING_WINDOW_S = 5.0
"""Width [s] of the window at the end of the onset record that :func:`flowing_state` averages."""

MIN_BOOTSTRAP_RUNS = 3
"""Fewest runs with V_drum for a bootstrap error."""


def robust_upcrossing(t, y, level: float, hold_s: float) -> float | None:
    """The first time t [s] at which y crosses `level` from below and then stays >= level for
    hold_s [s] inside the record, linearly interpolated between samples; None if there is none
    (NaN samples end a stretch). t: (B,) increasing; y: (B,)."""
    t, y = np.asarray(t, float), np.asarray(y, float) - level
    ok = np.isfinite(y)
    for i in np.flatnonzero(ok[1:] & ok[:-1] & (y[:-1] < 0) & (y[1:] >= 0)) + 1:
        stretch = (t >= t[i]) & (t <= t[i] + hold_s)
        if t[-1] >= t[i] + hold_s and np.all(ok[stretch] & (y[stretch] >= 0)):
            return float(t[i - 1] - y[i - 1] * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))
    return None


def flowing_state(block_t, v_drum, v, lam, window_s: float = FLOWING_WINDOW_S) -> dict:
    """The state after the onset, over the blocks whose centres lie in the last window_s [s] of
    the record: per run R_run = mean(V_drum) / mean(V) [1] and lambda_run = mean(lambda) [1/s];
    returns {"runs", "window_s", "ratio": {"value", "err"}, "lambda": {"value", "err"}} with the
    mean over runs and its standard error (NaN with one run).  block_t (B,) [s]; v_drum, v [m/s]
    and lam [1/s] (R, B), runs with V_drum only."""
    t = np.asarray(block_t, float)
    keep = t >= t[-1] - window_s
    v_drum, v, lam = (np.asarray(a, float)[:, keep] for a in (v_drum, v, lam))
    per_run = {"ratio": v_drum.mean(axis=1) / v.mean(axis=1), "lambda": lam.mean(axis=1)}
    n = v.shape[0]

    def estimate(x):
        err = float(np.std(x, ddof=1) / math.sqrt(n)) if n > 1 else math.nan
        return {"value": float(np.mean(x)), "err": err}

    return {"runs": int(n), "window_s": float(window_s),
            **{k: estimate(x) for k, x in per_run.items()}}


def smoothing_samples(window_s: float, block_t) -> int:
    """The odd number of samples of the moving average of width window_s [s] over the uniform
    block centres block_t [s] (at least 1): round(window_s / dt), made odd upward."""
    t = np.asarray(block_t, float)
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    return max(1, int(round(window_s / dt)) | 1)


def smooth(y, n: int) -> np.ndarray:
    """Centred moving average of y over n samples (n odd; the ends average what exists)."""
    y = np.asarray(y, float)
    if n <= 1:
        return y.copy()
    half = n // 2
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(y.size)
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, y.size)
    return (c[hi] - c[lo]) / (hi - lo)


def _crossings(t, v_drum, v, lam, rows, *, level, hold_s, n_smooth) -> tuple:
    """(t_a, t_l) of the runs `rows` (indices into the block arrays), each None if not found."""
    ratio = v_drum[rows].mean(axis=0) / v[rows].mean(axis=0)
    lam_bar = smooth(lam[rows].mean(axis=0), n_smooth)
    return robust_upcrossing(t, ratio, level, hold_s), robust_upcrossing(t, lam_bar, 0.0, hold_s)


def _estimate(value, boot, omega) -> dict:
    """{"value", "err" [s], "deg", "err_deg" [deg], "unresolved_share"} from the point value and
    the bootstrap replicates (NaN where a replicate found none)."""
    deg = 180.0 / math.pi * abs(omega)
    found = boot[np.isfinite(boot)]
    share = 1.0 - found.size / boot.size if boot.size else None
    err = float(np.std(found, ddof=1)) if found.size >= 2 and share <= 0.5 else None
    return {"value": value, "err": err,
            "deg": None if value is None else value * deg,
            "err_deg": None if err is None else err * deg,
            "unresolved_share": share}


def drum_frame_onset(block_t, v_drum, v, lam, omega: float, *, level: float = RATIO_LEVEL,
                     hold_deg: float = HOLD_DEG, window_s: float = 0.5, n_boot: int = 1000,
                     seed=0) -> dict | None:
    """The avalanche onset t_a, the sign change t_l and the lag t_l - t_a of the module docstring.

    block_t: (B,) block centres [s] of the onset record (t = 0 at the drum start); v_drum, v:
    (R, B) per-run block means of V_drum and V [m/s]; lam: (R, B) of lambda [1/s]; omega: drum
    angular velocity [rad/s]; level: R* [1]; hold_deg [deg]; window_s: width of the moving
    average of lambda-bar [s]; n_boot replicates from `seed` (int or SeedSequence).
    Returns None when no run recorded V_drum, else {"runs", "runs_without_V_drum", "level",
    "hold_deg", "onset", "sign_change", "lag"}, each estimate as :func:`_estimate` (value None
    when the crossing is not in the record)."""
    t = np.asarray(block_t, float)
    v_drum, v, lam = (np.asarray(a, float) for a in (v_drum, v, lam))
    rows = np.flatnonzero(np.all(np.isfinite(v_drum), axis=1))
    if rows.size == 0:
        return None
    hold_s = math.radians(hold_deg) / abs(omega)
    opts = {"level": level, "hold_s": hold_s, "n_smooth": smoothing_samples(window_s, t)}
    t_a, t_l = _crossings(t, v_drum, v, lam, rows, **opts)
    reps = np.full((n_boot if rows.size >= MIN_BOOTSTRAP_RUNS else 0, 3), np.nan)
    rng = np.random.default_rng(seed)
    for b in range(reps.shape[0]):
        a, lam_up = _crossings(t, v_drum, v, lam, rng.choice(rows, rows.size), **opts)
        reps[b] = [np.nan if a is None else a, np.nan if lam_up is None else lam_up,
                   np.nan if a is None or lam_up is None else lam_up - a]
    lag = None if t_a is None or t_l is None else t_l - t_a
    return {"runs": int(rows.size), "runs_without_V_drum": int(v_drum.shape[0] - rows.size),
            "level": level, "hold_deg": hold_deg,
            "onset": _estimate(t_a, reps[:, 0], omega),
            "sign_change": _estimate(t_l, reps[:, 1], omega),
            "lag": _estimate(lag, reps[:, 2], omega)}
