"""`granchaos reproduce`: fresh runs on top of the shipped reference ensemble, checked and merged.

1. The shipped binned pair ensemble (:func:`granchaos.reference_ensemble`, runs 0 .. N-1 of
   ensemble seed 0) is the base.  Without it (or with ``fresh_only``) only fresh runs are made.
2. M fresh runs take the indices after the shipped ones (first = max shipped index + 1), so they
   are new data of the same ensemble: same config, seed and bins.
3. Fresh vs shipped, window by window (:func:`compare_windows`): for lambda and V, the mean over
   runs of each run's window average (from the per-run blocks) in each file, and Welch's
   z = (mean_fresh - mean_shipped) / sqrt(s_f^2/n_f + s_s^2/n_s); |z| > Z_FLAG is flagged.
4. Fresh and shipped are merged (exactly: :func:`granchaos.ensemble_file.merge_files`) and both
   the fresh runs alone and the merged ensemble are analysed (Section III); summary.json /
   summary.md and the printed table show both next to the paper, with how many runs came from
   where.

Windows of the check [s] (scaled with the record lengths; at the paper's 25 s onset and 15 s decay
records with the stop at 5 s they are): onset 0-2.5, 2.5-5, 5-10, 10-15, 15-20, 20-25; decay 0-5,
5-6, 6-7, 7-9, 9-12, 12-15.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import GranchaosError
from .text_format import value_err

Z_FLAG = 3.0
"""|Welch z| above which a window of the fresh-vs-shipped check is flagged."""

ONSET_EDGES = (0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0)
"""Onset window edges as fractions of the onset record (x 25 s: 0, 2.5, 5, 10, 15, 20, 25 s)."""

DECAY_EDGES_AFTER_STOP = (0.0, 0.1, 0.2, 0.4, 0.7, 1.0)
"""Decay window edges after the stop, as fractions of (record end - stop) (x 10 s: 5, 6, 7, 9, 12,
15 s); the first decay window is the rotating part, 0 to the stop."""


def check_windows(onset_s: float, decay_s: float, stop_s: float) -> dict[str, list[tuple[float, float]]]:
    """The windows [s] of the fresh-vs-shipped check for records of these lengths [s]."""
    on = [onset_s * e for e in ONSET_EDGES]
    off = [0.0] + [stop_s + (decay_s - stop_s) * e for e in DECAY_EDGES_AFTER_STOP]
    return {"onset": list(zip(on[:-1], on[1:])), "decay": list(zip(off[:-1], off[1:]))}


def run_window_means(block_t, blocks, window) -> np.ndarray:
    """Each run's mean of its finite block values with centres in [t0, t1) (NaN if none)."""
    inside = (block_t >= window[0]) & (block_t < window[1])
    b = np.asarray(blocks, float)[:, inside]
    finite = np.isfinite(b)
    n = finite.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(finite, b, 0.0).sum(axis=1) / n, np.nan)


_run_window_means = run_window_means


