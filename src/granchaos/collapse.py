"""Does lambda-bar against a global speed collapse onto one curve over the values of a sweep?

The paper's Fig. 5 shows lambda-bar rising monotonically with the global speed V at one rotation
speed. Over a sweep, each value s gives a curve (x_s(t), lambda_s(t)) on its onset record
(ensemble means of the per-run block averages, not smoothed further: a moving average of fixed
seconds would bend the fast drums' curves more than the slow ones'). The curves collapse when one function lambda = f(log10 x) describes all of them. The test fits

    lambda = a_s + b u + c u^2,   u = log10 x,

by least squares to every value's samples at once, with one intercept a_s per value and a common
shape (b, c). The curves collapse when the intercepts agree: the offsets a_s - mean(a) [1/s] are
zero within their bootstrap errors (runs resampled within each value, :data:`COLLAPSE_SIGMAS`).
Their spread max(a_s) - min(a_s), beside the range of lambda-bar the curves cover, says how far
from one curve they are when they do not collapse.

Samples before the drum has turned :data:`START_DEG` are left out (the start-up transient of
the drum, the same at every speed in angle, not part of the avalanche); runs without the speed
(NaN block rows, e.g. V_drum in runs made before it existed) are left out of every value.
"""
from __future__ import annotations

import math

import numpy as np

START_DEG = 1.0
"""Drum angle [deg] before which samples are left out (start-up transient)."""

COLLAPSE_SIGMAS = 3.0
"""Offsets within this many bootstrap errors of zero count as a collapse."""


def _value_curve(t, x, lam, omega, rows):
    """(u, lambda) of one value's runs `rows`: u = log10 of the mean speed, the mean lambda,
    samples after START_DEG of rotation with a positive mean speed."""
    xm = x[rows].mean(axis=0)
    lm = lam[rows].mean(axis=0)
    keep = (np.degrees(abs(omega)) * t >= START_DEG) & (xm > 0) & np.isfinite(lm)
    return np.log10(xm[keep]), lm[keep]


def _fit(curves) -> dict:
    """Least squares of lambda = a_s + b u + c u^2 over every curve: offsets a_s - mean(a) and
    their spread [1/s], the RMS residual [1/s], the range of lambda covered [1/s]."""
    u = np.concatenate([c[0] for c in curves])
    y = np.concatenate([c[1] for c in curves])
    which = np.concatenate([np.full(c[0].size, i) for i, c in enumerate(curves)])
    dummies = (which[:, None] == np.arange(len(curves))[None, :]).astype(float)
    design = np.column_stack([dummies, u, u * u])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    a = coef[:len(curves)]
    return {"offsets": a - a.mean(), "spread": float(np.ptp(a)),
            "rms": math.sqrt(float(np.mean((design @ coef - y) ** 2))),
            "lambda_range": float(np.ptp(y))}


def collapse(values, *, n_boot: int = 200, seed=0) -> dict | None:
    """The collapse test of the module docstring.

    values: [(label, omega [rad/s], t (B,) [s], x (R, B) [m/s], lam (R, B) [1/s])], one per
    sweep value (x the per-run block means of the speed, NaN rows for runs without it).
    Returns None with fewer than 2 values that have runs, else {"labels", "runs", "offsets"
    [1/s], "offset_errs" [1/s] (None when a value has fewer than 3 runs), "spread",
    "spread_err" [1/s], "rms" [1/s], "lambda_range" [1/s], "collapses" (bool, None when not
    bootstrapped)}."""
    use = []
    for label, omega, t, x, lam in values:
        x, lam = np.asarray(x, float), np.asarray(lam, float)
        rows = np.flatnonzero(np.all(np.isfinite(x), axis=1))
        if rows.size:
            use.append((label, omega, np.asarray(t, float), x, lam, rows))
    if len(use) < 2:
        return None

    def curves(pick):
        return [_value_curve(t, x, lam, om, pick(rows)) for _, om, t, x, lam, rows in use]

    point = _fit(curves(lambda rows: rows))
    rng = np.random.default_rng(seed)
    reps = []
    if min(u[5].size for u in use) >= 3:
        for _ in range(n_boot):
            f = _fit(curves(lambda rows: rng.choice(rows, rows.size)))
            reps.append(np.concatenate([f["offsets"], [f["spread"]]]))
    reps = np.array(reps)
    errs = reps.std(axis=0, ddof=1) if len(reps) >= 2 else None
    out = {"labels": [u[0] for u in use], "runs": [int(u[5].size) for u in use],
           "offsets": point["offsets"].tolist(), "spread": point["spread"], "rms": point["rms"],
           "lambda_range": point["lambda_range"],
           "offset_errs": None if errs is None else errs[:-1].tolist(),
           "spread_err": None if errs is None else float(errs[-1]), "collapses": None}
    if errs is not None:
        out["collapses"] = bool(np.all(np.abs(point["offsets"]) <= COLLAPSE_SIGMAS * errs[:-1]))
    return out
