"""The page of `granchaos study reproduction` (docs/reproduction.md): markdown from the study's
summary dict (:func:`granchaos.study.run_study`), every number taken from it, none computed here.

:func:`reproduction_study` is the whole command: the study (numbers and figures, study.json),
then this page.  :func:`study_markdown` writes the page of a stored summary (study.json) again.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

from .study import GROWTH_RATE_OF, LAG_SIGMAS, RESOLVED_FRACTION, fmt, run_study


def reproduction_study(reference, out_dir, *, markdown=None, **options) -> dict:
    """:func:`granchaos.study.run_study` (figures and study.json into out_dir), then its page
    into `markdown` (default out_dir + '.md'); returns the summary."""
    summary = run_study(reference, out_dir, markdown=markdown, **options)
    write_study_page(summary)
    return summary


def write_study_page(summary: dict) -> Path:
    """Write the study's page to ``summary["markdown"]``; returns its path."""
    md_path = Path(summary["markdown"])
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(study_markdown(summary, md_path))
    return md_path


def offsets_markdown(s: dict) -> list[str]:
    """The section of the reconciling offsets (:func:`offsets_section`)."""
    offs = s.get("offsets") or {}
    L = ["## The offsets that would reconcile the sign changes", "",
         "For each of the paper's sign changes: the root of the line fitted to the run-averaged "
         "0.1 s blocks over the fit window (unweighted, as in the convergence table), the uniform "
         "shift of λ̄ that would move that root onto the paper's, the shift in time that would, "
         "and the slope of λ̄ there; bootstrap errors over runs (granchaos.offsets). The last "
         "columns are the sign changes inside the fit window of the paper's other estimators: "
         "Eq. (2)'s moving average of the run-averaged λ (0.01 s bins) and the low-pass filter.", "",
         "| record | paper [s] | our root [s] | uniform shift of λ̄ [1/s] | time shift [s] | slope [1/s²] "
         "| runs | λ̄ 0.5 s crosses at [s] | λ̄ 0.1 s crosses at [s] | low-pass crosses at [s] |",
         "|---|---|---|---|---|---|---|---|---|---|"]

    def times(x):
        if not x:
            return "none"
        if len(x) <= 3:
            return ", ".join(fmt(v, digits=4) for v in x)
        return f"{len(x)} crossings, {fmt(x[0], digits=4)} … {fmt(x[-1], digits=4)}"

    for name in ("onset", "decay"):
        o = offs.get(name)
        if not o:
            continue
        if "reason" in o:
            L.append(f"| {name} | — | — | — | — | — | — | — | — | {o['reason']} |")
            continue
        c = o["crossings_s"]
        keys = [k for k in c if k.startswith("moving_average_")]
        L.append(f"| {name} | {fmt(*o['paper_s'])} | {fmt(o['root_s']['value'], o['root_s']['err'])} "
                 f"| {fmt(o['lambda_shift_per_s']['value'], o['lambda_shift_per_s']['err'], 3)} "
                 f"| {fmt(o['time_shift_s']['value'], o['time_shift_s']['err'])} "
                 f"| {fmt(o['slope_per_s2']['value'], o['slope_per_s2']['err'], 3)} | {o['runs']} "
                 f"| {times(c.get(keys[0]) if keys else None)} | {times(c.get(keys[1]) if len(keys) > 1 else None)} "
                 f"| {times(c.get('lowpass'))} |")
    on, de = offs.get("onset") or {}, offs.get("decay") or {}
    if "lambda_shift_per_s" in on and "lambda_shift_per_s" in de:
        a, b = on["lambda_shift_per_s"], de["lambda_shift_per_s"]
        ta, tb = on["time_shift_s"]["value"], de["time_shift_s"]["value"]
        if a["err"] is not None and b["err"] is not None:
            d, e = b["value"] - a["value"], math.hypot(a["err"], b["err"])
            L += ["", f"The uniform shifts of the two records differ by {fmt(d, e, 3)} 1/s "
                  f"(decay − onset, errors in quadrature: {abs(d) / e:.2g} σ); the time shifts "
                  f"have {'the same sign' if ta * tb > 0 else 'opposite signs'} "
                  f"({fmt(ta, digits=3)} s and {fmt(tb, digits=3)} s)."]
    L += ["", "A uniform shift of λ̄ is what a different metric, exclusion or tangent dynamics "
          "would add if it raised λ̄ by the same amount at all times of the window; a time shift "
          "is what a different time origin of the record (protocol) would give. Errors of the "
          "paper's roots are not included in the shifts' errors.", ""]
    return L


