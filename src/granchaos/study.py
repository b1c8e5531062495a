"""`granchaos study reproduction`: does granchaos reproduce the paper's numbers?

From the shipped reference ensemble (or any pair ensemble file) and optional variant files this
module computes the numbers of docs/reproduction.md, its figures and a summary JSON
(:mod:`granchaos.study_page` writes the page from it); no number is written by hand.  SI units
throughout (times in s, lambda in 1/s, V in m/s).

* **Table** (one row per paper number): the estimate of `report.analyze_ensemble` on the whole
  file (fits of the 0.01 s bins, bootstrap errors over runs), the paper's value, (ours - paper)/sigma
  with sigma = hypot(ours_err, paper_err), and a verdict (`verdict`).  Spearman rho(V, lambda-bar)
  of Fig. 5 is estimated on the per-run 0.1 s blocks (Eq. (2) width 0.5 s = 5 blocks) so that it
  has a bootstrap error.
* **Convergence**: the same estimators on subsets of the runs (the N lowest run indices, N = 25,
  50, 100, ... and all), from the per-run blocks (`report.bootstrap_record`: unweighted fits of
  the run-averaged 0.1 s blocks, errors from the bootstrap).
* **V-bar(t)** over the start of the onset record in bins (0.25 s) from the blocks, mean over runs
  with its standard error, and the parabola of the table's fit.
* **Cost**: core-hours per 100 runs from the files' `sessions` attribute (compute seconds of the
  workers, summed over the sessions that computed runs).
* **Sensitivity**: each variant file -> its onset sign change (and avalanche onset) in the same
  table; a variant with the reference's seed whose common runs have bitwise the same V blocks is
  a tangent-only variant (e.g. protocol.perturb_at): its paired differences of lambda per window
  and of the sign change come from per-run differences.  Observables ``lambda_all`` (no rattler
  exclusion) and ``lambda_si`` (SI metric) stored as blocks in the reference file are paired with
  its ``lambda`` the same way; absent ones are named in one line.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import analysis as A
from .analysis import MIN_BOOTSTRAP_RUNS, AnalysisError
from .ensemble_file import session_cost
from .errors import GranchaosError
# The block estimates (study_blocks) and the verdicts (study_verdicts) live in their own modules;
# their names stay importable from here.
from .study_blocks import (_aligned, _block_means, _spearman_of_blocks,  # noqa: F401
                           _subset, block_estimates, block_spearman, paired_difference,
                           speed_bins)
from .finite_study import finite_summary
from .study_readings import fit_window_difference, readings_section
from .study_verdicts import (AGREE_SIGMAS, LAG_SIGMAS, OUTSIDE_WINDOW,  # noqa: F401
                             RESOLVED_FRACTION, _monotonic_verdict, _row, fmt, root_in_window,
                             verdict, verdict_paragraphs)

STUDY_FORMAT = "granchaos-study-reproduction/1"


SIZES_FROM = 25
"""The convergence sizes are SIZES_FROM * 2^k (25, 50, 100, 200, 400, ...) up to the runs
available, plus all runs."""

PAIRED_OBSERVABLES = {"lambda_si": "f: metric in SI units, m and m/s (observable lambda_si)",
                      "lambda_all": "g: no rattler exclusion (observable lambda_all)"}
"""Tangent-only variants measured in the same runs as lambda (observables lambda_si, lambda_all), when a
file stores their per-run blocks; otherwise as ensembles with lyapunov.growth_rate (below)."""

PLANNED_VARIANTS = {"h": {"change": "model.coulomb_cap = 'elastic'", "kind": "pair",
                          "config": "studies/reproduction/variants/h-elastic-cap.toml"},
                    "i": {"change": "lyapunov.project_rattlers = True", "kind": "pair",
                          "config": "studies/reproduction/variants/i-project-rattlers.toml"},
                    "j": {"change": "lyapunov.metric = 'positions'", "kind": "onset",
                          "config": "studies/reproduction/variants/j-positions-metric.toml"},
                    "k": {"change": "lyapunov.metric = 'velocities'", "kind": "onset",
                          "config": "studies/reproduction/variants/k-velocities-metric.toml"},
                    "l": {"change": "lyapunov.exclusion = 'no_wall_contacts'", "kind": "onset",
                          "config": "studies/reproduction/variants/l-no-wall-contacts.toml"}}
"""Variants whose configs and commands exist (studies/reproduction/README.md) but whose ensemble
may not be computed yet: a planned variant not given as --variant is listed on the page as "not
yet computed" (summary["pending_variants"]), not an error."""