def welch_z(a: np.ndarray, b: np.ndarray) -> dict:
    """Means, standard errors and Welch's z of two samples (NaN entries dropped); z is None with
    fewer than 2 values in either or zero combined error."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    out = {"fresh_mean": float(a.mean()) if a.size else None, "fresh_runs": int(a.size),
           "shipped_mean": float(b.mean()) if b.size else None, "shipped_runs": int(b.size),
           "z": None}
    if a.size >= 2 and b.size >= 2:
        se = math.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
        if se > 0:
            out["z"] = float((a.mean() - b.mean()) / se)
    out["flagged"] = out["z"] is not None and abs(out["z"]) > Z_FLAG
    out["reason"] = (None if out["z"] is not None else
                     "no block centre in the window" if not (a.size or b.size) else
                     "fewer than 2 runs or no spread in one of the files")
    return out


def compare_windows(fresh_path, shipped_path) -> list[dict]:
    """Fresh vs shipped, window by window: one row per (record, window, quantity) with
    record, window_s [t0, t1), quantity ("lambda" [1/s] or "V" [m/s]), unit, fresh_mean,
    shipped_mean, fresh_runs, shipped_runs, z (Welch), flagged (|z| > Z_FLAG)."""
    from .ensemble_file import read_ensemble

    fresh, shipped = read_ensemble(fresh_path), read_ensemble(shipped_path)
    cfg = json.loads(shipped.config)["protocol"]
    windows = check_windows(cfg["onset_duration"], cfg["decay_total"], cfg["decay_rotating"])
    rows = []
    for name, wins in windows.items():
        if name not in fresh.records or name not in shipped.records:
            continue
        rf, rs = fresh.records[name], shipped.records[name]
        for window in wins:
            for q, unit, attr in (("lambda", "1/s", "block_lambda"), ("V", "m/s", "block_V")):
                row = {"record": name, "window_s": [float(window[0]), float(window[1])],
                       "quantity": q, "unit": unit}
                row.update(welch_z(_run_window_means(rf.block_t, getattr(rf, attr), window),
                                   _run_window_means(rs.block_t, getattr(rs, attr), window)))
                rows.append(row)
    return rows


@dataclass
class Plan:
    """What reproduce will do: the shipped file (or None and why), the fresh runs' first index,
    and the bin width [s] of the fresh file (that of the shipped file, else the default)."""

    shipped: Path | None
    note: str | None
    first: int
    bin_s: float | None
    shipped_runs: int = 0


DEFAULT_BIN_S = 0.01
"""Bin width [s] of the fresh runs when there is no shipped ensemble to match."""


def plan(config, seed: int, fresh_only: bool, bin_s: float | None = None) -> Plan:
    """Decide whether to build on the shipped ensemble: only if it exists and is the same
    ensemble (pair kind, the same canonical config and seed); otherwise fresh runs only, with
    the reason in one line."""
    from .ensemble_file import canonical_config, read_stored
    from .reference_data import DEFAULT_REFERENCE, reference_dir, reference_ensemble

    default_bin = DEFAULT_BIN_S if bin_s is None else bin_s
    if fresh_only:
        return Plan(None, "--fresh-only: the shipped reference ensemble is not used", 0, default_bin)
    path = reference_ensemble()
    if path is None:
        return Plan(None, f"no shipped reference ensemble ({reference_dir() / DEFAULT_REFERENCE}): "
                          "fresh runs only", 0, default_bin)
    e = read_stored(path)
    why = None
    if e.kind != "pair":
        why = f"it holds a {e.kind} ensemble, not pair"
    elif canonical_config(e.attrs.get("config")) != config.to_json():
        why = "its config differs from this one (--config)"
    elif str(e.attrs.get("seed")) != str(seed):
        why = f"it was made with ensemble seed {e.attrs.get('seed')}, not {seed}"
    if why:
        return Plan(None, f"the shipped reference ensemble {path} is not used: {why}; fresh runs only",
                    0, default_bin)
    shipped_bin = float(e.attrs["bin_width"]) if e.steps_per_bin is not None else None
    if bin_s is not None and shipped_bin is not None and abs(bin_s - shipped_bin) > 1e-9 * bin_s:
        raise GranchaosError(f"--bin {bin_s:g} s differs from the shipped ensemble's bins of "
                             f"{shipped_bin:g} s ({path}); leave --bin out or pass --fresh-only")
    done = list(e.runs_done) + list(e.failed)
    return Plan(path, None, max(done) + 1 if done else 0, shipped_bin, len(e.runs_done))


def reproduce(config, *, runs: int, seed: int, out_dir, analysis: dict, fresh_only: bool = False,
              bin_s: float | None = None, resume: bool = False, scheduler=None, n_workers=None,
              progress: bool = True, command: str = "", echo=print) -> dict:
    """The whole workflow (see the module docstring).  Writes out_dir/fresh.h5 (the fresh runs),
    out_dir/ensemble.h5 (the merged ensemble, or the fresh runs alone), the analyses
    (out_dir/summary.{json,md} of the ensemble analysed, out_dir/fresh/ of the fresh runs when
    they were merged) and returns the summary dict with its "reproduce" section.  Returns None
    if the ensemble was interrupted (resumable with resume=True)."""
    from .ensemble import run_ensemble
    from .ensemble_file import merge_files
    from .formats.run_file import provenance
    from .report import analyze_ensemble

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise GranchaosError(f"--out {out_dir} is a file; reproduce writes a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    p = plan(config, seed, fresh_only, bin_s)
    if p.note:
        echo(p.note)
    else:
        echo(f"building on the shipped reference ensemble {p.shipped} ({p.shipped_runs} runs): "
             f"fresh runs {p.first}..{p.first + runs - 1}")
    fresh_file = out_dir / "fresh.h5"
    prog = run_ensemble("pair", config, seed, runs, fresh_file, resume=resume, scheduler=scheduler,
                        n_workers=n_workers, progress=progress, first=p.first, bin_s=p.bin_s,
                        command=command)
    echo(prog.line())
    if prog.interrupted:
        return None
    ens_file = out_dir / "ensemble.h5"
    check = []
    if p.shipped is not None:
        check = compare_windows(fresh_file, p.shipped)
        if ens_file.exists():
            ens_file.unlink()  # a merge of an earlier reproduce in this directory: made again
        merge_files([p.shipped, fresh_file], ens_file, prov=provenance(), command=command)
        fresh_summary = analyze_ensemble(fresh_file, out_dir / "fresh", **analysis)
    else:
        if ens_file.exists():
            ens_file.unlink()
        import shutil

        shutil.copyfile(fresh_file, ens_file)
        fresh_summary = None
    summary = analyze_ensemble(ens_file, out_dir, **analysis)
    summary["reproduce"] = {
        "shipped_file": None if p.shipped is None else str(p.shipped), "note": p.note,
        "runs": {"shipped": p.shipped_runs, "fresh": prog.runs_done,
                 "merged": p.shipped_runs + prog.runs_done if p.shipped else prog.runs_done},
        "fresh_first_index": p.first, "bin_s": p.bin_s, "z_flag": Z_FLAG,
        "window_check": check, "flagged": sum(1 for r in check if r["flagged"]),
        "fresh_only": None if fresh_summary is None else {
            "comparison": fresh_summary["comparison"], "summary": str(out_dir / "fresh" / "summary.json")},
    }
    from .report import _jsonable, _markdown

    (out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n")
    (out_dir / "summary.md").write_text(_markdown(summary) + "\n" + reproduce_markdown(summary))
    return summary


def results_table(summary: dict) -> list[tuple[str, str, str, str]]:
    """(quantity [unit], fresh runs, merged ensemble, paper) rows of the comparison."""
    rep = summary.get("reproduce") or {}
    fresh = {r["quantity"]: r for r in ((rep.get("fresh_only") or {}).get("comparison") or [])}
    rows = []
    for r in summary.get("comparison", []):
        f = fresh.get(r["quantity"])
        rows.append((f"{r['quantity']} [{r['unit']}]",
                     value_err(f["ours"], f["ours_err"]) if f else "—" if rep.get("fresh_only") is None else "n/a",
                     value_err(r["ours"], r["ours_err"]), value_err(r["paper"], r["paper_err"] or None)))
    return rows


def reproduce_markdown(summary: dict) -> str:
    """summary.md of `granchaos reproduce`: the results table (fresh, merged, paper) from its summary dict."""
    rep = summary["reproduce"]
    n = rep["runs"]
    merged = rep["shipped_file"] is not None
    lines = ["## Fresh runs and the shipped reference ensemble", ""]
    if merged:
        lines += [f"- {n['shipped']} shipped runs ({rep['shipped_file']}) + {n['fresh']} fresh runs "
                  f"(indices from {rep['fresh_first_index']}) = {n['merged']} runs merged and analysed above",
                  "", "| quantity | fresh runs | merged | paper |", "|---|---|---|---|"]
        lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in results_table(summary)]
        lines += ["", f"Window check, fresh vs shipped (Welch's z; |z| > {rep['z_flag']:g} flagged: "
                      f"{rep['flagged']} of {len(rep['window_check'])}):", "",
                  "| record | window [s] | quantity | fresh | shipped | z |", "|---|---|---|---|---|---|"]
        for r in rep["window_check"]:
            z = "—" if r["z"] is None else f"{r['z']:+.2f}" + (" **flagged**" if r["flagged"] else "")
            lines.append(f"| {r['record']} | {r['window_s'][0]:g}–{r['window_s'][1]:g} | {r['quantity']} "
                         f"[{r['unit']}] | {value_err(r['fresh_mean'])} ({r['fresh_runs']}) | "
                         f"{value_err(r['shipped_mean'])} ({r['shipped_runs']}) | {z} |")
    else:
        lines += [f"- {rep['note']}", f"- {n['fresh']} fresh runs analysed above"]
    return "\n".join(lines) + "\n"