def _full_n_agreement(s: dict) -> str:
    """How the block estimates at the full N compare with the table's (in units of the error)."""
    out = []
    table = {r["key"]: r for r in s["table"]}
    for name, key, label in (("onset", "onset_sign_change", "onset sign change"),
                             ("decay", "decay_sign_change", "decay sign change")):
        pts = s["convergence"].get(name) or []
        r = table.get(key)
        if not pts or r is None or r["ours"] is None or not r["ours_err"]:
            continue
        b = pts[-1]["sign_change"]["value"]
        if b is None:
            continue
        out.append(f"{label} {fmt(b)} s vs {fmt(r['ours'])} s ({abs(b - r['ours']) / r['ours_err']:.2g} σ)")
    return ("At the full N: " + "; ".join(out) + ".") if out else ""


def _shown_path(path) -> str:
    """`path` relative to the working directory when it lies below it (the shipped file seen from
    a checkout), else as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _rel(path, md_path: Path) -> str:
    return os.path.relpath(Path(path), md_path.parent)


def _header_lines(s: dict) -> list[str]:
    """Title, provenance and (when the reference is not the shipped one) the preliminary note."""
    ref, n = s["reference"], s["reference"]["runs"]
    L = [f"# Does granchaos reproduce Maghsoodi & Luijten (2016)? (N = {n} runs)", "",
         f"Generated by `{s['command'] or 'granchaos study reproduction'}` (granchaos "
         f"{s['package_version']}, {s['created']}) from `{_shown_path(ref['path'])}`: the {ref['kind']} ensemble of "
         f"ensemble seed {ref['seed']}, **{n} runs** (written by commit {ref['git_commit']}). "
         "Every number below is written by that command from the data; regenerate it rather than "
         f"edit it. Runs: {s['reference']['run_ranges']}.", ""]
    if not s["reference"]["shipped"]:
        L += [f"**Preliminary:** this reference is not the shipped ensemble "
              f"(`granchaos.reference_ensemble()`); regenerate with it when it holds more runs.", ""]
    return L


def _numbers_lines(s: dict) -> list[str]:
    """The paper's numbers: the table, its notes and the verdicts."""
    L = []
    L += [
         "## The paper's numbers", "",
         f"| quantity | paper (70,000 runs) | granchaos (N runs) | (ours − paper)/σ | verdict |",
         "|---|---|---|---|---|"]
    for r in s["table"]:
        unit = "" if r["unit"] in ("1", "") else f" {r['unit']}"
        paper = "monotonic" if r["paper"] is None else fmt(r["paper"], r["paper_err"]) + unit
        z = "—" if r["z"] is None else f"{r['z']:.2g}"
        ours_unit = unit if r["ours"] is not None else ""
        ours_unit += "" if r.get("in_fit_window", True) else " †"
        L.append(f"| {r['quantity']} | {paper} | {fmt(r['ours'], r['ours_err'])}{ours_unit} (N = {r['runs']}) "
                 f"| {z} | {r['verdict']} |")
    L += ["", f"σ = hypot(ours, paper). Errors are bootstraps over runs ({s['params']['n_boot']} replicates; "
          "half-width of the central 68 % interval). 'Not resolved at this N': the fit or the bootstrap "
          f"failed, our error exceeds {RESOLVED_FRACTION:g} of the paper's value, or (†) the fitted line's "
          f"root lies outside its fit window by more than {LAG_SIGMAS:g} of its errors. Fit windows: onset λ "
          f"{s['params']['onset_fit'][0]:g}–{s['params']['onset_fit'][1]:g} s, decay λ "
          f"{s['params']['decay_fit'][0]:g}–{s['params']['decay_fit'][1]:g} s, V "
          f"{s['params']['onset_V_fit'][0]:g}–{s['params']['onset_V_fit'][1]:g} s. Spearman ρ uses the "
          "per-run 0.1 s blocks (Eq. (2) width 0.5 s) from the avalanche onset (onset) or the drum stop "
          "(decay) to the record end.", "", "## Verdicts", ""]
    L += [v + "\n" for v in s["verdicts"]]
    return L


