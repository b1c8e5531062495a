"""Section III of Maghsoodi & Luijten (2016) from an ensemble file: the numbers and Figs. 2-5.

`read_ensemble` loads an ensemble HDF5 file in the layout of docs/ensemble-format.md
(format "granchaos-ensemble/1") into plain NumPy arrays, checking names, shapes and units.
`analyze_ensemble` turns it into the paper's results, SI units throughout:

* onset: the moving average lambda-bar of Eq. (2), the low-pass filter, the linear fit of the
  run-averaged lambda(t) over onset_fit whose root is the sign change t*_onset, the parabola fit
  of V(t) over onset_V_fit whose vertex is the avalanche onset, and the lag between them;
* decay: the same lambda fit over decay_fit; the decay starts at the drum stop (stop_time);
* errors of the fits from their covariance and, independently, from a bootstrap over runs on
  the per-run block means (joint draws, so the lag's error keeps the correlation of its parts);
* whether lambda-bar changes by more than its noise between the 0.5 s and the 0.1 s windows;
* Spearman's rho between the moving-averaged V and lambda-bar on each branch (Fig. 5);
* Figs. 2-5 as PNG and PDF, and out_dir/summary.json + out_dir/summary.md next to the paper.

Which records there are, their roles ("onset", "decay") and their fit windows come from the
file's protocol in the registry (granchaos.protocols); a record of another protocol without a
role gets the same moving averages, fits on its declared windows, window check and Spearman's
rho, without the paper's comparison.

Requests that cannot be met (a fit window outside a record, a moving-average window longer than
the record, a file that is not an ensemble file) raise `EnsembleFileError` / `AnalysisError`
with a one-line message.  Results the data cannot give (a bootstrap with too few runs, a fit
without a root) are null in the summary with the reason next to them.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np

from . import analysis as A
from .analysis import MIN_BOOTSTRAP_RUNS, AnalysisError
from .text_format import value_err

from .ensemble_file import FORMAT  # noqa: E402,F401 - the file format is owned by ensemble_file

SUMMARY_FORMAT = "granchaos-summary/1"
"""Value of `format` in summary.json."""

MONOTONIC_RHO = 0.9
"""|Spearman rho| at or above which a branch of Fig. 5 counts as monotonic."""

NOISE_SIGMAS = 4.0
"""lambda-bar counts as unchanged between the two windows if every difference in the fit window
is within NOISE_SIGMAS standard deviations of its noise (the largest of ~100 independent
Gaussian deviates rarely exceeds 4)."""

PAPER = {
    "runs": 70000,
    "onset_time_s": (2.628, 0.002),
    "onset_sign_change_s": (14.5, 0.2),
    "decay_start_s": (5.0, 0.0),
    "decay_sign_change_s": (8.13, 0.04),
}
"""Section III values of the paper (value, 1-sigma error) [s]; the lags below are derived."""
PAPER["onset_lag_s"] = (round(PAPER["onset_sign_change_s"][0] - PAPER["onset_time_s"][0], 6),
                        round(math.hypot(PAPER["onset_sign_change_s"][1], PAPER["onset_time_s"][1]), 6))
PAPER["decay_lag_s"] = (round(PAPER["decay_sign_change_s"][0] - PAPER["decay_start_s"][0], 6),
                        PAPER["decay_sign_change_s"][1])

from .ensemble_file import (BLOCK_UNITS, OPTIONAL_RECORD_DATASETS, RECORD_UNITS,  # noqa: F401
                            SNAPSHOT_UNITS, EnsembleFile, EnsembleFileError, Record, Snapshot,
                            read_ensemble)
from .protocols import ROLES, Protocol, RecordSpec, get_protocol, record_names
# The fits and the bootstrap (report_fits) and the figures (report_figures) live in their own
# modules; their names stay importable from here.
from .report_figures import FIG2_SNAPSHOTS, ROLE_FIGURES, _draw_figures, _record_figures  # noqa: F401
from .report_fits import (FIT_BIN_S, PROFILE_WIDTH_S, FitSeries, _block_se2_profile,  # noqa: F401
                          _bootstrap, _bootstrap_column, _estimate, _fit_samples_per_bin,
                          _fit_series, _fit_sigma, _nanmean_rows, _reduced_chi2, _sem,
                          _weighted_fit, bootstrap_record, bootstrap_spread)


# ---------------------------------------------------------------------------------- analysis

def _window_param(name: str, window) -> tuple[float, float]:
    try:
        t0, t1 = (float(w) for w in window)
    except (TypeError, ValueError):
        raise AnalysisError(f"{name} must be a pair (t0, t1) of times in s, got {window!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise AnalysisError(f"{name} must have finite t0 < t1, got ({t0:g}, {t1:g}) s")
    return t0, t1


def _inside_record(name: str, window, rec: Record) -> None:
    lo, hi = float(rec.t[0]), float(rec.t[-1])
    tol = 0.5 * rec.dt
    if window[0] < lo - tol or window[1] > hi + tol:
        raise AnalysisError(f"{name} ({window[0]:g}, {window[1]:g}) s is not inside the {rec.name} "
                            f"record [{lo:g}, {hi:g}] s")


def _window_fits(name: str, width_s: float, rec: Record) -> int:
    if not (math.isfinite(width_s) and width_s > 0):
        raise AnalysisError(f"{name} must be positive and finite, got {width_s}")
    if width_s > rec.duration:
        raise AnalysisError(f"{name} = {width_s:g} s is longer than the {rec.name} record "
                            f"({rec.duration:g} s)")
    return A.window_samples(width_s, rec.dt)


def _window_check(rec, lam, lam_bar, lam_bar_narrow, sigma, q, qn, fit_window):
    t = rec.t
    inside = (t >= fit_window[0]) & (t <= fit_window[1])
    diff = np.abs(lam_bar - lam_bar_narrow)[inside]
    finite = np.isfinite(diff)
    out = {"width_s": (2 * q + 1) * rec.dt, "narrow_width_s": (2 * qn + 1) * rec.dt,
           "fit_window_s": list(fit_window), "max_abs_difference_per_s": None,
           "lambda_bar_range_per_s": None, "relative_difference": None,
           "max_difference_over_noise": None, "noise_source": None, "within_noise": None,
           "reason": None}
    if not finite.any():
        out["reason"] = "no step in the fit window where both moving averages are defined"
        return out
    finite_bar = lam_bar[np.isfinite(lam_bar)]
    span = float(np.ptp(finite_bar))
    out["max_abs_difference_per_s"] = float(diff[finite].max())
    out["lambda_bar_range_per_s"] = span
    out["relative_difference"] = float(diff[finite].max() / span) if span > 0 else None
    n_w, n_n = 2 * q + 1, 2 * qn + 1
    if n_n >= n_w:
        out["reason"] = "the narrow window is not narrower than the main window"
        return out
    if np.all(np.isfinite(sigma[inside & np.isfinite(lam)])):
        var_step, out["noise_source"] = np.where(np.isfinite(sigma), sigma ** 2, np.nan), "ensemble variance"
    else:
        var_step, out["noise_source"] = (lam - lam_bar) ** 2, "scatter of lambda about lambda-bar"
    # Var(narrow - wide) = s^2 (1/n_narrow - 1/n_wide) for white noise of variance s^2 per step,
    # the narrow window being nested in the wide one.
    s2 = A.moving_average(var_step, q)
    noise = np.sqrt(s2 * (1.0 / n_n - 1.0 / n_w))[inside][finite]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = diff[finite] / noise
    ratio = ratio[np.isfinite(ratio)]
    if ratio.size == 0:
        out["reason"] = "the noise of lambda-bar is zero or undefined in the fit window"
        return out
    out["max_difference_over_noise"] = float(ratio.max())
    out["within_noise"] = bool(ratio.max() <= NOISE_SIGMAS)
    return out


def _spearman(t, V_bar, lam_bar, t_from, what) -> dict:
    keep = t >= t_from
    out = {"rho": None, "pvalue": None, "t_range_s": [float(t_from), float(t[-1])],
           "t_range_from": what, "n_points": int(np.count_nonzero(keep & np.isfinite(V_bar) & np.isfinite(lam_bar))),
           "monotonic": None, "reason": None}
    try:
        rho, p = A.spearman_monotonic(V_bar[keep], lam_bar[keep])
    except AnalysisError as err:
        out["reason"] = str(err)
        return out
    out.update(rho=rho, pvalue=p, monotonic=bool(abs(rho) >= MONOTONIC_RHO))
    return out


def _lowpass(rec: Record, lam, keep_fraction, ref_dt):
    applied = min(1.0, keep_fraction * rec.dt / ref_dt)
    n_bins = rec.t.size // 2 + 1
    n_keep = max(1, int(np.floor(applied * n_bins + 0.5)))
    info = {"keep_fraction": keep_fraction, "reference_dt_s": ref_dt, "keep_fraction_applied": applied,
            "bins_kept": n_keep, "bins": n_bins, "cutoff_hz": n_keep / (rec.t.size * rec.dt)}
    return A.lowpass(lam, applied, nan_policy="interpolate"), info


def _record_windows(spec: RecordSpec, rec: Record, p: dict) -> tuple[tuple, tuple | None]:
    """The lambda fit window and the V parabola window (or None) [s] of a record: the analysis
    options its RecordSpec names (values in p), the whole record for a record without a fit."""
    lam_window = p[spec.fit.option] if spec.fit else (float(rec.t[0]), float(rec.t[-1]))
    return lam_window, (p[spec.parabola.option] if spec.parabola else None)


def _record_description(rec: Record, inside, q: int, qn: int, p: dict) -> dict:
    """The summary's "runs", "record" and "window" entries of one record: how many runs and
    blocks, its sampling and times [s], the moving-average widths used [s]."""
    t = rec.t
    return {"runs": {"merged_max": rec.n_runs, "merged_min": int(rec.count.min()),
                     "lambda_count_min_in_fit_window": int(rec.lambda_count[inside].min()) if inside.any() else None,
                     "blocks": int(rec.block_lambda.shape[0])},
            "record": {"t_start_s": float(t[0]), "t_end_s": float(t[-1]), "dt_s": rec.dt, "samples": int(t.size),
                       "sampling": rec.sampling, "bin_width_s": rec.bin_width,
                       "unavailable": list(rec.unavailable),
                       "t0_attr_s": rec.t0, "stop_time_s": rec.stop_time},
            "window": {"width_s": (2 * q + 1) * rec.dt, "q": q, "requested_width_s": p["window_s"],
                       "narrow_width_s": (2 * qn + 1) * rec.dt, "narrow_q": qn,
                       "requested_narrow_width_s": p["narrow_window_s"]}}


def _lag(sc: dict, start, start_err: float, boot: dict, onset: bool) -> dict:
    """The lag [s] of the sign change `sc` after the reference event at `start` [s] (None: no
    event), with its error: the joint bootstrap (onset) or the sign change's (decay), else the
    errors in quadrature; a reason when there is no lag."""
    lag = {"value_s": None, "err_s": None, "err_source": None, "reason": None}
    if sc["t_s"] is None or start is None:
        lag["reason"] = ("no sign change" if sc["t_s"] is None else "no avalanche onset" if onset
                         else "no reference event (a record without a role)")
        return lag
    lag["value_s"] = sc["t_s"] - start
    lag_boot = boot["lag"] if onset else boot["sign_change"]
    if lag_boot["err"] is not None:
        lag["err_s"] = lag_boot["err"]
        lag["err_source"] = "bootstrap over runs (joint draws)" if onset else "bootstrap over runs"
    else:
        lag["err_s"] = math.hypot(sc["err_s"], start_err)
        lag["err_source"] = "errors in quadrature" if onset else "error of the sign change"
    return lag


def _marked_events(avalanche_onset: dict | None, stop_time) -> list[tuple[float, str]]:
    """The events the record's figure marks: the avalanche onset and the drum stop [s]."""
    events = []
    if avalanche_onset is not None and avalanche_onset["t_s"] is not None:
        events.append((avalanche_onset["t_s"], f"avalanche onset {avalanche_onset['t_s']:.4g} s"))
    if stop_time is not None:
        events.append((stop_time, f"drum stops {stop_time:g} s"))
    return events


