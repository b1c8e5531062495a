"""The readings tried against the gap to the paper (issue 26; docs/reproduction.md, "What was
tried").

Every reading of the paper that the reproduction study has measured — a variant ensemble (a
config change, paired run by run with the reference when it leaves the trajectories unchanged,
else an independent ensemble on the same seeds) or a finite-perturbation estimate of λ on the
reference's own runs — is put on one scale: the change of λ̄ over a record's fit window
(onset 10–20 s, decay 7–9 s) that it brings, beside the uniform shift of λ̄ that would put our
sign change on the paper's (:func:`granchaos.study.offsets_section`).  With a slope of λ̄ of
about +0.05 s⁻² at onset, no reading can move the root by 7 s without raising λ̄ by about the
shift, so this scale answers "could this reading close the gap" with an error, even where the
reading's own root is not resolved.

Pure computation on arrays and summary dicts; λ in 1/s, times in s.
"""
from __future__ import annotations

import math

from .reproduce import run_window_means

GAP_SIGMAS = 2.0
"""A reading 'reaches' the reconciling shift when its Δλ̄ is within this many combined errors
of it, and 'moves' λ̄ when it is this many errors away from zero."""


def fit_window_difference(base, other, window, paired: bool) -> dict:
    """The difference other − base of λ̄ over window [t0, t1) [s] of two ensemble records
    (`ensemble_file` Record: block_t, block_lambda (runs, blocks) [1/s], block_run_index).
    Paired (the same runs, the same trajectories): mean over the common runs of each run's
    window-mean difference, with its standard error.  Not paired: difference of the two means
    over runs, standard errors in quadrature.  Returns {value, err, runs, paired} (None values
    with fewer than 2 runs)."""
    from .study_blocks import _aligned, mean_se

    if paired:
        _, a, b = _aligned(base.block_run_index, base.block_lambda, other.block_run_index,
                           other.block_lambda)
        d = mean_se(run_window_means(base.block_t, b, window)
                    - run_window_means(base.block_t, a, window))
        return {"value": d["value"] if d["err"] is not None else None, "err": d["err"],
                "runs": d["n"], "paired": True}
    a = mean_se(run_window_means(base.block_t, base.block_lambda, window))
    b = mean_se(run_window_means(other.block_t, other.block_lambda, window))
    if a["err"] is None or b["err"] is None:
        return {"value": None, "err": None, "runs": b["n"], "paired": False}
    return {"value": b["value"] - a["value"], "err": math.hypot(a["err"], b["err"]),
            "runs": b["n"], "paired": False}


def compare_with_shift(diff: dict | None, shift: dict | None) -> dict:
    """Whether a reading's Δλ̄ ({value, err}) moves λ̄ (|Δ| ≥ GAP_SIGMAS errors from zero) and
    how many combined errors it stays below the reconciling shift ({value, err}): returns
    {z_zero, z_shift, moves, reaches} (None where an input is missing)."""
    out = {"z_zero": None, "z_shift": None, "moves": None, "reaches": None}
    if not diff or diff.get("value") is None or not diff.get("err"):
        return out
    out["z_zero"] = diff["value"] / diff["err"]
    out["moves"] = abs(out["z_zero"]) >= GAP_SIGMAS
    if shift and shift.get("value") is not None and shift.get("err") is not None:
        out["z_shift"] = (shift["value"] - diff["value"]) / math.hypot(diff["err"], shift["err"])
        out["reaches"] = abs(out["z_shift"]) < GAP_SIGMAS
    return out


def finite_readings(finite: dict) -> list[dict]:
    """The fit-window rows of a finite-perturbation summary
    (:func:`granchaos.finite_study.finite_summary`): per interval n and ε, per record, the
    paired difference λ_ε − λ_tangent (all mobile disks) over the record's fit window and the
    difference of the sign changes.  Returns [{epsilon, every, runs, onset: {...}, decay: {...}}]."""
    rows: dict[tuple[int, float], dict] = {}
    for record, rec in finite.get("records", {}).items():
        for n, by_eps in rec["every"].items():
            for d in by_eps["tangent"]:
                key = (int(n), float(d["epsilon"]))
                row = rows.setdefault(key, {"epsilon": key[1], "every": key[0],
                                            "runs": finite["runs"]})
                fit = d["windows"][-1]  # finite_summary's windows end with the fit window
                row[record] = {"value": fit["difference"], "err": fit["err"],
                               "runs": fit["runs"], "paired": True,
                               "root_difference": d["sign_change"]}
    return [rows[k] for k in sorted(rows)]


def readings_section(summary: dict, finite: dict | None) -> dict:
    """The readings table of the study: one row per variant of summary["variants"] (their
    "fit_window_lambda" per record) and per (n, ε) of the finite summary, each record's
    Δλ̄ compared with the reconciling shift of summary["offsets"]; and the overall answer:
    the readings that move λ̄, those that reach the shift, and the remaining gap of each root
    to the paper's (from summary["table"])."""
    offsets = summary.get("offsets") or {}
    shifts = {r: (offsets.get(r) or {}).get("lambda_shift_per_s") for r in ("onset", "decay")}
    rows = []
    for v in summary.get("variants", []):
        rows.append({"reading": f"variant {v['name']}", "change": v["change"],
                     "how": "paired" if v.get("paired") else "independent ensemble",
                     "runs": v["runs"], **_records(v.get("fit_window_lambda") or {}, shifts)})
    for f in (finite_readings(finite) if finite else []):
        rows.append({"reading": f"finite ε = {f['epsilon']:.0e}, n = {f['every']}",
                     "change": "λ_ε of two trajectories (Benettin)",
                     "how": "paired, λ_ε − λ_all", "runs": f["runs"],
                     **_records({r: f.get(r) for r in ("onset", "decay")}, shifts)})
    gap = {r["key"]: {"ours": r["ours"], "err": r["ours_err"], "paper": r["paper"],
                      "paper_err": r["paper_err"], "z": r["z"], "verdict": r["verdict"]}
           for r in summary.get("table", []) if r["key"] in ("onset_sign_change", "decay_sign_change")}
    answer = {rec: {"moves": [r["reading"] for r in rows if (r[rec] or {}).get("moves")],
                    "reaches": [r["reading"] for r in rows if (r[rec] or {}).get("reaches")],
                    "measured": sum(1 for r in rows if (r[rec] or {}).get("z_zero") is not None),
                    "shift": shifts[rec]}
              for rec in ("onset", "decay")}
    return {"rows": rows, "answer": answer, "gap": gap, "gap_sigmas": GAP_SIGMAS,
            "finite_runs": finite["runs"] if finite else None}


def _records(by_record: dict, shifts: dict) -> dict:
    """{onset: {...}, decay: {...}}: each record's Δλ̄ with :func:`compare_with_shift`."""
    out = {}
    for rec in ("onset", "decay"):
        d = by_record.get(rec)
        out[rec] = None if not d or d.get("value") is None else {**d, **compare_with_shift(d, shifts[rec])}
    return out
