"""The estimates `granchaos study reproduction` takes from the per-run blocks of an ensemble file
(docs/ensemble-format.md), each with a bootstrap error over runs.

Owns the subsets of runs (`_subset`: the N lowest run indices), the run-averaged blocks
(`_block_means`), the sign change, V minimum and lag of the block means (`block_estimates`, [s]),
Spearman's rho of their Eq. (2) moving averages (`block_spearman`), V-bar(t) [m/s] in bins
(`speed_bins`), and the paired differences of two observables or files in the same runs
(`_aligned`, `paired_difference`; the blocks are those of the Record read by
`granchaos.ensemble_file`).  The bootstrap is `granchaos.report.bootstrap_record` /
`bootstrap_spread`.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from . import analysis as A
from .analysis import MIN_BOOTSTRAP_RUNS, AnalysisError


def mean_se(x) -> dict:
    """{value, err, n}: mean and standard error of the finite values of a sample (value None
    without any; err None with fewer than 2)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"value": None, "err": None, "n": 0}
    err = float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else None
    return {"value": float(np.mean(x)), "err": err, "n": int(x.size)}


def _subset(rec, n: int):
    """The record's blocks (every quantity) restricted to its n lowest run indices (the bin
    statistics are those of all runs and are not used on a subset)."""
    order = np.argsort(rec.block_run_index, kind="stable")[:n]
    return replace(rec, blocks={q: rows[order] for q, rows in rec.blocks.items()},
                   block_run_index=rec.block_run_index[order])


def _block_means(blocks) -> np.ndarray:
    b = np.asarray(blocks, float)
    finite = np.isfinite(b)
    n = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(finite, b, 0.0).sum(axis=0) / n, np.nan)


def _spearman_of_blocks(block_t, t_from, q):
    """statistic(lam_means, V_means) -> Spearman rho of the Eq. (2) averages for t >= t_from."""
    keep = block_t >= t_from

    def statistic(lam, V):
        lb = A.moving_average(lam, q, edges="nan")[keep]
        vb = A.moving_average(V, q, edges="nan")[keep]
        return A.spearman_monotonic(vb, lb)[0]
    return statistic


def block_spearman(rec, t_from: float, n_boot: int, seed, width_s: float = 0.5) -> dict:
    """Spearman rho(V-bar, lambda-bar) of the run-averaged blocks from t_from [s] on, both
    moving-averaged over width_s [s] (Eq. (2)), with the bootstrap over runs: {rho, err, median,
    runs, t_from_s, reason}."""
    from .report import bootstrap_spread

    runs = int(rec.block_lambda.shape[0])
    out = {"rho": None, "err": None, "median": None, "runs": runs, "t_from_s": float(t_from),
           "reason": None}
    dt = float(np.median(np.diff(rec.block_t))) if rec.block_t.size > 1 else float("nan")
    if not (np.isfinite(dt) and width_s >= dt):
        out["reason"] = "blocks too few or too wide for the Eq. (2) window"
        return out
    stat = _spearman_of_blocks(rec.block_t, t_from, A.window_samples(width_s, dt))
    try:
        out["rho"] = float(stat(_block_means(rec.block_lambda), _block_means(rec.block_V)))
    except AnalysisError as err:
        out["reason"] = str(err)
        return out
    if runs < MIN_BOOTSTRAP_RUNS:
        out["reason"] = f"only {runs} runs; the bootstrap needs {MIN_BOOTSTRAP_RUNS}"
        return out
    samples = A.bootstrap_runs(stat, [rec.block_lambda, rec.block_V], n_boot=n_boot, seed=seed)[:, 0]
    spread = bootstrap_spread(samples, n_boot, "Spearman rho")
    out.update(err=spread["err"], median=spread["median"], reason=spread["reason"])
    return out


def block_estimates(rec, p: A.AnalysisParams, seed, t_from: float | None) -> dict:
    """Estimates from a record's run-averaged blocks with bootstrap errors: sign_change, and for
    onset V_minimum and lag, each {value, err}; spearman from t_from (None: the V minimum).
    p: the analysis settings (a :class:`granchaos.study.StudyParams`; its windows [s], n_boot
    and window_s are used)."""
    from .report import bootstrap_record

    onset = rec.name == "onset"
    lam_w = p.onset_fit if onset else p.decay_fit
    V_w = p.onset_V_fit if onset else None
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    seeds = seq.spawn(2)
    bt = rec.block_t
    out = {"runs": int(rec.block_lambda.shape[0])}
    lam = _block_means(rec.block_lambda)
    inside = (bt >= lam_w[0]) & (bt <= lam_w[1])
    try:
        t_star = A.linear_zero_crossing(bt[inside], lam[inside], lam_w).t_star
    except AnalysisError:
        t_star = None
    t_min = None
    if onset:
        V = _block_means(rec.block_V)
        inv = (bt >= V_w[0]) & (bt <= V_w[1])
        try:
            t_min = A.parabola_minimum(bt[inv], V[inv], V_w).t_min
        except AnalysisError:
            t_min = None
    boot = bootstrap_record(rec, lam_w, V_w, p.n_boot, seeds[0]) if out["runs"] >= MIN_BOOTSTRAP_RUNS else None

    def est(value, key):
        return {"value": value, "err": None if boot is None else boot[key]["err"]}

    out["sign_change"] = est(t_star, "sign_change")
    if onset:
        out["V_minimum"] = est(t_min, "V_minimum")
        out["lag"] = est(None if t_star is None or t_min is None else t_star - t_min, "lag")
        start = t_from if t_from is not None else t_min if t_min is not None else float(bt[0])
    else:
        stop = rec.stop_time
        out["lag"] = {"value": None if t_star is None else t_star - stop,
                      "err": out["sign_change"]["err"]}
        start = stop if t_from is None else t_from
    out["spearman"] = block_spearman(rec, start, p.n_boot, seeds[1], p.window_s)
    return out