def _figure_lines(s: dict, md_path: Path) -> list[str]:
    """Figs. 3-5 and the V-bar bins at the start of the onset record."""
    L = []
    L += ["## Figures 3–5 (full ensemble)", ""]
    for key, caption in (("fig3", "Fig. 3, onset"), ("fig4", "Fig. 4, decay"), ("fig5", "Fig. 5")):
        paths = s["figures"].get(key)
        if paths:
            L.append(f"![{caption}]({_rel(paths[0], md_path)})")
    vb = s["speed_bins"]
    L += ["", f"## V̄(t) at the start of the onset record ({vb['bin_s']:g} s bins)", "",
          f"![V bins]({_rel(s['figures']['speed_bins'][0], md_path)})", "",
          "Mean over runs of each run's average of its 0.1 s blocks in the bin, ± standard error over runs; "
          "the line is the parabola fitted to the 0.01 s bins, dashed lines the onsets.", "",
          "| t [s] | V̄ [m/s] |" + "".join(f" variant {v['name']} [m/s] |" for v in s["variants"] if v["speed_bins"]),
          "|---|---|" + "---|" * sum(1 for v in s["variants"] if v["speed_bins"])]
    for i, (t, v, e) in enumerate(zip(vb["t"], vb["V"], vb["err"])):
        extra = ""
        for var in s["variants"]:
            b = var["speed_bins"]
            if b:
                extra += (f" {fmt(b['V'][i], b['err'][i], digits=4)} |" if i < len(b["V"]) and
                          abs(b["t"][i] - t) < 1e-9 else " — |")
        L.append(f"| {fmt(t, digits=3)} | {fmt(v, e, digits=4)} |{extra}")
    return L


def _convergence_lines(s: dict, md_path: Path) -> list[str]:
    """Convergence of every estimate with the number of runs."""
    L = []
    conv = s["convergence"]
    L += ["", "## Convergence with the number of runs", "",
          f"![convergence]({_rel(s['figures']['convergence'][0], md_path)})", "",
          "Subsets of the same ensemble (the N lowest run indices), estimated from the per-run 0.1 s "
          "blocks (unweighted fits of the run-averaged blocks, bootstrap errors); the table above fits "
          "the 0.01 s bins of all runs (weighted). " + _full_n_agreement(s), "",
          "| N | avalanche onset [s] | onset sign change [s] | decay sign change [s] | decay lag [s] | ρ onset | ρ decay |",
          "|---|---|---|---|---|---|---|"]
    dec = {x["N"]: x for x in conv.get("decay", [])}
    for x in conv.get("onset", []):
        d = dec.get(x["N"], {})
        cells = [fmt(x["V_minimum"]["value"], x["V_minimum"]["err"]),
                 fmt(x["sign_change"]["value"], x["sign_change"]["err"]),
                 fmt(d.get("sign_change", {}).get("value"), d.get("sign_change", {}).get("err")),
                 fmt(d.get("lag", {}).get("value"), d.get("lag", {}).get("err")),
                 fmt(x["spearman"]["rho"], x["spearman"]["err"], 3),
                 fmt(d.get("spearman", {}).get("rho"), d.get("spearman", {}).get("err"), 3)]
        L.append(f"| {x['N']} | " + " | ".join(cells) + " |")
    return L


def _cost_lines(s: dict) -> list[str]:
    """Core-hours per 100 pairs from the reference file's sessions."""
    L = []
    c = s["cost"]
    L += ["", "## Cost", ""]
    if c["core_hours_per_100_runs"] is not None:
        L.append(f"**{fmt(c['core_hours_per_100_runs'], digits=3)} core-hours per 100 pairs** "
                 f"({fmt(c['core_s_per_run'], digits=3)} s of one core per pair run), from the reference file's "
                 f"`sessions` attribute (the workers that computed it): {fmt(c['compute_s'], digits=5)} s of compute time over "
                 f"{c['runs']} runs in {c['sessions']} sessions ({'; '.join(c['engines']) or 'engine not recorded'}).")
        last = c.get("latest")
        if last and c["sessions"] > 1:
            commit = (last["git_commit"] or "commit not recorded")[:10]
            L.append("")
            L.append(f"The latest of those sessions alone ({last['started'][:10]}, commit {commit}, "
                     f"{last['runs']} runs): {fmt(last['core_s_per_run'], digits=3)} s of one core per "
                     f"pair run, **{fmt(last['core_hours_per_100_runs'], digits=3)} core-hours per 100 "
                     "pairs** — the sessions ran on a shared machine with different code versions "
                     "(the same runs bit for bit), so the average mixes both.")
    else:
        L.append(f"Not available: {c['source']}.")
    return L