GROWTH_RATE_OF = {"lambda_si": "si_metric", "lambda_all": "all_disks"}
"""The lyapunov.growth_rate that makes each observable the record lambda of a variant file."""


class StudyError(GranchaosError):
    """Bad input to the study (a missing file, a bad --variant); one line."""


@dataclass(frozen=True)
class StudyParams(A.AnalysisParams):
    """The analysis settings (:class:`granchaos.analysis.AnalysisParams`, the paper's windows by
    default) and the study's own: vbar_bin_s, vbar_until_s [s] the bins of the V-bar table at
    the start of the onset record, sizes the run counts of the convergence table (None: 25 x
    2^k)."""

    vbar_bin_s: float = 0.25
    vbar_until_s: float = 5.0
    sizes: tuple | None = None


# ------------------------------------------------------------------------------ the study

def default_sizes(runs: int) -> list[int]:
    """SIZES_FROM * 2^k below `runs`, and `runs` itself."""
    sizes, n = [], SIZES_FROM
    while n < runs:
        sizes.append(n)
        n *= 2
    return sizes + [runs]


def parse_variant(text: str) -> tuple[str, Path]:
    """'NAME=FILE' -> (NAME, Path); StudyError (one line) otherwise or if FILE is missing."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise StudyError(f"--variant {text!r} must be NAME=FILE")
    if not name.replace("_", "").replace("-", "").isalnum():
        raise StudyError(f"--variant name {name!r} must be letters, digits, '-' or '_'")
    if not Path(path).is_file():
        raise StudyError(f"--variant {name}: file {path} does not exist")
    return name, Path(path)


def _config_change(ref_cfg: dict, cfg: dict) -> str:
    """The fields in which `cfg` differs from `ref_cfg`, both resolved ('same config' if none)."""
    from .config import config_changes

    return ", ".join(config_changes(ref_cfg, cfg)) or "same config"


def _paper_rows(summ: dict, blocks: dict, runs: int, p: StudyParams) -> list[dict]:
    """The table rows of the reference ensemble next to the paper."""
    from .report import PAPER

    on, off = summ["onset"], summ["decay"]
    rows = []

    def branch(b, getter):
        return getter(b) if b.get("present") else (None, None)

    def why(b, key):
        if not b.get("present"):
            return b.get("reason")
        e = b[key]
        return e.get("reason") or e.get("bootstrap_reason")

    av = branch(on, lambda b: (b["avalanche_onset"]["t_s"], b["avalanche_onset"]["err_s"]))
    rows.append(_row("avalanche onset (minimum of the parabola of V over the onset V fit window)",
                     "onset_time", "s", *av, *PAPER["onset_time_s"], runs, "analyze_ensemble",
                     why(on, "avalanche_onset")))
    sc = branch(on, lambda b: (b["sign_change"]["t_s"], b["sign_change"]["err_s"]))
    rows.append(_row("onset sign change of λ (linear fit)", "onset_sign_change", "s", *sc,
                     *PAPER["onset_sign_change_s"], runs, "analyze_ensemble", why(on, "sign_change"),
                     fit_window=p.onset_fit))
    lag = branch(on, lambda b: (b["lag"]["value_s"], b["lag"]["err_s"]))
    rows.append(_row("onset lag (sign change − avalanche onset)", "onset_lag", "s", *lag,
                     *PAPER["onset_lag_s"], runs, "analyze_ensemble", why(on, "lag")))
    dsc = branch(off, lambda b: (b["sign_change"]["t_s"], b["sign_change"]["err_s"]))
    rows.append(_row("decay sign change of λ (linear fit, drum stopped at the stop time)",
                     "decay_sign_change", "s", *dsc, *PAPER["decay_sign_change_s"], runs,
                     "analyze_ensemble", why(off, "sign_change"), fit_window=p.decay_fit))
    dlag = branch(off, lambda b: (b["lag"]["value_s"], b["lag"]["err_s"]))
    rows.append(_row("decay lag (sign change − drum stop)", "decay_lag", "s", *dlag,
                     *PAPER["decay_lag_s"], runs, "analyze_ensemble", why(off, "lag")))
    for name, label in (("onset", "onset"), ("decay", "decay")):
        sp = blocks.get(name, {}).get("spearman", {"rho": None, "err": None})
        row = _row(f"Spearman ρ(V̄, λ̄), {label} (0.1 s blocks)", f"spearman_{name}", "1",
                   sp.get("rho"), sp.get("err"), 1.0, 0.0, runs, "per-run blocks, bootstrap",
                   sp.get("reason"))
        row["paper"], row["paper_err"], row["z"] = None, None, None
        row["verdict"] = _monotonic_verdict(sp.get("rho"), sp.get("err"))
        rows.append(row)
    return rows


def _convergence(ens, p: StudyParams) -> dict:
    runs = min(int(r.block_lambda.shape[0]) for r in ens.records.values())
    sizes = sorted({n for n in (p.sizes or default_sizes(runs)) if MIN_BOOTSTRAP_RUNS <= n <= runs})
    if not sizes:
        raise StudyError(f"--sizes {' '.join(map(str, p.sizes or []))}: none lies between "
                         f"{MIN_BOOTSTRAP_RUNS} and the {runs} runs of the reference ensemble")
    out = {"sizes": sizes, "onset": [], "decay": []}
    for name, rec in ens.records.items():
        for n in sizes:
            out[name].append({"N": n, **block_estimates(_subset(rec, n), p, p.seed + n, None)})
    return out


def _convergence_panels(conv: dict) -> list[dict]:
    from .report import PAPER

    def series(name, getter):
        pts = conv.get(name, [])
        vals = [getter(x) for x in pts]
        return ([x["N"] for x in pts], [np.nan if v[0] is None else v[0] for v in vals],
                [np.nan if v[1] is None else v[1] for v in vals])

    specs = [("avalanche onset", "s", "onset", lambda x: (x["V_minimum"]["value"], x["V_minimum"]["err"]),
              PAPER["onset_time_s"]),
             ("onset sign change", "s", "onset", lambda x: (x["sign_change"]["value"], x["sign_change"]["err"]),
              PAPER["onset_sign_change_s"]),
             ("decay sign change", "s", "decay", lambda x: (x["sign_change"]["value"], x["sign_change"]["err"]),
              PAPER["decay_sign_change_s"]),
             ("decay lag", "s", "decay", lambda x: (x["lag"]["value"], x["lag"]["err"]), PAPER["decay_lag_s"]),
             ("Spearman ρ onset", "", "onset", lambda x: (x["spearman"]["rho"], x["spearman"]["err"]), None),
             ("Spearman ρ decay", "", "decay", lambda x: (x["spearman"]["rho"], x["spearman"]["err"]), None)]
    panels = []
    for title, unit, name, getter, paper in specs:
        if not conv.get(name):
            continue
        N, v, e = series(name, getter)
        panels.append({"title": title, "unit": unit, "N": N, "value": v, "err": e, "paper": paper})
    return panels


def _variant(name: str, path: Path, ref, ref_path: Path, ref_summary: dict, p: StudyParams,
             out_dir: Path) -> dict:
    from .report import analyze_ensemble, read_ensemble

    ens = read_ensemble(path)
    summ = analyze_ensemble(path, out_dir / "variants" / name, **p.analysis_kwargs())
    on = summ["onset"]
    v = {"name": name, "file": str(path), "kind": ens.kind, "seed": ens.seed,
         "runs": int(ens.runs_done.size), "change": _config_change(ref.config_dict, ens.config_dict),
         "onset_sign_change": None, "avalanche_onset": None, "difference_from_reference": None,
         "paired": None, "cost": session_cost(path), "speed_bins": None,
         "decay_sign_change": None, "decay_difference_from_reference": None}
    dec, rdec = summ.get("decay") or {}, ref_summary.get("decay") or {}
    if dec.get("present") and dec["sign_change"]["t_s"] is not None:  # a pair variant
        a = {"value": dec["sign_change"]["t_s"], "err": dec["sign_change"]["err_s"]}
        a["in_fit_window"] = root_in_window(a["value"], a["err"], p.decay_fit)
        v["decay_sign_change"] = a
        if rdec.get("present") and rdec["sign_change"]["t_s"] is not None:
            r = rdec["sign_change"]
            err = (math.hypot(a["err"], r["err_s"]) if a["err"] is not None and r["err_s"] is not None
                   else None)
            v["decay_difference_from_reference"] = {
                "value": a["value"] - r["t_s"], "err": err,
                "z": (a["value"] - r["t_s"]) / err if err else None,
                "comparable": a["in_fit_window"] and root_in_window(r["t_s"], r["err_s"], p.decay_fit)}
    if on.get("present"):
        v["speed_bins"] = speed_bins(ens.records["onset"], p.vbar_bin_s, p.vbar_until_s)
        v["onset_sign_change"] = {"value": on["sign_change"]["t_s"], "err": on["sign_change"]["err_s"]}
        v["onset_sign_change"]["in_fit_window"] = root_in_window(
            v["onset_sign_change"]["value"], v["onset_sign_change"]["err"], p.onset_fit)
        v["avalanche_onset"] = {"value": on["avalanche_onset"]["t_s"], "err": on["avalanche_onset"]["err_s"]}
        r = ref_summary["onset"]["sign_change"]
        a = v["onset_sign_change"]
        if a["value"] is not None and r["t_s"] is not None:
            err = (math.hypot(a["err"], r["err_s"]) if a["err"] is not None and r["err_s"] is not None
                   else None)
            comparable = a["in_fit_window"] and root_in_window(r["t_s"], r["err_s"], p.onset_fit)
            v["difference_from_reference"] = {"value": a["value"] - r["t_s"], "err": err,
                                              "z": (a["value"] - r["t_s"]) / err if err else None,
                                              "comparable": comparable}
        v["paired"] = _paired_variant(ens, ref, p)
    paired = v["paired"] is not None
    v["fit_window_lambda"] = {
        name: fit_window_difference(ref.records[name], ens.records[name], window,
                                    paired and (name == "onset" or v["paired"]["decay"] is not None))
        for name, window in (("onset", p.onset_fit), ("decay", p.decay_fit))
        if name in ref.records and name in ens.records}
    return v


def _paired_variant(ens, ref, p: StudyParams) -> dict | None:
    """Paired differences of a variant against the reference on their common runs, if it has the
    same seed and the V blocks of the common runs are bitwise equal (same trajectories): the
    onset record's (windows, sign change over p.onset_fit) at the top level and, for a pair
    variant whose decay runs are the reference's too, the decay record's under "decay"
    (p.decay_fit; None when there is no such decay record)."""
    if ens.seed != ref.seed:
        return None
    out = _paired_record(ref.records.get("onset"), ens.records.get("onset"),
                         onset_windows(ref), p.onset_fit, p)
    if out is not None:
        out["decay"] = _paired_record(ref.records.get("decay"), ens.records.get("decay"),
                                      decay_windows(ref), p.decay_fit, p)
    return out


def _paired_record(a, b, windows, fit_window, p: StudyParams) -> dict | None:
    """study_blocks.paired_difference of record b's lambda blocks against record a's on their
    common runs, or None if either record is missing, their block times differ or the V blocks
    of the common runs are not bitwise equal (not the same trajectories)."""
    if a is None or b is None:
        return None
    if a.block_t.shape != b.block_t.shape or not np.array_equal(a.block_t, b.block_t):
        return None
    common, Va, Vb = _aligned(a.block_run_index, a.block_V, b.block_run_index, b.block_V)
    if common.size < 2 or not np.array_equal(Va, Vb, equal_nan=True):
        return None
    _, La, Lb = _aligned(a.block_run_index, a.block_lambda, b.block_run_index, b.block_lambda)
    out = paired_difference(a.block_t, La, Lb, windows, fit_window, p.n_boot, p.seed)
    out["same_trajectories"] = "V blocks of the common runs bitwise equal"
    return out


def onset_windows(ens) -> list[tuple[float, float]]:
    """The onset windows of the reproduce check (0-2.5, 2.5-5, 5-10, 10-15, 15-20, 20-25 s at the
    paper's 25 s record), scaled with the file's onset record."""
    return _check_windows(ens)["onset"]


def decay_windows(ens) -> list[tuple[float, float]]:
    """The decay windows [s] of the reproduce check (from the record's start to the drum's stop,
    then the stretches after it), from the file's decay record lengths."""
    return _check_windows(ens)["decay"]


def _check_windows(ens) -> dict[str, list[tuple[float, float]]]:
    from .reproduce import check_windows

    pr = ens.config_dict["protocol"]
    return check_windows(pr["onset_duration"], pr["decay_total"], pr["decay_rotating"])


def _observable_pairs(files: list[tuple[str, Path, object]], p: StudyParams) -> dict:
    """For each observable of PAIRED_OBSERVABLES: the paired difference against ``lambda`` in
    the first file (reference, then the variants in order) that stores onset/blocks/<obs>."""
    out = {}
    for obs, what in PAIRED_OBSERVABLES.items():
        out[obs] = {"description": what, "present": False,
                    "reason": f"no file given has onset/blocks/{obs}"}
        for label, path, ens in files:
            rec = ens.records.get("onset")
            if rec is None or obs not in rec.blocks:  # onset/blocks/<obs> not stored
                continue
            idx, other = rec.block_run_index, rec.blocks[obs]
            common, base, oth = _aligned(rec.block_run_index, rec.block_lambda, idx, other)
            res = paired_difference(rec.block_t, base, oth, onset_windows(ens), p.onset_fit,
                                    p.n_boot, p.seed)
            out[obs] = {"description": what, "present": True, "file": str(path), "file_label": label,
                        "reason": None, **res}
            break
    return out


def _open_inputs(reference, variants: dict | None):
    """(path, EnsembleFile, {name: path}) of the study's files; StudyError / EnsembleFileError
    (one line) for a missing or unreadable file, before any work."""
    from .report import read_ensemble

    ref_path = Path(reference)
    if not ref_path.is_file():
        raise StudyError(f"reference ensemble {ref_path} does not exist")
    variants = {k: Path(v) for k, v in (variants or {}).items()}
    ref = read_ensemble(ref_path)
    if "onset" not in ref.records:
        raise StudyError(f"{ref_path}: the reference needs an onset/ record (a pair ensemble)")
    for path in variants.values():
        read_ensemble(path)
    return ref_path, ref, variants


def _variant_rows(var_results: list[dict], p: StudyParams) -> list[dict]:
    """One table row per variant: its onset sign change of lambda-bar against the paper's."""
    from .report import PAPER

    rows = []
    for v in var_results:
        sc = v["onset_sign_change"] or {"value": None, "err": None}
        rows.append(_row(f"onset sign change of λ, variant {v['name']} ({v['change']})",
                         f"variant_{v['name']}", "s", sc["value"], sc["err"],
                         *PAPER["onset_sign_change_s"], v["runs"],
                         "analyze_ensemble of the variant file", fit_window=p.onset_fit))
    return rows


def _speed_bins_figure(ref, ref_summary: dict, vb: dict, var_results: list[dict], p: StudyParams,
                       out_dir: Path) -> list[str]:
    """The figure of V-bar [m/s] in bins at the start of the onset record (the reference, its
    parabola and onsets, the variants' bins); returns the files written."""
    from . import plots as P
    from .report import PAPER

    def errors(b):
        return [np.nan if e is None else e for e in b["err"]]

    av = ref_summary["onset"]["avalanche_onset"]
    fit_t = fit_V = None
    if av["t_s"] is not None:
        fit = _parabola(ref.records["onset"], p)
        if fit is not None:
            fit_t = np.linspace(p.onset_V_fit[0], p.onset_V_fit[1], 100)
            fit_V = fit.evaluate(fit_t)
    events = [(PAPER["onset_time_s"][0], "paper onset")]
    if av["t_s"] is not None:
        events.append((av["t_s"], "granchaos onset"))
    others = [(f"variant {v['name']}", v["speed_bins"]["t"], v["speed_bins"]["V"],
               errors(v["speed_bins"])) for v in var_results if v.get("speed_bins")]
    fig = P.plot_speed_bins(vb["t"], vb["V"], errors(vb), fit_t, fit_V, events, others)
    return [str(x) for x in P.save_figure(fig, out_dir / "speed_bins")]


def run_study(reference, out_dir, *, variants: dict | None = None, markdown=None,
              params: StudyParams | None = None, command: str = "", finite=None) -> dict:
    """The reproduction study of `reference` (a pair ensemble file) and `variants` {name: path}:
    figures and study.json into out_dir; ``summary["markdown"]`` names its page (`markdown`,
    default out_dir + '.md'), written by :func:`granchaos.study_page.write_study_page`.
    `finite`: finite-perturbation runs files of one study (``granchaos finite --into``, on the
    reference's runs), read together; their fit-window differences join the readings
    (``summary["readings"]``, :mod:`granchaos.study_readings`).
    Returns the summary written to out_dir/study.json.  Raises StudyError / EnsembleFileError /
    AnalysisError (one line) before writing anything for bad input."""
    from . import __version__
    from . import plots as P
    from .report import analyze_ensemble, read_ensemble

    p = params or StudyParams()
    ref_path, ref, variants = _open_inputs(reference, variants)
    finite_paths = [str(f) for f in (finite or [])]
    finite_sum = _finite_summary(finite_paths, ref, p) if finite_paths else None
    out_dir = Path(out_dir)
    md_path = Path(markdown) if markdown else out_dir.parent / (out_dir.name + ".md")

    ref_summary = analyze_ensemble(ref_path, out_dir / "reference", **p.analysis_kwargs())
    runs = int(ref.runs_done.size)
    seeds = np.random.SeedSequence(p.seed).spawn(2)
    blocks = {name: block_estimates(rec, p, seeds[i], None) for i, (name, rec) in
              enumerate(ref.records.items())}
    onset_t = ref_summary["onset"]["avalanche_onset"]["t_s"]
    blocks["onset"]["spearman"] = block_spearman(  # from the table's onset (record start: none)
        ref.records["onset"], float(ref.records["onset"].block_t[0]) if onset_t is None else onset_t,
        p.n_boot, seeds[0], p.window_s)
    rows = _paper_rows(ref_summary, blocks, runs, p)
    offsets = offsets_section(ref, ref_summary, p)
    var_results = [_variant(n, path, ref, ref_path, ref_summary, p, out_dir) for n, path in variants.items()]
    rows += _variant_rows(var_results, p)
    conv = _convergence(ref, p)
    vb = speed_bins(ref.records["onset"], p.vbar_bin_s, p.vbar_until_s)

    figures = {k: v for k, v in ref_summary["figures"].items()}
    figures["convergence"] = [str(x) for x in P.save_figure(P.plot_convergence(_convergence_panels(conv)),
                                                            out_dir / "convergence")]
    figures["speed_bins"] = _speed_bins_figure(ref, ref_summary, vb, var_results, p, out_dir)

    summary = {"format": STUDY_FORMAT, "command": command,
               "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
               "package_version": __version__,
               "reference": {"path": str(ref_path), "runs": runs, "seed": ref.seed, "kind": ref.kind,
                             "git_commit": ref.git_commit, "created": ref.created,
                             "run_ranges": run_ranges(ref.runs_done), "shipped": _is_shipped(ref_path)},
               "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in p.__dict__.items()},
               "rules": {"agree_sigmas": AGREE_SIGMAS, "resolved_fraction": RESOLVED_FRACTION},
               "table": rows, "blocks": blocks, "convergence": conv, "speed_bins": vb,
               "cost": session_cost(ref_path), "variants": var_results,
               "observables": _observable_pairs(
                   [("reference", ref_path, ref)] + [(n, path, read_ensemble(path)) for n, path in variants.items()], p),
               "figures": figures, "markdown": str(md_path), "offsets": offsets,
               "pending_variants": [{"name": k, **v} for k, v in PLANNED_VARIANTS.items()
                                    if k not in variants]}
    from .report import _jsonable

    summary["readings"] = readings_section(summary, finite_sum)
    summary["readings"]["finite_files"] = finite_paths
    summary = _jsonable(summary)
    summary["verdicts"] = verdict_paragraphs(summary)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "study.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


OFFSET_SEED = 26
"""Spawn key of the offsets' bootstrap (SeedSequence([params.seed, OFFSET_SEED])): its own
stream, so that adding the section changed no other number of the study."""


def offsets_section(ref, ref_summary: dict, p: StudyParams) -> dict:
    """Per record (onset, decay): the uniform shift of lambda-bar and the time shift that would
    put the sign change of its linear fit on the paper's (granchaos.offsets, bootstrap over
    runs of the 0.1 s blocks), beside the table's root and the sign changes of the paper's other
    estimators over the fit window (Eq. (2) moving averages of window_s and narrow_window_s,
    the low-pass filter of the analysis)."""
    from .offsets import estimator_crossings, reconciling_offsets
    from .report import PAPER

    seeds = np.random.SeedSequence([p.seed, OFFSET_SEED]).spawn(2)
    out = {}
    for i, (name, key, window) in enumerate((("onset", "onset_sign_change_s", p.onset_fit),
                                             ("decay", "decay_sign_change_s", p.decay_fit))):
        rec = ref.records.get(name)
        if rec is None:
            continue
        try:
            off = reconciling_offsets(rec.block_t, rec.block_lambda, window, PAPER[key][0],
                                      p.n_boot, seeds[i])
        except AnalysisError as err:
            out[name] = {"reason": str(err)}
            continue
        sc = ref_summary[name]["sign_change"]
        lam = np.where(rec.lambda_count > 0, rec.lambda_mean, np.nan)
        cross = estimator_crossings(rec.t, lam, rec.dt, window, (p.window_s, p.narrow_window_s))
        cross["lowpass"] = list(sc.get("lowpass_crossings_s") or [])
        out[name] = {**off, "paper_s": list(PAPER[key]),
                     "table_root_s": {"value": sc.get("t_s"), "err": sc.get("err_s")},
                     "crossings_s": cross}
    return out


def _finite_summary(paths: list[str], ref, p: StudyParams) -> dict:
    """finite_study.finite_summary of the runs files, on the study's fit windows; StudyError
    (one line) when they are not runs of the reference's ensemble seed."""
    from .formats.finite_runs import read_many

    from .config import config_changes

    attrs, _ = read_many(paths)
    if (int(attrs["ensemble_seed"]) != int(ref.seed)
            or config_changes(ref.config_dict, json.loads(attrs["config"]))):
        raise StudyError(f"{paths[0]}: finite-perturbation runs of another ensemble seed or "
                         "config than the reference's: not the same trajectories")
    return finite_summary(paths, n_boot=p.n_boot, seed=p.seed,
                          fits={"onset": p.onset_fit, "decay": p.decay_fit})


def _is_shipped(path: Path) -> bool:
    from .reference_data import reference_ensemble

    shipped = reference_ensemble()
    return shipped is not None and Path(shipped).resolve() == Path(path).resolve()


def _parabola(rec, p: StudyParams):
    """The parabola of V over the onset V window fitted to the 0.01 s bins (drawn in the V-bar
    figure; the table's estimate is analyze_ensemble's weighted fit)."""
    try:
        return A.parabola_minimum(rec.t, rec.V_mean, p.onset_V_fit)
    except AnalysisError:
        return None


# ------------------------------------------------------------------------------ text

def run_ranges(indices) -> str:
    """'0–39, 100–119' for sorted run indices."""
    idx = sorted(int(i) for i in indices)
    if not idx:
        return "none"
    parts, start, prev = [], idx[0], idx[0]
    for i in idx[1:] + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        parts.append(f"{start}" if start == prev else f"{start}–{prev}")
        if i is not None:
            start = prev = i
    return ", ".join(parts)
