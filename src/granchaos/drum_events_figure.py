"""The figure of the drum's event analysis (``DIR/events.png`` of `granchaos events drum`).

Owns `plot_result`: lambda-bar [1/s] and V-bar [m/s] against t - t_event [s] for each event kind
(the avalanche onset, the V bursts), with the bootstrap's central 68 % band, the lambda-bar
profile over lag windows and the lags of their rise, drawn with Matplotlib's Agg backend from
the result of `granchaos.drum_events.analyse_records`.
"""
from __future__ import annotations

import numpy as np


def plot_result(result: dict, path) -> None:
    """lambda-bar and V-bar against t - t_event, with the bootstrap's central 68 % band, one
    column per event kind (onset, bursts); PNG at 90 dpi."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    kinds = [k for k in ("onset", "bursts") if k in result]
    fig = Figure(figsize=(5.0 * max(1, len(kinds)), 6.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, max(1, len(kinds)), squeeze=False, sharex="col")
    titles = {"onset": "avalanche onset", "bursts": "V bursts in the continuous avalanche"}
    for col, kind in enumerate(kinds):
        avg = result[kind].average
        for row, (q, label) in enumerate((("lambda", "λ̄ [1/s]"), ("V", "V̄ [m/s]"))):
            ax = axes[row, col]
            sm = result[kind].smoothed[q]
            ax.plot(avg.lag, avg.mean[q], color="0.7", lw=0.5, label="mean over events")
            ax.fill_between(avg.lag, sm["low"], sm["high"], color="C0", alpha=0.35, lw=0,
                            label="68 % bootstrap band")
            width = result["params"].smooth if "params" in result else float("nan")
            ax.plot(avg.lag, sm["mean"], color="C0", lw=1.0, label=f"Eq. (2) average, {width:g} s")
            well = avg.count >= 0.5 * avg.events  # scale the axis to the well-sampled lags
            lo, hi = np.nanmin(sm["low"][well]), np.nanmax(sm["high"][well])
            if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                ax.set_ylim(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo))  # the raw mean may clip
            ax.axvline(0.0, color="k", lw=0.6, ls="--")
            if q == "lambda":
                ax.axhline(0.0, color="k", lw=0.6)
                prof = result[kind].profile
                centres = 0.5 * (prof["edges"][1:] + prof["edges"][:-1])
                ax.errorbar(centres, prof["lambda"], yerr=prof["lambda_err"],
                            xerr=0.5 * np.diff(prof["edges"]), fmt="o", ms=3, color="C1",
                            lw=0.8, label="λ̄ over lag windows ± 1σ")
                lag, err = result[kind].stats["lambda_up"]
                if np.isfinite(lag) and err < 0.1 * avg.lag[-1]:  # drawn only where resolved
                    ax.axvline(lag, color="C3", lw=0.8,
                               label=f"λ̄ rises through 0: {lag:+.2f} ± {err:.2f} s")
                ax.set_title(f"{titles[kind]}: {avg.events} events, {avg.runs} runs")
                ax.legend(fontsize=7, loc="lower right")
            if q == "V":
                lag, err = result[kind].stats["V_half_rise"]
                if np.isfinite(lag):
                    ax.axvline(lag, color="C2", lw=0.8,
                               label=f"V̄ half rise: {lag:+.2f} ± {err:.2f} s")
                    ax.legend(fontsize=7, loc="upper left")
            ax.set_ylabel(label)
        axes[1, col].set_xlabel("t − t_event [s]")
    fig.savefig(path, dpi=90)
