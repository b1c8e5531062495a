"""The figures of `granchaos.report`: Figs. 2-5 of Maghsoodi & Luijten (2016) and each record's
localisation figure, drawn from an analysed ensemble file.

Owns which figure shows which record (`ROLE_FIGURES`, `FIG2_SNAPSHOTS`, `_record_figures`) and
`_draw_figures`, which turns the summary and the per-record plot data of `analyze_ensemble` into
PNG and PDF files through `granchaos.plots` (imported when drawing, so the numbers need no
Matplotlib).  Times in s; what cannot be drawn is a note, never an error.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .protocols import Protocol


FIG2_SNAPSHOTS = ("settled", "avalanche")
"""Snapshot subgroups drawn as Fig. 2 (a) and (b)."""


ROLE_FIGURES = {"onset": ("fig3", "avalanche onset"), "decay": ("fig4", "avalanche decay")}
"""The figure (name, title) of the record with each role (Figs. 3 and 4)."""


def _record_figures(protocol: Protocol, role_branch: dict[str, str]) -> list[tuple[str, str, str]]:
    """(figure name, record, title) of each record's lambda-and-V figure: Figs. 3 and 4 for the
    records with a role (the branch of the role when the record is absent), the record's own
    name for the others."""
    out = [(fig, role_branch[role], title) for role, (fig, title) in ROLE_FIGURES.items() if role in role_branch]
    return out + [(r.name, r.name, f"record {r.name}") for r in protocol.records if r.role is None]


def _draw_figures(ens, protocol, summary: dict, plot_data: dict, role_branch: dict, out_dir: Path,
                  notes: list[str]) -> dict:
    """Figs. 2-5 (and each record's localisation figure) from the computed summary and plot data;
    {figure name: files written, or None}; what cannot be drawn is added to `notes`."""
    from . import plots as P

    figures = {}
    snaps = [ens.snapshots.get(n) for n in FIG2_SNAPSHOTS]
    present = [s for s in snaps if s is not None]
    if present:
        titles = [f"({'ab'[i]}) {s.name}, t = {s.time:.3g} s" for i, s in enumerate(present)]
        fig = P.plot_fig2(present[0].as_dict(), present[1].as_dict() if len(present) > 1 else None, titles)
        figures["fig2"] = P.save_figure(fig, out_dir / "fig2")
        if len(present) < 2:
            notes.append(f"fig2: only snapshots/{present[0].name} present; drawn as a single panel")
    else:
        figures["fig2"] = None
        notes.append("fig2 not drawn: the file has no snapshots/settled or snapshots/avalanche group")
    for fig_name, name, title in _record_figures(protocol, role_branch):
        d = plot_data.get(name)
        if d is None:
            figures[fig_name] = None
            notes.append(f"{fig_name} not drawn: no {name}/ record")
            continue
        fig = P.plot_lambda_and_speed(d["t"], d["lam"], d["lam_bar"], d["lam_low"], d["fit"], d["fit_window"],
                                      d["t"], d["V"], f"{title} ({summary[name]['runs']['merged_max']} runs)",
                                      V_fit=d["vfit"], V_fit_window=d["V_window"], events=d["events"])
        figures[fig_name] = P.save_figure(fig, out_dir / fig_name)
        rec = ens.records[name]
        if set(rec.extra) & {"PR", "lambda_all", "lambda_si"}:  # when the file holds them
            fig = P.plot_localisation(rec.t, rec.extra, np.where(rec.lambda_count > 0, rec.lambda_mean, np.nan),
                                      f"{title}: localisation and growth-rate variants",
                                      events=d["events"], window_q=summary[name]["window"]["q"],
                                      lam_runs=rec.n_runs)
            figures[f"{fig_name}_lyapunov"] = P.save_figure(fig, out_dir / f"{fig_name}_lyapunov")
    if role_branch:
        empty = np.empty(0)
        on, off = plot_data.get(role_branch["onset"], {}), plot_data.get(role_branch["decay"], {})
        fig = P.plot_lambda_vs_speed(on.get("V_branch", empty), on.get("lam_branch", empty),
                                     off.get("V_branch", empty), off.get("lam_branch", empty))
        figures["fig5"] = P.save_figure(fig, out_dir / "fig5")
    return figures