def speed_bins(rec, bin_s: float, until_s: float) -> dict:
    """V-bar(t) [m/s] in bins of bin_s [s] from the record start to until_s [s], from the per-run
    blocks with centres in each bin: t (mean of the centres), V (mean over runs), err (standard
    error over runs), runs."""
    from .reproduce import run_window_means

    t0 = float(rec.block_t[0] - 0.5 * (rec.block_t[1] - rec.block_t[0])) if rec.block_t.size > 1 else 0.0
    edges = np.arange(t0, until_s + 0.5 * bin_s, bin_s)
    out = {"bin_s": bin_s, "t": [], "V": [], "err": [], "runs": []}
    for lo, hi in zip(edges[:-1], edges[1:]):
        centres = rec.block_t[(rec.block_t >= lo) & (rec.block_t < hi)]
        if centres.size == 0:
            continue
        per_run = run_window_means(rec.block_t, rec.block_V, (lo, hi))
        per_run = per_run[np.isfinite(per_run)]
        out["t"].append(float(centres.mean()))
        out["V"].append(float(per_run.mean()))
        out["err"].append(float(per_run.std(ddof=1) / math.sqrt(per_run.size)) if per_run.size > 1 else None)
        out["runs"].append(int(per_run.size))
    return out


def _aligned(idx_a, a, idx_b, b):
    common = np.intersect1d(idx_a, idx_b)
    ia = np.searchsorted(idx_a, common, sorter=np.argsort(idx_a))
    ib = np.searchsorted(idx_b, common, sorter=np.argsort(idx_b))
    return common, a[np.argsort(idx_a)[ia]], b[np.argsort(idx_b)[ib]]


def paired_difference(block_t, base, other, windows, fit_window, n_boot: int, seed) -> dict:
    """Paired differences other - base of per-run blocks (rows = the same runs): per window the
    mean over runs of each run's window-mean difference with its standard error, and the
    difference of the sign changes of the linear fits over fit_window with a bootstrap error
    (the same runs drawn for both); roots_s are the two fitted roots [s] (default, variant) and
    in_fit_window whether both lie inside fit_window (else the difference compares two
    extrapolations)."""
    from .report import bootstrap_spread
    from .reproduce import run_window_means

    runs = int(base.shape[0])
    rows = []
    for w in windows:
        d = run_window_means(block_t, other, w) - run_window_means(block_t, base, w)
        d = d[np.isfinite(d)]
        rows.append({"window_s": [float(w[0]), float(w[1])], "runs": int(d.size),
                     "difference": float(d.mean()) if d.size else None,
                     "err": float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else None})
    inside = (block_t >= fit_window[0]) & (block_t <= fit_window[1])
    t_w = block_t[inside]

    def stat(a, b):
        return (A.linear_zero_crossing(t_w, b, fit_window).t_star
                - A.linear_zero_crossing(t_w, a, fit_window).t_star)

    sc = {"value": None, "err": None, "reason": None, "fit_window_s": list(fit_window),
          "roots_s": None, "in_fit_window": None}
    try:
        mean_base, mean_other = _block_means(base[:, inside]), _block_means(other[:, inside])
        roots = [float(A.linear_zero_crossing(t_w, m, fit_window).t_star)
                 for m in (mean_base, mean_other)]
        sc["value"] = roots[1] - roots[0]
        sc["roots_s"] = roots
        sc["in_fit_window"] = all(fit_window[0] <= r <= fit_window[1] for r in roots)
    except AnalysisError as err:
        sc["reason"] = str(err)
    if runs >= MIN_BOOTSTRAP_RUNS and np.count_nonzero(inside) >= 3:
        samples = A.bootstrap_runs(stat, [base[:, inside], other[:, inside]], n_boot=n_boot,
                                   seed=seed)[:, 0]
        spread = bootstrap_spread(samples, n_boot, "paired sign-change difference")
        sc["err"], sc["reason"] = spread["err"], sc["reason"] or spread["reason"]
    return {"runs": runs, "windows": rows, "sign_change": sc}