def _analyze_record(rec: Record, spec: RecordSpec, p: dict, seed, ref_dt,
                    notes: list) -> tuple[dict, dict]:
    """One record of a file: moving averages, low-pass, the sign change of lambda on its fit
    window, the avalanche onset on its parabola window (if any), the lag after its reference
    event (role "onset": the avalanche onset; role "decay": the drum stop; no role: none), the
    window check and Spearman's rho.  Returns (summary branch, plot data)."""
    onset, decay = spec.role == "onset", spec.role == "decay"
    lam_window, V_window = _record_windows(spec, rec, p)
    t = rec.t
    if rec.n_runs == 0:
        raise AnalysisError(f"the {rec.name} record holds no merged runs yet (count = 0 everywhere)")
    q = A.window_samples(p["window_s"], rec.dt)
    qn = A.window_samples(p["narrow_window_s"], rec.dt)
    lam = np.where(rec.lambda_count > 0, rec.lambda_mean, np.nan)
    if not np.isfinite(lam).any():
        raise AnalysisError(f"the {rec.name} record holds no finite lambda")
    lam_bar = A.moving_average(lam, q, edges="nan")
    lam_bar_narrow = A.moving_average(lam, qn, edges="nan")
    V_bar = A.moving_average(rec.V_mean, q, edges="nan")
    lam_low, low_info = _lowpass(rec, lam, p["keep_fraction"], ref_dt)
    if low_info["bins_kept"] < 3:
        notes.append(f"{rec.name}: the low-pass filter keeps only {low_info['bins_kept']} frequency bins")
    sig_lam = _sem(rec.lambda_var, rec.lambda_count)  # per step, for the noise of lambda-bar
    inside = (t >= lam_window[0]) & (t <= lam_window[1])

    # Sign change of lambda: linear fit of the run-averaged lambda(t) (Figs. 3, 4), at the fit
    # resolution p["fit_bin_s"], weighted with the blocks' error profile (see _fit_sigma).
    block_dt = float(np.median(np.diff(rec.block_t))) if rec.block_t.size > 1 else rec.dt
    q_blocks = A.window_samples(PROFILE_WIDTH_S, block_dt) if PROFILE_WIDTH_S >= block_dt else 0
    fs_lam = _fit_series(t, lam, rec.lambda_var, rec.lambda_count, rec.dt, p["fit_bin_s"])
    q_fit = A.window_samples(p["window_s"], rec.dt * fs_lam.m) if p["window_s"] >= rec.dt * fs_lam.m else 0
    fit, sc = _weighted_fit(A.linear_zero_crossing, fs_lam, lam_window, rec.block_t, rec.block_lambda,
                            q_blocks, q_fit)
    if fit is not None:
        sc["slope_per_s2"] = fit.slope
    sc["lambda_bar_crossings_s"] = A.sign_changes(t, lam_bar, lam_window).tolist()
    sc["lowpass_crossings_s"] = A.sign_changes(t, lam_low, lam_window).tolist()

    # Avalanche onset: vertex of the parabola fitted to V(t) (Fig. 3).
    vfit = None
    if V_window is not None:
        fs_V = _fit_series(t, rec.V_mean, rec.V_var, rec.count, rec.dt, p["fit_bin_s"])
        vfit, av = _weighted_fit(A.parabola_minimum, fs_V, V_window, rec.block_t, rec.block_V,
                                 q_blocks, q_fit)
        av.pop("slope_per_s2", None)

    boot = _bootstrap(rec, lam_window, V_window, p["n_boot"], seed)
    sc = {**_estimate(fit.t_star if fit else None, fit.t_star_err if fit else None, boot["sign_change"]), **sc}
    out = {"present": True, **_record_description(rec, inside, q, qn, p), "lowpass": low_info,
           "sign_change": sc}
    if abs(rec.t0 - t[0]) > 0.5 * rec.dt:
        notes.append(f"{rec.name}: attribute t0 = {rec.t0:g} s differs from t[0] = {t[0]:g} s; t is used")

    out["avalanche_onset"] = out["decay_start"] = None
    start, start_err, start_what = None, 0.0, ""
    if V_window is not None:
        av = {**_estimate(vfit.t_min if vfit else None, vfit.t_min_err if vfit else None, boot["V_minimum"]), **av}
        out["avalanche_onset"] = av
    if onset:
        start, start_err, start_what = av["t_s"], av["err_s"], "avalanche onset (V minimum)"
    elif decay:
        out["decay_start"] = {"t_s": rec.stop_time, "err_s": 0.0, "source": "stop_time attribute (drum stop)"}
        start, start_err, start_what = rec.stop_time, 0.0, "drum stop"
        if not t[0] <= rec.stop_time <= t[-1]:
            notes.append(f"decay: stop_time = {rec.stop_time:g} s lies outside the record")

    out["lag"] = _lag(sc, start, start_err, boot, onset)
    out["window_check"] = _window_check(rec, lam, lam_bar, lam_bar_narrow, sig_lam, q, qn, lam_window)

    # Fig. 5: lambda-bar against the moving-averaged V from the start of the avalanche change.
    if start is None:
        start, start_what = float(t[0]), "record start (no avalanche onset found)"
    out["spearman"] = _spearman(t, V_bar, lam_bar, start, start_what)
    branch = t >= start
    events = _marked_events(out["avalanche_onset"], rec.stop_time)
    plot = {"t": t, "lam": lam, "lam_bar": lam_bar, "lam_low": lam_low, "fit": fit, "fit_window": lam_window,
            "V": rec.V_mean, "vfit": vfit, "V_window": V_window, "events": events,
            "V_branch": V_bar[branch], "lam_branch": lam_bar[branch]}
    return out, plot


