"""The fits and error bars of `granchaos.report`: run-averaged series at the fit resolution, their
weights, the weighted fits of lambda (line) and V (parabola), and the bootstrap over runs.

Owns: `FitSeries` (a series averaged over fit bins, with its squared standard error and run
counts), the per-sample 1-sigma errors of a weighted fit (`_fit_sigma`: the time profile from the
per-run blocks, scaled to the samples' own variance over runs or to the fit residuals), the fit
itself with its reduced chi^2 (`_weighted_fit`), the joint bootstrap over runs of the sign change,
the V minimum and their lag (`bootstrap_record`, `bootstrap_spread`), and the best value with
its error (`_estimate`: the bootstrap's where there is one, else the fit covariance's).  Times in
s, rates in 1/s, as in docs/ensemble-format.md; failures the data cannot avoid are
`AnalysisError` (one line) or a null result with its reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import analysis as A
from .analysis import MIN_BOOTSTRAP_RUNS, AnalysisError
from .ensemble_file import Record


def _sem(var, count) -> np.ndarray:
    """Standard error sqrt(var / (n - 1)) of a mean over n runs from the population variance
    var (ddof=0), i.e. sqrt(s^2 / n) with the unbiased s^2; NaN where n <= 1 or var <= 0."""
    var, count = np.asarray(var, dtype=float), np.asarray(count, dtype=float)
    ok = (count > 1) & np.isfinite(var) & (var > 0)
    out = np.full(var.shape, np.nan)
    out[ok] = np.sqrt(var[ok] / (count[ok] - 1))
    return out


FIT_BIN_S = A.FIT_BIN_S
"""The default time resolution of the fits [s] (:data:`granchaos.analysis.FIT_BIN_S`)."""


PROFILE_WIDTH_S = 1.0
"""Width [s] over which the blocks' squared standard error is averaged to give the time profile
of the fit weights: the noise level changes on the scale of the avalanche (seconds), and over 1 s
(10 blocks of 0.1 s) the profile from 8 runs is within ~15 %, so its noise inflates chi^2 by ~3 %."""


@dataclass(frozen=True)
class FitSeries:
    """A run-averaged series at the fit resolution: times t [s], values y, per-sample squared
    standard error se2 (var/(n-1) of the file's samples divided by `m`; NaN where unknown), run
    counts, and m = file samples per fit sample (1: the file's own samples)."""

    t: np.ndarray
    y: np.ndarray
    se2: np.ndarray
    count: np.ndarray
    m: int


def _fit_samples_per_bin(fit_bin_s: float | None, dt: float) -> int:
    """File samples per fit bin, or 1 (fit the file's own samples) when fit_bin_s is None, not
    longer than dt, or not a whole multiple of it."""
    if not fit_bin_s:
        return 1
    m = int(round(fit_bin_s / dt))
    return m if m > 1 and abs(m * dt - fit_bin_s) <= 1e-6 * fit_bin_s else 1


def _fit_series(t, y, var, count, dt: float, fit_bin_s: float | None) -> FitSeries:
    """The series averaged over fit bins of m consecutive samples (mean of the finite samples; a
    trailing partial bin dropped).  A sample's se2 is var/(n-1) (ddof = 0 var over n runs); a
    fit bin's is the mean se2 of its samples / m (white noise within the bin: for the correlated
    per-step lambda this underestimates it, which only affects err_fit_s and reduced_chi2)."""
    m = _fit_samples_per_bin(fit_bin_s, dt)
    se2 = _sem(var, count) ** 2
    if m == 1:
        return FitSeries(np.asarray(t, float), np.asarray(y, float), se2, np.asarray(count), 1)
    nb = len(t) // m

    def grouped(x):
        return np.asarray(x, float)[: nb * m].reshape(nb, m)

    with np.errstate(invalid="ignore"):
        return FitSeries(grouped(t).mean(axis=1), _nanmean_rows(grouped(y)),
                         grouped(se2).mean(axis=1) / m,
                         np.asarray(count)[: nb * m].reshape(nb, m).min(axis=1), m)


def _nanmean_rows(a: np.ndarray) -> np.ndarray:
    """Mean of the finite entries of each row (NaN for a row without any), without warnings."""
    finite = np.isfinite(a)
    n = finite.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(finite, a, 0.0).sum(axis=1) / n, np.nan)


def _block_se2_profile(t, block_t, blocks, q_blocks: int) -> np.ndarray | None:
    """Squared standard error over runs of the run-mean of each block (var/(n-1), ddof=0 var,
    NaN runs left out), moving-averaged over 2 q_blocks + 1 blocks (PROFILE_WIDTH_S) and
    linearly interpolated at
    the times t; None with fewer than 2 runs or 2 usable blocks.  The blocks are the same in a
    per-step file and in a binned file of the same runs."""
    b = np.asarray(blocks, dtype=float)
    if b.ndim != 2 or b.shape[0] < 2:
        return None
    finite = np.isfinite(b)
    n = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(finite, b, 0.0).sum(axis=0) / n
        var = np.where(finite, (np.where(finite, b, 0.0) - mean) ** 2, 0.0).sum(axis=0) / n
        se2 = var / (n - 1)
    ok = (n > 1) & np.isfinite(se2) & (se2 > 0)
    if np.count_nonzero(ok) < 2:
        return None
    smooth = A.moving_average(se2[ok], min(q_blocks, (np.count_nonzero(ok) - 1) // 2))
    return np.interp(t, np.asarray(block_t, dtype=float)[ok], smooth)


def _fit_sigma(fs: FitSeries, window, block_t=None, blocks=None, q_blocks: int = 0, q_fit: int = 0):
    """Per-sample 1-sigma errors for a weighted fit of fs over window: (sigma or None, reason,
    scale source).  Shape in time: the per-run blocks' squared standard error (smoothed over
    the Eq. (2) width, interpolated at the fit times) when the file has blocks of >= 2 runs --
    the same profile for a per-step and a binned file of the same runs --, else the samples'
    own se2 averaged over the Eq. (2) window (q_fit samples).  The profile is averaged over
    PROFILE_WIDTH_S (q_blocks blocks).  Scale: the mean of the samples'
    own se2 over the window ("variance over runs"), or, for a file without variances, the fit
    residuals (scale "residuals": reduced chi^2 = 1 by construction).  Unweighted (None) if
    any finite point in the window merged fewer than 2 runs."""
    t, y = fs.t, fs.y
    inside = (t >= window[0]) & (t <= window[1]) & np.isfinite(y)
    if np.any(fs.count[inside] < 2):
        return None, "some samples in the fit window merged fewer than 2 runs: unweighted fit", None
    own = fs.se2
    have_own = bool(np.all(np.isfinite(own[inside]) & (own[inside] > 0))) and inside.any()
    profile = None if blocks is None else _block_se2_profile(t, block_t, blocks, q_blocks)
    if profile is None or not np.all(np.isfinite(profile[inside]) & (profile[inside] > 0)):
        if not have_own:
            return None, "no variances over runs in the fit window: unweighted fit", None
        profile = A.moving_average(own, q_fit)
        if not np.all(np.isfinite(profile[inside]) & (profile[inside] > 0)):
            return None, "zero variance over runs in the fit window: unweighted fit", None
    if not have_own:
        return np.sqrt(profile), "the file holds no variances over runs: sigma scaled to the fit residuals", "residuals"
    scale = float(np.mean(own[inside]) / np.mean(profile[inside]))
    return np.sqrt(profile * scale), None, "variance over runs"


def _weighted_fit(fitter, fs: FitSeries, window, block_t, blocks, q_blocks, q_fit):
    """fitter(t, y, window, sigma=...) on a FitSeries with _fit_sigma's weights: (fit or None,
    summary fields fit_window_s, fit_bin_s, weighted, weighting_reason, sigma_scale, n_points,
    reduced_chi2, reason, slope_per_s2)."""
    sigma, reason, scale = _fit_sigma(fs, window, block_t, blocks, q_blocks, q_fit)
    dt_fit = float(np.median(np.diff(fs.t))) if fs.t.size > 1 else None
    out = {"fit_window_s": list(window), "fit_bin_s": dt_fit, "samples_per_fit_bin": fs.m,
           "weighted": sigma is not None, "weighting_reason": reason, "sigma_scale": scale,
           "n_points": None, "slope_per_s2": None, "reduced_chi2": None, "reason": None}
    try:
        fit = fitter(fs.t, fs.y, window, sigma=sigma)
        chi2 = _reduced_chi2(fs.t, fs.y, sigma, window, fit)
        if scale == "residuals" and chi2 is not None and chi2 > 0:
            fit = fitter(fs.t, fs.y, window, sigma=sigma * math.sqrt(chi2))  # same fit, scaled errors
            chi2 = None
        out.update(n_points=fit.n, reduced_chi2=chi2)
        return fit, out
    except AnalysisError as err:
        out["reason"] = str(err)
        return None, out


def _reduced_chi2(t, y, sigma, window, model) -> float | None:
    if sigma is None:
        return None
    keep = (t >= window[0]) & (t <= window[1]) & np.isfinite(y)
    dof = np.count_nonzero(keep) - model.cov.shape[0]
    if dof <= 0:
        return None
    return float(np.sum(((y[keep] - model.evaluate(t[keep])) / sigma[keep]) ** 2) / dof)


def _bootstrap_column(samples, n_boot, what):
    """Median, error (half-width of the central 68.27 % interval) and std of the replicates.

    The interval half-width equals the standard deviation for Gaussian replicates but, unlike
    it, is not blown up by the rare wild replicate that a ratio such as t* = -b/a gives when a
    small ensemble is resampled.
    """
    finite = np.isfinite(samples)
    n_ok = int(np.count_nonzero(finite))
    if n_ok < max(2, n_boot // 2):
        return {"median": None, "err": None, "std": None, "failed": n_boot - n_ok,
                "reason": f"{n_boot - n_ok} of {n_boot} bootstrap replicates gave no {what}"}
    lo, med, hi = np.percentile(samples[finite], [15.865, 50.0, 84.135])
    return {"median": float(med), "err": float(0.5 * (hi - lo)), "std": float(samples[finite].std(ddof=1)),
            "failed": n_boot - n_ok, "reason": None}


def _bootstrap(rec: Record, lam_window, V_window, n_boot, seed):
    """Joint bootstrap over runs of t*_lambda and (onset) t_min of V and their difference."""
    names = ["sign_change"] + (["V_minimum", "lag"] if V_window is not None else [])
    runs = rec.block_lambda.shape[0]

    def everything_null(reason):
        return {n: {"median": None, "err": None, "std": None, "failed": None, "reason": reason} for n in names}

    if runs < MIN_BOOTSTRAP_RUNS:
        return everything_null(f"only {runs} runs in {rec.name}/blocks; the bootstrap needs at "
                               f"least MIN_BOOTSTRAP_RUNS = {MIN_BOOTSTRAP_RUNS}")
    bt = rec.block_t
    in_l = (bt >= lam_window[0]) & (bt <= lam_window[1])
    if np.count_nonzero(in_l) < 3:
        return everything_null(f"{rec.name}/blocks/t holds {np.count_nonzero(in_l)} block centres in "
                               f"the fit window ({lam_window[0]:g}, {lam_window[1]:g}) s, need 3")
    arrays = [rec.block_lambda[:, in_l]]
    v_reason = None
    if V_window is not None:
        in_v = (bt >= V_window[0]) & (bt <= V_window[1])
        if np.count_nonzero(in_v) >= 4:
            arrays.append(rec.block_V[:, in_v])
        else:
            v_reason = (f"{rec.name}/blocks/t holds {np.count_nonzero(in_v)} block centres in the V "
                        f"fit window ({V_window[0]:g}, {V_window[1]:g}) s, need 4")
    t_l = bt[in_l]
    t_v = bt[in_v] if len(arrays) == 2 else None

    def statistic(lam_b, V_b=None):
        out = [np.nan, np.nan, np.nan]
        try:
            out[0] = A.linear_zero_crossing(t_l, lam_b, lam_window).t_star
        except AnalysisError:
            pass
        if V_b is not None:
            try:
                out[1] = A.parabola_minimum(t_v, V_b, V_window).t_min
            except AnalysisError:
                pass
            out[2] = out[0] - out[1]
        return out

    samples = A.bootstrap_runs(statistic, arrays, n_boot=n_boot, seed=seed)
    result = {"sign_change": _bootstrap_column(samples[:, 0], n_boot, "sign change of lambda")}
    if V_window is not None:
        if v_reason is None:
            result["V_minimum"] = _bootstrap_column(samples[:, 1], n_boot, "minimum of V")
            result["lag"] = _bootstrap_column(samples[:, 2], n_boot, "lag")
        else:
            result["V_minimum"] = result["lag"] = {"median": None, "err": None, "std": None,
                                                   "failed": None, "reason": v_reason}
    return result


def bootstrap_record(rec: Record, lam_window, V_window, n_boot: int, seed) -> dict:
    """The bootstrap over runs of `analyze_ensemble` on a record's blocks (public for studies on
    subsets of runs): {"sign_change", and with V_window "V_minimum", "lag"} each {median, err,
    std, failed, reason} [s]; windows (t0, t1) [s]; seed an int or SeedSequence."""
    return _bootstrap(rec, lam_window, V_window, n_boot, seed)


def bootstrap_spread(samples, n_boot: int, what: str) -> dict:
    """{median, err, std, failed, reason} of bootstrap replicates (NaN = failed), err the
    half-width of their central 68.27 % interval, as everywhere in `analyze_ensemble`."""
    return _bootstrap_column(np.asarray(samples, dtype=float), n_boot, what)


def _estimate(fit_value, fit_err, boot) -> dict:
    """Best value with its error: the bootstrap error where there is one, else the fit's."""
    use_boot = boot["err"] is not None
    return {"t_s": fit_value, "err_s": boot["err"] if use_boot else fit_err,
            "err_source": ("bootstrap over runs" if use_boot else "fit covariance") if fit_value is not None else None,
            "err_fit_s": fit_err, "err_bootstrap_s": boot["err"], "bootstrap_median_s": boot["median"],
            "bootstrap_std_s": boot["std"], "bootstrap_failed": boot["failed"], "bootstrap_reason": boot["reason"]}
