"""Finite-perturbation (Benettin) growth rates beside the tangent lambda on pair runs (onset and
decay records) of the Table 1 drum (issue 26 item 3; docs/finite-perturbations.md).

Compute (background, one core, in files of 5 runs; each file holds every finished run and
resumes):

    bash scripts/finite.sh compute 0 30

Run i is run i of the shipped pair ensemble of seed 0 (granchaos.ensemble.run_seed(0, i)): its
reference trajectory and tangent lambda are bitwise the records of that run.  Then

    python studies/finite-perturbations/run.py data/finite-perturbations/pair-seed0-runs*.h5

prints the tables of docs/finite-perturbations.md (granchaos.finite_study computes them).
"""
from __future__ import annotations

import argparse
import json

from granchaos.finite_study import epsilon_law, finite_summary
from granchaos.text_format import value_err

EPSILONS = [10.0 ** -k for k in range(10, 2, -1)]
EVERY = [10, 100]


def _cell(d: dict) -> str:
    return "—" if d["difference"] is None else value_err(d["difference"], d["err"], 2)


def _root(sc: dict) -> str:
    if sc["value"] is None:
        return "—"
    mark = "" if sc["in_fit_window"] else " (outside)"
    return f"{sc['roots_s'][1]:.2f}{mark}; {value_err(sc['value'], sc['err'], 2)}"


def law_markdown(law: dict) -> str:
    """The table of :func:`granchaos.finite_study.epsilon_law`: per record and n, the
    eps-averaged offset of lambda_eps - lambda_tangent over the fit window and its change per
    decade of eps."""
    L = ["**The ε-law over the fit window** (each run's Δ(ε) = λ_ε − λ_tangent, all mobile "
         "disks, fitted by a + b (log10 ε − mean); means over runs ± standard errors):", "",
         "| record | fit window [s] | n | runs | offset a [1/s] | per decade b [1/s] |",
         "|---|---|---|---|---|---|"]
    for name, by_n in law.items():
        for n, d in sorted(by_n.items(), key=lambda kv: int(kv[0])):
            w = d["fit_window_s"]
            L.append(f"| {name} | {w[0]:g}–{w[1]:g} | {n} | {d['runs']} | "
                     f"{value_err(d['offset']['value'], d['offset']['err'], 2)} | "
                     f"{value_err(d['per_decade']['value'], d['per_decade']['err'], 2)} |")
    return "\n".join(L + [""])


def markdown(s: dict) -> str:
    """The docs tables from :func:`granchaos.finite_study.finite_summary`."""
    eps = s["epsilons"]
    head = " | ".join(f"ε = {e:.0e}" for e in eps)
    L = [f"N = {s['runs']} runs (indices {s['run_indices'][0]}–{s['run_indices'][-1]}), "
         f"bins of {s['bin_s']:g} s; differences are means over runs ± standard errors [1/s].", ""]
    for name, rec in s["records"].items():
        paper = rec["paper_root_s"]
        for n, rows in sorted(rec["every"].items(), key=lambda kv: int(kv[0])):
            L += [f"**{name} record, n = {n} steps**: λ_ε − λ_tangent over all mobile disks "
                  "(`lam_eps` − `lam_tangent_all`), beside the tangent's window means", "",
                  f"| window [s] | tangent, all disks | tangent, record λ | {head} |",
                  "|---|---|---|" + "---|" * len(eps)]
            for w, win in enumerate(rec["windows_s"]):
                L.append(f"| {win[0]:g}–{win[1]:g} | {rows['tangent_means'][w]:.4g} | "
                         f"{rows['record_means'][w]:.4g} | "
                         + " | ".join(_cell(d["windows"][w]) for d in rows["tangent"]) + " |")
            sc0 = rows["tangent"][0]["sign_change"]
            tangent_root = "—" if sc0["roots_s"] is None else f"{sc0['roots_s'][0]:.2f} s"
            L += ["", f"Sign change over the fit window {rec['fit_window_s'][0]:g}–"
                  f"{rec['fit_window_s'][1]:g} s: tangent (all disks) {tangent_root}"
                  + ("" if paper is None else f"; the paper {paper[0]:g} ± {paper[1]:g} s")
                  + ". Root of λ_ε; paired difference from the tangent's [s]:", "",
                  f"| | {head} |", "|---|" + "---|" * len(eps),
                  "| all disks | " + " | ".join(_root(d["sign_change"]) for d in rows["tangent"])
                  + " |",
                  "| non-rattlers vs record λ | "
                  + " | ".join(_root(d["sign_change"]) for d in rows["nr"]) + " |", ""]
    return "\n".join(L)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs_files", nargs="+",
                    help="granchaos-finite-runs/1 files of one study (granchaos finite --into), "
                         "read together")
    ap.add_argument("--json", action="store_true", help="the summary as JSON instead of tables")
    a = ap.parse_args()
    s = finite_summary(a.runs_files)
    law = epsilon_law(a.runs_files)
    print(json.dumps({"summary": s, "epsilon_law": law}, indent=1) if a.json
          else markdown(s) + "\n" + law_markdown(law))