_BRANCH_KEYS = ("runs", "record", "window", "lowpass", "sign_change", "avalanche_onset", "decay_start",
                "lag", "window_check", "spearman")


def _absent(name: str) -> dict:
    return {"present": False, "reason": f"the file has no {name}/ record", **{k: None for k in _BRANCH_KEYS}}


def _summary_records(protocol: Protocol) -> list[str]:
    """The branches of a summary: the protocol's records, and (when it has a record with a
    role) one per role of the paper, an absent one named after the role if it has no such
    record; in the registry's order of record names."""
    names = list(protocol.record_names)
    roles = {r.role for r in protocol.records} - {None}
    if roles:
        names += [role for role in ROLES if role not in roles and role not in names]
    order = {n: i for i, n in enumerate(record_names())}
    return sorted(names, key=lambda n: order.get(n, len(order)))


def _role_branches(protocol: Protocol) -> dict[str, str]:
    """{role: summary branch} for the paper's comparison: the record with that role, or the
    role's name (an absent branch) when the protocol has a record with another role."""
    named = {r.role: r.name for r in protocol.records if r.role is not None}
    return {role: named.get(role, role) for role in ROLES} if named else {}


def _comparison(summary, branches: dict[str, str] | None = None) -> list[dict]:
    """Rows of our values next to the paper's, for the roles in `branches` ({role: branch};
    default: each role's branch of the same name)."""
    rows = []
    branches = {role: role for role in ROLES} if branches is None else branches

    def row(quantity, role, getter, paper_key):
        if role not in branches:
            return
        b = summary[branches[role]]
        ours, err = getter(b) if b["present"] else (None, None)
        pv, pe = PAPER[paper_key]
        diff = None if ours is None else ours - pv
        combined = math.hypot(err, pe) if (err is not None and ours is not None) else None
        rows.append({"quantity": quantity, "branch": branches[role], "unit": "s", "ours": ours, "ours_err": err, "paper": pv,
                     "paper_err": pe, "difference": diff,
                     "difference_over_err": (diff / combined) if combined else None})

    row("avalanche onset (V minimum)", "onset", lambda b: (b["avalanche_onset"]["t_s"], b["avalanche_onset"]["err_s"]),
        "onset_time_s")
    row("onset sign change of lambda", "onset", lambda b: (b["sign_change"]["t_s"], b["sign_change"]["err_s"]),
        "onset_sign_change_s")
    row("onset lag", "onset", lambda b: (b["lag"]["value_s"], b["lag"]["err_s"]), "onset_lag_s")
    row("decay start (drum stop)", "decay", lambda b: (b["decay_start"]["t_s"], b["decay_start"]["err_s"]),
        "decay_start_s")
    row("decay sign change of lambda", "decay", lambda b: (b["sign_change"]["t_s"], b["sign_change"]["err_s"]),
        "decay_sign_change_s")
    row("decay lag", "decay", lambda b: (b["lag"]["value_s"], b["lag"]["err_s"]), "decay_lag_s")
    return rows


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _markdown(s: dict) -> str:
    src = s["source"]
    lines = ["# granchaos ensemble analysis (Maghsoodi & Luijten 2016, Section III)", "",
             f"- file: `{src['path']}` ({src['kind']}, {src['runs_done']} of {src['n_runs_requested']} runs done, "
             f"seed {src['seed']})",
             f"- produced by granchaos {src['package_version']} (commit {src['git_commit']}), created {src['created']}",
             f"- analysed with granchaos {s['analysis']['package_version']} at {s['analysis']['created']}", "",
             "## Results next to the paper", "",
             "| quantity | ours [s] | paper [s] | (ours − paper)/σ |", "|---|---|---|---|"]
    for r in s["comparison"]:
        lines.append(f"| {r['quantity']} | {value_err(r['ours'], r['ours_err'])} | {value_err(r['paper'], r['paper_err'])} | "
                     f"{value_err(r['difference_over_err'], digits=2)} |")
    lines += ["", f"Paper: {PAPER['runs']} runs; its lags are derived here from its times. "
              "Our errors are the bootstrap over runs where available, else the fit covariance.", ""]
    for name in s["records"]:
        b = s[name]
        lines += [f"## {name}", ""]
        if not b["present"]:
            lines += [f"absent: {b['reason']}", ""]
            continue
        runs, sc, wc, sp = b["runs"], b["sign_change"], b["window_check"], b["spearman"]
        lines += [f"- runs merged: {runs['merged_max']} (min over steps {runs['merged_min']}), "
                  f"runs in blocks: {runs['blocks']}",
                  f"- record {b['record']['t_start_s']:g}–{b['record']['t_end_s']:g} s at dt = {b['record']['dt_s']:g} s; "
                  f"moving average width {b['window']['width_s']:.4g} s (q = {b['window']['q']})",
                  f"- sign change {value_err(sc['t_s'], sc['err_s'])} s ({sc['err_source']}); fit error "
                  f"{value_err(sc['err_fit_s'], digits=2)} s, bootstrap error {value_err(sc['err_bootstrap_s'], digits=2)} s"
                  + (f" ({sc['bootstrap_reason']})" if sc["bootstrap_reason"] else "")
                  + ("" if sc["reason"] is None else f"; fit failed: {sc['reason']}"),
                  f"- sign changes of lambda-bar in the fit window: {_times_list(sc['lambda_bar_crossings_s'])}; "
                  f"of the low-pass: {_times_list(sc['lowpass_crossings_s'])}"]
        if b["avalanche_onset"] is not None:
            av = b["avalanche_onset"]
            lines.append(f"- avalanche onset (V minimum) {value_err(av['t_s'], av['err_s'])} s ({av['err_source']})"
                         + ("" if av["reason"] is None else f"; fit failed: {av['reason']}"))
        if b["decay_start"] is not None:
            lines.append(f"- decay start (drum stop) {b['decay_start']['t_s']:g} s")
        lines += [f"- lag {value_err(b['lag']['value_s'], b['lag']['err_s'])} s ({b['lag']['err_source']})",
                  f"- lambda-bar, {wc['width_s']:.3g} s vs {wc['narrow_width_s']:.3g} s window: max |Δ| = "
                  f"{value_err(wc['max_abs_difference_per_s'], digits=3)} 1/s = {value_err(wc['relative_difference'], digits=2)} "
                  f"of its range, {value_err(wc['max_difference_over_noise'], digits=3)} σ; within noise: {wc['within_noise']}",
                  f"- Spearman ρ(V, lambda-bar) from {sp['t_range_s'][0]:.4g} s ({sp['t_range_from']}): "
                  f"{value_err(sp['rho'], digits=3)}, monotonic (|ρ| ≥ {MONOTONIC_RHO}): {sp['monotonic']}"
                  + ("" if sp["reason"] is None else f" ({sp['reason']})"), ""]
    lines += ["## Figures", ""]
    for name, paths in s["figures"].items():
        lines.append(f"- {name}: " + (", ".join(f"`{Path(x).name}`" for x in paths) if paths else "not drawn"))
    if s["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in s["notes"]]
    return "\n".join(lines) + "\n"


def _times_list(times, shown: int = 8) -> str:
    """'none', or the times [s] (the first `shown` and a count of the rest when there are many)."""
    times = list(times)
    if not times:
        return "none"
    text = ", ".join(f"{x:.4g}" for x in times[:shown])
    if len(times) > shown:
        text += f", ... ({len(times)} in all)"
    return text + " s"


_DEFAULTS = A.AnalysisParams()


def analyze_ensemble(path, out_dir, *, window_s: float = _DEFAULTS.window_s,
                     narrow_window_s: float = _DEFAULTS.narrow_window_s,
                     keep_fraction: float = _DEFAULTS.keep_fraction, onset_fit=_DEFAULTS.onset_fit,
                     decay_fit=_DEFAULTS.decay_fit, onset_V_fit=_DEFAULTS.onset_V_fit,
                     n_boot: int = _DEFAULTS.n_boot, seed: int = _DEFAULTS.seed,
                     fit_bin_s: float | None = _DEFAULTS.fit_bin_s, windows: dict | None = None) -> dict:
    """Section III from the ensemble file at `path`; figures and summary.{json,md} into out_dir.
    The defaults are :class:`granchaos.analysis.AnalysisParams`'s (``**params.analysis_kwargs()``).

    window_s, narrow_window_s: widths (2q+1)*dt [s] of Eq. (2), the main one and the narrower one
    it is compared with; keep_fraction: low-pass fraction of the per-time-step spectrum (if the
    file is sampled every dt > model.dt of its config, the fraction is scaled by dt/model.dt so
    the cut-off frequency stays that of the paper); onset_fit, decay_fit: (t0, t1) [s] of the
    linear fits of lambda; onset_V_fit: (t0, t1) [s] of the parabola fit of V; windows:
    {analysis option: (t0, t1) [s]} for the windows other protocols' records declare (default:
    each one's declared default; see :class:`granchaos.protocols.RecordSpec`); n_boot, seed:
    bootstrap replicates and their seed (each record draws from its own child stream).
    Every record of the file's protocol is analysed the same way (:func:`_analyze_record`); the
    comparison with the paper uses the records with a role.
    Returns the summary dict that is also written to out_dir/summary.json (schema in
    docs/ensemble-format.md), with NaN written as null.
    Raises EnsembleFileError/AnalysisError (one line) for an unreadable file, a fit window
    outside its record, or a moving-average window longer than its record.
    """
    from . import __version__

    params = _checked_params(window_s, narrow_window_s, keep_fraction, onset_fit, decay_fit,
                             onset_V_fit, n_boot, seed, fit_bin_s, windows)
    ens = read_ensemble(path)
    protocol = get_protocol(ens.kind)
    for option, default in protocol.window_defaults().items():
        params.setdefault(option, default)
    _check_windows(ens, protocol, params)  # everything asked for is checked before any work
    notes, model_dt = _file_notes(ens, protocol)

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    every_record = record_names()  # record i draws child i: a record's stream is that of any file
    seeds = dict(zip(every_record, np.random.SeedSequence(params["seed"]).spawn(len(every_record))))
    branches = _summary_records(protocol)
    summary = _summary_head(ens, protocol, params, __version__)
    summary["records"] = branches
    plot_data = {}
    for name in branches:
        if name in ens.records:
            rec = ens.records[name]
            summary[name], plot_data[name] = _analyze_record(rec, protocol.record(name), params, seeds[name],
                                                             model_dt or rec.dt, notes)
        else:
            summary[name] = _absent(name)
    role_branch = _role_branches(protocol)
    summary["comparison"] = _comparison(summary, role_branch)
    figures = _draw_figures(ens, protocol, summary, plot_data, role_branch, out_dir, notes)
    summary["figures"] = {k: (None if v is None else [str(x) for x in v]) for k, v in figures.items()}
    summary["notes"] = notes

    summary = _jsonable(summary)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    (out_dir / "summary.md").write_text(_markdown(summary))
    return summary


def _checked_params(window_s, narrow_window_s, keep_fraction, onset_fit, decay_fit, onset_V_fit,
                    n_boot, seed, fit_bin_s, windows) -> dict:
    """The analysis settings as the dict the record analysis reads; AnalysisError (one line) for
    a value that makes no sense."""
    params = {"window_s": float(window_s), "narrow_window_s": float(narrow_window_s),
              "keep_fraction": float(keep_fraction),
              "onset_fit": _window_param("onset_fit", onset_fit), "decay_fit": _window_param("decay_fit", decay_fit),
              "onset_V_fit": _window_param("onset_V_fit", onset_V_fit), "n_boot": n_boot, "seed": seed,
              "fit_bin_s": None if not fit_bin_s else float(fit_bin_s)}
    for option, window in (windows or {}).items():
        params[option] = _window_param(option, window)
    if params["fit_bin_s"] is not None and not (math.isfinite(params["fit_bin_s"]) and params["fit_bin_s"] > 0):
        raise AnalysisError(f"fit_bin_s must be positive and finite (or None), got {fit_bin_s}")
    if not 0 < params["keep_fraction"] <= 1:
        raise AnalysisError(f"keep_fraction must lie in (0, 1], got {keep_fraction}")
    if int(n_boot) != n_boot or n_boot < 2:
        raise AnalysisError(f"n_boot must be an integer >= 2, got {n_boot}")
    if int(seed) != seed or seed < 0:
        raise AnalysisError(f"seed must be a non-negative integer, got {seed}")
    params["n_boot"], params["seed"] = int(n_boot), int(seed)
    return params


def _check_windows(ens, protocol, params: dict) -> None:
    """Every moving-average width shorter than each record, every declared window inside it."""
    for rec in ens.records.values():
        _window_fits("window_s", params["window_s"], rec)
        _window_fits("narrow_window_s", params["narrow_window_s"], rec)
        spec = protocol.record(rec.name)
        for w in (spec.fit, spec.parabola):
            if w is not None:
                _inside_record(w.option, params[w.option], rec)


def _file_notes(ens, protocol) -> tuple[list[str], float | None]:
    """(notes on what the file lacks, its config's model.dt [s] or None)."""
    notes: list[str] = []
    for name in protocol.record_names:
        if name not in ens.records:
            notes.append(f"kind is '{ens.kind}' but the file has no {name}/ record; reported as absent")
    if ens.runs_done.size < ens.n_runs_requested:
        notes.append(f"ensemble incomplete: {ens.runs_done.size} of {ens.n_runs_requested} runs done")
    model = ens.config_dict.get("model")
    try:
        model_dt = float(model["dt"])
        if not (math.isfinite(model_dt) and model_dt > 0):
            raise ValueError
    except (TypeError, KeyError, ValueError):
        model_dt = None
        notes.append("config has no valid model.dt: keep_fraction is applied to the stored sampling as it is")
    return notes, model_dt


def _summary_head(ens, protocol, params: dict, version: str) -> dict:
    """The summary's format, source (the file's identity), analysis settings and the paper's
    numbers."""
    return {"format": SUMMARY_FORMAT,
            "source": {"path": str(ens.path), "format": ens.format, "kind": ens.kind, "seed": ens.seed,
                       "n_runs_requested": ens.n_runs_requested, "runs_done": int(ens.runs_done.size),
                       "package_version": ens.package_version, "git_commit": ens.git_commit,
                       "created": ens.created, "config": ens.config_dict},
            "analysis": {"package_version": version,
                         "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                         "window_s": params["window_s"], "narrow_window_s": params["narrow_window_s"],
                         "keep_fraction": params["keep_fraction"], "onset_fit_s": list(params["onset_fit"]),
                         "decay_fit_s": list(params["decay_fit"]), "onset_V_fit_s": list(params["onset_V_fit"]),
                         "n_boot": params["n_boot"], "seed": params["seed"],
                         "fit_bin_s": params["fit_bin_s"],
                         "windows_s": {o: list(params[o]) for o in protocol.window_defaults()},
                         "min_bootstrap_runs": MIN_BOOTSTRAP_RUNS, "monotonic_rho_min": MONOTONIC_RHO,
                         "noise_sigmas": NOISE_SIGMAS},
            "paper": {k: (v if k == "runs" else {"value": v[0], "err": v[1]}) for k, v in PAPER.items()}}