def _variant_lines(s: dict) -> list[str]:
    """The unstated choices' ensembles: the onset sign change against the default."""
    L = []
    L += ["", "## Sensitivity of the onset sign change to the unstated choices", ""]
    if s["variants"]:
        L += ["| variant | change | runs | onset sign change [s] | avalanche onset [s] | − default [s] | z | core-h / 100 runs |",
              "|---|---|---|---|---|---|---|---|"]
        for v in s["variants"]:
            sc, av, d = v["onset_sign_change"] or {}, v["avalanche_onset"] or {}, v["difference_from_reference"] or {}
            z = "—" if d.get("z") is None else f"{d['z']:.2g}"
            dagger = "" if sc.get("in_fit_window", True) or sc.get("value") is None else " †"
            if not d.get("comparable", True):
                z += " †"
            L.append(f"| {v['name']} | {v['change']} | {v['runs']} | {fmt(sc.get('value'), sc.get('err'))}{dagger} | "
                     f"{fmt(av.get('value'), av.get('err'))} | {fmt(d.get('value'), d.get('err'))} | {z} | "
                     f"{fmt(v['cost']['core_hours_per_100_runs'], digits=3)} |")
        L += ["", "'− default': the variant's estimate minus the reference's, errors in quadrature (independent "
              "ensembles). Trajectory-changing variants need ≥ 100 onset runs "
              "(studies/reproduction/README.md). † the fitted line's root lies outside the "
              f"{s['params']['onset_fit'][0]:g}–{s['params']['onset_fit'][1]:g} s fit window by more than "
              f"{LAG_SIGMAS:g} of its errors (an extrapolation, not a sign change of λ̄ in the window): "
              "its difference from the default is not a shift of the sign change.", ""]
    else:
        L += ["No variant files were given (`--variant NAME=FILE`); see studies/reproduction/README.md.", ""]
    decay = [v for v in s["variants"] if v.get("decay_sign_change")]
    if decay:
        L += ["Decay sign change of the pair variants (their decay/ record):", "",
              "| variant | change | runs | decay sign change [s] | − default [s] | z |", "|---|---|---|---|---|---|"]
        for v in decay:
            sc, d = v["decay_sign_change"], v["decay_difference_from_reference"] or {}
            z = "—" if d.get("z") is None else f"{d['z']:.2g}"
            dagger = "" if sc.get("in_fit_window", True) or sc.get("value") is None else " †"
            if not d.get("comparable", True):
                z += " †"
            L.append(f"| {v['name']} | {v['change']} | {v['runs']} | {fmt(sc.get('value'), sc.get('err'))}{dagger} | "
                     f"{fmt(d.get('value'), d.get('err'))} | {z} |")
        L.append("")
    for v in s.get("pending_variants", []):
        L.append(f"- variant {v['name']} ({v['change']}, {v['kind']} ensemble, `{v['config']}`): "
                 "not yet computed (command in studies/reproduction/README.md).")
    if s.get("pending_variants"):
        L.append("")
    return L


def _paired_record_lines(head: str, record: str, pr: dict) -> list[str]:
    """One record's paired sign change and window table (study_blocks.paired_difference)."""
    sc = pr["sign_change"]
    outside = ""
    if sc.get("in_fit_window") is False:
        r0, r1 = sc["roots_s"]
        outside = (f" — but the roots of the two fitted lines, {fmt(r0)} s (default) and "
                   f"{fmt(r1)} s (variant) on these runs, are not both inside the "
                   f"{sc['fit_window_s'][0]:g}–{sc['fit_window_s'][1]:g} s fit window: λ̄ does "
                   "not cross zero there at this N, so read the window differences below")
    L = [f"{head}: paired difference of the {record} sign change "
         f"{fmt(sc['value'], sc['err'])} s" + (f" ({sc['reason']})" if sc.get("reason") else "")
         + outside + ".", "",
         "| window [s] | Δλ̄ [1/s] (variant − default) |", "|---|---|"]
    L += [f"| {w['window_s'][0]:g}–{w['window_s'][1]:g} | {fmt(w['difference'], w['err'])} |"
          for w in pr["windows"]]
    return L + [""]


def _paired_lines(s: dict) -> list[str]:
    """Paired variants and observables on the same trajectories."""
    L = []
    L += ["### Paired variants (same trajectories)", ""]
    paired = [(f"variant {v['name']} ({v['change']})", v["paired"]) for v in s["variants"] if v["paired"]]
    paired += [(f"{o['description']}, in the {o['file_label']} file", o)
               for o in s["observables"].values() if o["present"]]
    for label, pr in paired:
        L += _paired_record_lines(f"**{label}**, {pr['runs']} runs", "onset", pr)
        if pr.get("decay"):
            L += _paired_record_lines(f"**{label}, decay record**, {pr['decay']['runs']} runs",
                                      "decay", pr["decay"])
    for obs, o in s["observables"].items():
        if o["present"]:
            continue
        as_variant = [v["name"] for v in s["variants"] if v["paired"] and
                      f"lyapunov.growth_rate = '{GROWTH_RATE_OF.get(obs)}'" in v["change"]]
        if as_variant:
            L.append(f"- {o['description']}: measured as variant {', '.join(as_variant)} above "
                     f"(lyapunov.growth_rate = '{GROWTH_RATE_OF[obs]}').")
        else:
            L.append(f"- {o['description']}: not measured — {o['reason']}.")
    unpaired = [v["name"] for v in s["variants"] if not v["paired"]]
    if unpaired:
        L.append(f"- variants without paired runs (other seed or other trajectories): {', '.join(unpaired)}.")
    L += ["", "Paired errors: standard error over runs of each run's difference (windows) and the "
          "bootstrap over runs with the same draw for both series (sign change).", ""]
    return L


def readings_markdown(s: dict) -> list[str]:
    """The section "What was tried, and the gap that remains" (:mod:`granchaos.study_readings`):
    every reading on the scale of the fit-window change of λ̄, against the reconciling shift,
    and the answer it adds up to."""
    rd = s.get("readings")
    if not rd or not rd["rows"]:
        return []
    k = rd["gap_sigmas"]
    L = ["## What was tried, and the gap that remains", "",
         "Every reading measured here on one scale: the change of λ̄ over each record's fit window "
         "that it brings (variant − default, or λ_ε − tangent λ), beside the uniform shift of λ̄ "
         "that would put our sign change on the paper's (the offsets above). Paired readings are "
         "differences run by run on the same trajectories (standard error over runs); independent "
         "ensembles, differences of the means (errors in quadrature). z₀ = Δ/σ; z_shift = "
         f"(shift − Δ)/σ, errors combined; a reading moves λ̄ when |z₀| ≥ {k:g} and reaches the "
         f"shift when |z_shift| < {k:g}.", ""]
    sh = rd["answer"]
    head = ("| reading | change | how | runs | onset Δλ̄ [1/s] | z₀ | z_shift "
            "| decay Δλ̄ [1/s] | z₀ | z_shift |")
    L += [head, "|---|---|---|---|---|---|---|---|---|---|"]

    def cells(d):
        if not d:
            return "— | — | —"
        z0 = "—" if d["z_zero"] is None else f"{d['z_zero']:.2g}"
        zs = "—" if d["z_shift"] is None else f"{d['z_shift']:.2g}"
        return f"{fmt(d['value'], d['err'], 3)} | {z0} | {zs}"

    for r in rd["rows"]:
        L.append(f"| {r['reading']} | {r['change']} | {r['how']} | {r['runs']} | "
                 f"{cells(r['onset'])} | {cells(r['decay'])} |")
    L.append("")
    for rec in ("onset", "decay"):
        a = sh[rec]
        shift = a["shift"]
        g = rd["gap"].get(f"{rec}_sign_change")
        moved = ", ".join(a["moves"]) or "none"
        reached = ", ".join(a["reaches"]) or "none"
        text = (f"**{rec}**: {a['measured']} readings measured; the shift that would reconcile is "
                f"{fmt(shift['value'], shift['err'], 3) if shift else '—'} 1/s. Readings that move "
                f"λ̄ in the fit window (|z₀| ≥ {k:g}): {moved}. Readings not excluded from the "
                f"shift (|z_shift| < {k:g}, at their N): {reached}.")
        if g and g["ours"] is not None:
            text += (f" The gap that remains: our sign change {fmt(g['ours'], g['err'])} s against "
                     f"the paper's {fmt(g['paper'], g['paper_err'])} s ({g['z']:.2g} σ, "
                     f"{g['verdict']}).")
        L += [text, ""]
    if rd.get("finite_files"):
        L += [f"Finite perturbations: {rd['finite_runs']} runs of the reference, from "
              + ", ".join(f"`{f}`" for f in rd["finite_files"])
              + " (docs/finite-perturbations.md).", ""]
    return L


def study_markdown(s: dict, md_path: Path) -> str:
    """The markdown of `granchaos study reproduction` (docs/reproduction.md) from its study dict; figure links relative to md_path."""
    L = _header_lines(s) + _numbers_lines(s) + _figure_lines(s, md_path)
    L += _convergence_lines(s, md_path) + _cost_lines(s) + _variant_lines(s) + _paired_lines(s)
    L += offsets_markdown(s) + readings_markdown(s)
    return "\n".join(L) + "\n"
