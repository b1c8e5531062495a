"""Figures 2-5 of Maghsoodi & Luijten (2016), drawn with matplotlib's Agg canvas.

These functions only draw: every number they show comes from the caller or from
`granchaos.analysis`.  They build `matplotlib.figure.Figure` objects directly (no pyplot, so no
global state and no GUI backend), label every axis with its SI unit and return the Figure.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from . import analysis

SPEED_CMAP = "coolwarm"
"""Blue (slow) to red (fast), as in Fig. 2."""

WALL_COLOR = "0.6"


def _new_figure(ncols: int = 1, width_in: float = 6.4, height_in: float = 4.8):
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, ncols, squeeze=False)[0]


def plot_snapshot(ax, positions, diameters, speeds, is_wall, title=None, speed_range=None) -> Figure:
    """Disks of one configuration at true size, coloured by speed (Fig. 2).

    ax: Axes to draw into, or None for a new Figure.  positions (M, 2) [m], diameters (M,) [m],
    speeds (M,) [m/s], is_wall (M,) bool: wall disks are grey, the others coloured blue (slow)
    to red (fast) with a colorbar in m/s.  speed_range: (vmin, vmax) [m/s] of the colour scale,
    by default (0, largest non-wall speed).  Returns the Figure.
    """
    if ax is None:
        _, (ax,) = _new_figure()
    positions = np.asarray(positions, dtype=float)
    diameters = np.asarray(diameters, dtype=float)
    speeds = np.asarray(speeds, dtype=float)
    is_wall = np.asarray(is_wall, dtype=bool)
    mobile = ~is_wall
    if speed_range is None:
        speed_range = (0.0, float(speeds[mobile].max()) if mobile.any() else 1.0)
    vmin, vmax = speed_range
    norm = Normalize(vmin=vmin, vmax=vmax if vmax > vmin else vmin + 1.0)

    def disks(mask, **style):
        return EllipseCollection(diameters[mask], diameters[mask], np.zeros(np.count_nonzero(mask)),
                                 units="xy", offsets=positions[mask], offset_transform=ax.transData,
                                 edgecolors="k", linewidths=0.2, **style)

    ax.add_collection(disks(is_wall, facecolors=WALL_COLOR))
    moving = disks(mobile, cmap=SPEED_CMAP, norm=norm)
    moving.set_array(speeds[mobile])
    ax.add_collection(moving)
    ax.figure.colorbar(moving, ax=ax, label="speed |v| [m/s]", shrink=0.8)
    r = 0.5 * diameters.max()
    ax.set_xlim(positions[:, 0].min() - r, positions[:, 0].max() + r)
    ax.set_ylim(positions[:, 1].min() - r, positions[:, 1].max() + r)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    return ax.figure


WEIGHT_CMAP = "viridis"
"""Colour scale of the per-disk Lyapunov weights w_i (log scale)."""

COLOR_KEYS = ("speed", "lyapunov")
"""What a snapshot panel can colour the mobile disks by: speed |v_i| [m/s], or the weight w_i
[1] of the disk in the first Lyapunov vector (log scale)."""


def plot_weights(ax, positions, diameters, weights, is_wall, title=None, weight_range=None):
    """Disks coloured by their weight w_i (N,) [1] in the Lyapunov vector, log colour scale
    (weight_range (vmin, vmax), default (max(min w, 1e-6 max w), max w)); walls grey."""
    positions = np.asarray(positions, dtype=float)
    diameters = np.asarray(diameters, dtype=float)
    is_wall = np.asarray(is_wall, dtype=bool)
    mobile = ~is_wall
    w = np.asarray(weights, dtype=float)
    if weight_range is None:
        top = float(np.nanmax(w)) if w.size and np.nanmax(w) > 0 else 1.0
        positive = w[w > 0]
        low = max(float(positive.min()) if positive.size else top * 1e-6, top * 1e-6)
        weight_range = (low, top if top > low else low * 10)
    norm = LogNorm(vmin=weight_range[0], vmax=weight_range[1], clip=True)
    _draw_disks(ax, positions, diameters, is_wall,
                np.clip(w, weight_range[0], None), WEIGHT_CMAP, norm,
                "Lyapunov weight $w_i$ [1]", mobile_count=np.count_nonzero(mobile))
    if title:
        ax.set_title(title)
    return ax.figure


def _draw_disks(ax, positions, diameters, is_wall, values, cmap, norm, label, mobile_count):
    mobile = ~is_wall

    def disks(mask, **style):
        return EllipseCollection(diameters[mask], diameters[mask], np.zeros(np.count_nonzero(mask)),
                                 units="xy", offsets=positions[mask], offset_transform=ax.transData,
                                 edgecolors="k", linewidths=0.2, **style)

    ax.add_collection(disks(is_wall, facecolors=WALL_COLOR))
    moving = disks(mobile, cmap=cmap, norm=norm)
    moving.set_array(np.asarray(values)[:mobile_count])
    ax.add_collection(moving)
    ax.figure.colorbar(moving, ax=ax, label=label, shrink=0.8)
    r = 0.5 * diameters.max()
    ax.set_xlim(positions[:, 0].min() - r, positions[:, 0].max() + r)
    ax.set_ylim(positions[:, 1].min() - r, positions[:, 1].max() + r)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_snapshot_panels(snap: dict, colors=("speed",), title=None, speed_range=None,
                         weight_range=None, width_in=5.5, height_in=5.0) -> Figure:
    """One snapshot (dict of SI arrays, as granchaos.formats.run_file.read_snapshots gives) drawn once per
    entry of `colors` ("speed" or "lyapunov", see COLOR_KEYS), side by side, Fig. 2 style;
    title (e.g. time and drum angle) above all panels.  "lyapunov" needs the snapshot's
    "weights" (runs with a perturbation)."""
    fig, axes = _new_figure(ncols=len(colors), width_in=width_in * len(colors), height_in=height_in)
    is_wall = np.asarray(snap["is_wall"]).astype(bool)
    for ax, key in zip(axes, colors):
        if key == "speed":
            plot_snapshot(ax, snap["positions"], snap["diameters"],
                          analysis.disk_speeds(snap["velocities"]), is_wall,
                          speed_range=speed_range)
            ax.set_title("speed")
        elif key == "lyapunov":
            plot_weights(ax, snap["positions"], snap["diameters"], snap["weights"], is_wall,
                         weight_range=weight_range)
            ax.set_title("Lyapunov vector: weight $w_i$")
        else:
            raise ValueError(f"colour {key!r}: expected one of {COLOR_KEYS}")
    if title:
        fig.suptitle(title)
    return fig


def snapshot_title(snap: dict) -> str:
    """'t = ... s, drum angle ... deg' of a snapshot (the stamp of movie frames)."""
    return f"t = {snap['time']:.3f} s, drum angle {snap['angle_deg']:.3f} deg"


def plot_fig2(snap_a: dict, snap_b: dict | None, titles=("(a) before onset", "(b) avalanche")) -> Figure:
    """Fig. 2: (a) the settled pile and (b) an avalanche, side by side on one speed scale.

    Each snapshot is a dict with positions (M, 2) [m], diameters (M,) [m], velocities (M, 2) [m/s]
    and is_wall (M,) bool.  snap_b may be None: then only panel (a) is drawn.  titles: one
    title per panel, e.g. with the snapshot times.
    """
    snaps = [s for s in (snap_a, snap_b) if s is not None]
    fig, axes = _new_figure(ncols=len(snaps), width_in=5.5 * len(snaps), height_in=5.0)
    speeds = [analysis.disk_speeds(s["velocities"]) for s in snaps]
    vmax = max(float(v[~np.asarray(s["is_wall"], dtype=bool)].max(initial=0.0))
               for v, s in zip(speeds, snaps))
    for ax, snap, v, title in zip(axes, snaps, speeds, titles):
        plot_snapshot(ax, snap["positions"], snap["diameters"], v, snap["is_wall"], title=title,
                      speed_range=(0.0, vmax))
    return fig


def plot_lambda_and_speed(t, lam, lam_avg, lam_lowpass, fit, fit_window, t_V, V, title=None,
                          V_fit=None, V_fit_window=None, events=()) -> Figure:
    """Figs. 3 and 4: lambda(t), its moving average and low-pass, the linear fit, and V(t).

    t (n,) [s]; lam, lam_avg (Eq. 2), lam_lowpass (n,) [1/s] (lam_avg and lam_lowpass may be None);
    fit: analysis.ZeroCrossing or None, drawn over fit_window = (t0, t1) [s] with its zero
    crossing marked (1-sigma horizontal error bar); t_V (m,) [s] and V (m,) [m/s] on a twin axis.
    V_fit: analysis.ParabolaMinimum or None, drawn on the V axis over V_fit_window = (t0, t1) [s].
    events: (time [s], label) pairs drawn as vertical dotted lines, e.g. the avalanche onset
    or the drum stop.
    """
    fig, (ax,) = _new_figure(width_in=7.5, height_in=4.8)
    ax.plot(t, lam, ".", color="tab:blue", markersize=1.5, alpha=0.4, rasterized=True, label=r"$\lambda(t)$")
    if lam_avg is not None:
        ax.plot(t, lam_avg, "--", color="lightskyblue", linewidth=2,
                label=r"moving average $\bar\lambda(t)$")
    if lam_lowpass is not None:
        ax.plot(t, lam_lowpass, "-", color="navy", linewidth=0.8, label="low-pass")
    ax.axhline(0.0, color="k", linewidth=0.6)
    if fit is not None:
        t_seg = np.asarray(fit_window, dtype=float)
        ax.plot(t_seg, fit.evaluate(t_seg), "-", color="tab:orange", linewidth=2.5,
                label=f"linear fit {t_seg[0]:g}-{t_seg[1]:g} s")
        ax.errorbar([fit.t_star], [0.0], xerr=[fit.t_star_err], fmt="o", color="tab:orange",
                    markeredgecolor="k", capsize=3, zorder=5,
                    label=rf"$t^*$ = {fit.t_star:.4g} $\pm$ {fit.t_star_err:.2g} s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\lambda$ [1/s]")
    ax.set_xlim(float(np.nanmin(t)), float(np.nanmax(t)))  # a t* far outside stays off-axis
    ax.set_ylim(*_lambda_axis_range(lam, lam_avg, lam_lowpass))
    ax_v = ax.twinx()
    ax_v.plot(t_V, V, "-.", color="tab:red", linewidth=1.5, label="V(t)")
    if V_fit is not None:
        t_fit = np.linspace(*(float(w) for w in V_fit_window), 200)
        ax_v.plot(t_fit, V_fit.evaluate(t_fit), "-", color="darkred", linewidth=1.0,
                  label=f"parabola {V_fit_window[0]:g}-{V_fit_window[1]:g} s")
    for t_event, label in events:
        ax.axvline(float(t_event), color="0.3", linestyle=":", linewidth=1.2, label=label)
    ax_v.set_ylabel("V [m/s]", color="tab:red")
    handles, labels = ax.get_legend_handles_labels()
    handles_v, labels_v = ax_v.get_legend_handles_labels()
    legend = ax.legend(handles + handles_v, labels + labels_v, loc="best", fontsize="small")
    legend.legend_handles[0].set_markersize(6)  # the lambda(t) dots, legible in the legend
    if title:
        ax.set_title(title)
    return fig


def plot_localisation(t, extra: dict, lam_mean=None, title=None, events=(), window_q: int = 0,
                      lam_runs: int | None = None) -> Figure:
    """Companion of Figs. 3 and 4: the ensemble means of the participation ratio PR(t)
    [1] (log scale) and of the growth-rate variants lambda_all and lambda_si [1/s], and of the
    local exponents lambda_1..lambda_k [1/s] when the ensemble had k > 1 vectors, with the
    paper's lambda (lam_mean), against t (n,) [s].  extra: {name: {"mean": (n,), "count": (n,)}}
    as in granchaos.ensemble_file.Record.extra; missing entries are skipped.  window_q > 0 draws
    the Eq. (2) moving averages over 2q+1 samples instead of the raw means; each label gives the
    largest number of runs behind its series (lam_runs for lambda), since files merged from
    chunks of different versions may hold the newer observables for fewer runs."""
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_pr, ax_l = fig.subplots(2, 1, sharex=True)

    def smooth(y):
        y = np.asarray(y, float)
        return analysis.moving_average(y, window_q, edges="nan") if window_q > 0 else y

    def runs(q):
        c = extra[q].get("count")
        return "" if c is None or np.size(c) == 0 else f", {int(np.max(c))} runs"

    if "PR" in extra:
        ax_pr.semilogy(t, smooth(extra["PR"]["mean"]), "-", color="tab:green", linewidth=1.0,
                       label=f"PR{runs('PR')}")
        ax_pr.legend(loc="best", fontsize="small")
    ax_pr.set_ylabel("PR [1] (mean over runs)")
    if lam_mean is not None:
        n = "" if lam_runs is None else f", {int(lam_runs)} runs"
        ax_l.plot(t, smooth(lam_mean), "-", color="tab:blue", linewidth=0.9,
                  label=rf"$\lambda$ (paper{n})")
    styles = {"lambda_all": ("tab:orange", r"$\lambda_{all}$ (no rattler exclusion) = $\lambda_1$"),
              "lambda_si": ("tab:purple", r"$\lambda_{SI}$ (SI metric)")}
    for q, (color, label) in styles.items():
        if q in extra:
            ax_l.plot(t, smooth(extra[q]["mean"]), "-", color=color, linewidth=0.9,
                      label=f"{label}{runs(q)}")
    spectrum = sorted((q for q in extra if q.startswith("lambda_") and q[7:].isdigit()),
                      key=lambda q: int(q[7:]))
    for q in spectrum:  # the local exponents lambda_1..lambda_k of ensembles with k > 1 vectors
        ax_l.plot(t, smooth(extra[q]["mean"]), "-", linewidth=0.8, alpha=0.8,
                  label=rf"$\lambda_{{{q[7:]}}}$ (QR{runs(q)})")
    ax_l.axhline(0.0, color="k", linewidth=0.6)
    width = "" if window_q <= 0 or len(t) < 2 else \
        f", Eq. (2) average over {(2 * window_q + 1) * float(t[1] - t[0]):.3g} s"
    ax_l.set_ylabel("mean growth rate [1/s]")
    ax_l.set_xlabel("t [s]" + width)
    ax_l.legend(loc="best", fontsize="small")
    for t_event, label in events:
        for ax in (ax_pr, ax_l):
            ax.axvline(float(t_event), color="0.3", linestyle=":", linewidth=1.2)
    if title:
        ax_pr.set_title(title)
    return fig


def _lambda_axis_range(lam, lam_avg, lam_lowpass) -> tuple[float, float]:
    """y-range of Figs. 3/4: the smooth curves with room around them (three times their span),
    but never beyond the 0.5-99.5 % range of the raw points.  With few runs the per-step points
    scatter far more than the averages move; points outside the range are simply not shown."""
    points = np.asarray(lam, float)
    points = points[np.isfinite(points)]
    smooth = [np.asarray(c, float) for c in (lam_avg, lam_lowpass) if c is not None]
    smooth = np.concatenate([c[np.isfinite(c)] for c in smooth]) if smooth else np.empty(0)
    if points.size == 0:
        return (-1.0, 1.0)
    lo, hi = np.percentile(points, [0.5, 99.5])
    if smooth.size:
        s_lo, s_hi = float(smooth.min()), float(min(smooth.max(), hi))
        span = max(s_hi - s_lo, 1e-12)
        lo, hi = max(lo, s_lo - span), min(hi, s_hi + span)
        lo, hi = min(lo, s_lo, 0.0), max(hi, s_hi, 0.0)
    if not hi > lo:
        hi = lo + 1.0
    return (float(lo), float(hi))


def _time_arrows(ax, x, y, color, n_arrows: int = 3):
    """Arrows along the finite part of the curve (x, y), pointing forward in sample order."""
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = np.asarray(x)[keep], np.asarray(y)[keep]
    if x.size < 2:
        return
    step = max(1, x.size // 40)
    for frac in np.linspace(0.2, 0.8, n_arrows):
        i = min(int(frac * (x.size - 1)), x.size - 1 - step)
        ax.annotate("", xy=(x[i + step], y[i + step]), xytext=(x[i], y[i]),
                    arrowprops=dict(arrowstyle="-|>", color=color, lw=1.5, mutation_scale=15))


def plot_lambda_vs_speed(V_onset, lam_onset, V_decay, lam_decay) -> Figure:
    """Fig. 5: moving-average lambda-bar [1/s] against V [m/s], onset red, decay blue.

    The four (n,) arrays are time-ordered; arrows show the direction of time along each curve.
    """
    fig, (ax,) = _new_figure()
    ax.plot(V_onset, lam_onset, "-", color="tab:red", label="avalanche onset")
    ax.plot(V_decay, lam_decay, "-", color="tab:blue", label="avalanche decay")
    _time_arrows(ax, np.asarray(V_onset, dtype=float), np.asarray(lam_onset, dtype=float), "tab:red")
    _time_arrows(ax, np.asarray(V_decay, dtype=float), np.asarray(lam_decay, dtype=float), "tab:blue")
    ax.axhline(0.0, color="k", linewidth=0.6)
    ax.set_xlabel("V [m/s]")
    ax.set_ylabel(r"$\bar\lambda$ [1/s]")
    ax.legend(loc="best")
    return fig


def save_figure(fig: Figure, path_stem) -> tuple[Path, Path]:
    """Write fig to <path_stem>.png (200 dpi) and <path_stem>.pdf; returns both paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = (stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".pdf"))
    for path in paths:
        fig.savefig(path, dpi=200)
    return paths


def plot_convergence(panels: list[dict]) -> Figure:
    """Estimates with their errors against the number of runs N (log axis), one panel each.

    panels: dicts with title, unit, N (k,), value (k,), err (k,) (NaN = no estimate), and
    optionally paper (value, err) drawn as a band.
    """
    ncols = min(3, max(1, len(panels)))
    nrows = -(-len(panels) // ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.2 * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    for i, p in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        N = np.asarray(p["N"], float)
        v = np.asarray(p["value"], float)
        e = np.asarray(p["err"], float)
        ax.errorbar(N, v, yerr=np.where(np.isfinite(e), e, 0.0), fmt="o-", color="tab:blue",
                    capsize=3, label="granchaos")
        if p.get("paper") is not None:
            pv, pe = p["paper"]
            ax.axhline(pv, color="tab:orange", lw=1, label="paper")
            if pe:
                ax.axhspan(pv - 2 * pe, pv + 2 * pe, color="tab:orange", alpha=0.25)
        ax.set_xscale("log")
        ax.set_xticks(N, [str(int(n)) for n in N])
        ax.minorticks_off()
        ax.set_xlabel("runs N")
        ax.set_ylabel(f"{p['title']} [{p['unit']}]" if p.get("unit") else p["title"])
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=8)
    return fig


def plot_speed_bins(t, V, V_err, fit_t=None, fit_V=None, events=(), others=()) -> Figure:
    """V(t) [m/s] in bins with 1-sigma error bars against t [s]; optionally a fitted curve
    (fit_t, fit_V), vertical event lines [(t, label), ...] and other series
    [(label, t, V, V_err), ...] (e.g. variants) drawn beside it."""
    fig, (ax,) = _new_figure()
    ax.errorbar(t, V, yerr=V_err, fmt="o", color="tab:red", capsize=3, ms=4, label="V(t), bins")
    for label, t_o, V_o, e_o in others:
        ax.errorbar(t_o, V_o, yerr=e_o, fmt="s--", capsize=2, ms=3, lw=0.8, label=label)
    if fit_t is not None and fit_V is not None:
        ax.plot(fit_t, fit_V, color="tab:orange", lw=1.5, label="parabola fit")
    for x, label in events:
        ax.axvline(x, ls="--", lw=1, color="0.4")
        ax.annotate(label, (x, 0.98), xycoords=("data", "axes fraction"), rotation=90,
                    va="top", ha="right", fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V [m/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def plot_model_comparison(models, starts=None) -> Figure:
    """lambda-bar(t) [1/s] (top) and V-bar(t) [m/s] (bottom, log scale) of several ensembles
    through onset (left) and decay (right), one colour per model.

    models: [(label, runs, curves)] with curves {"onset"|"decay": {"t", "lambda_bar", "V_bar"}}
    (arrays, SI units); starts: {"onset": avalanche onset [s] of the baseline, "decay": drum stop
    [s]} drawn as dashed vertical lines where given."""
    fig = Figure(figsize=(10.0, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex="col")
    starts = starts or {}
    for col, name in enumerate(("onset", "decay")):
        ax_l, ax_v = axes[0, col], axes[1, col]
        for i, (label, runs, curves) in enumerate(models):
            c = curves.get(name)
            if c is None:
                continue
            color = f"C{i}"
            ax_l.plot(c["t"], c["lambda_bar"], color=color, lw=1.2, label=f"{label} ({runs} runs)")
            V = np.asarray(c["V_bar"], float)
            ax_v.plot(c["t"], np.where(V > 0, V, np.nan), color=color, lw=1.2)
        ax_l.axhline(0.0, color="0.3", lw=0.8)
        for ax in (ax_l, ax_v):
            if starts.get(name) is not None:
                ax.axvline(starts[name], ls="--", lw=1, color="0.5")
            ax.grid(alpha=0.3)
        ax_v.set_yscale("log")
        ax_l.set_title(f"avalanche {name}")
        ax_l.set_ylabel("λ̄ [1/s]")
        ax_v.set_ylabel("V̄ [m/s]")
        ax_v.set_xlabel("t [s]")
        ax_l.legend(fontsize=8)
    return fig


# ------------------------------------------------------------------------------ sweeps

def plot_sweep_estimates(rows: list[dict], parameter: str, unit: str) -> Figure:
    """The paper's estimates against a swept parameter (granchaos.sweep): (a) avalanche onset and
    sign change t*_onset [s], (b) onset and decay lags [s], (c) Spearman rho on each branch [1].

    rows: the sweep's value rows ({"value", "onset", "decay"} with {"value", "err"} entries; a
    sign change whose root lies outside its fit window is drawn hollow).  A numeric parameter is
    the x axis (log scale when all values are positive); other values are placed in order."""
    fig, axes = _new_figure(3, width_in=12.0, height_in=3.8)
    numeric = all(isinstance(r["value"], (int, float)) and not isinstance(r["value"], bool) for r in rows)
    x = np.array([float(r["value"]) for r in rows]) if numeric else np.arange(len(rows), dtype=float)

    def series(ax, branch, key, label, marker, color, offset=0.0):
        for xi, r in zip(x, rows):
            d = r[branch][key]
            if d is None or d["value"] is None:
                continue
            hollow = key in ("sign_change", "lag") and not r[branch]["root_in_fit_window"]
            ax.errorbar(xi * (1 + offset) if numeric else xi + offset, d["value"],
                        yerr=d["err"] if d["err"] is not None else None, fmt=marker, color=color,
                        mfc="none" if hollow else color, capsize=3)
        ax.plot([], [], marker, color=color, label=label)

    series(axes[0], "onset", "start", "avalanche onset (V min)", "o", "tab:green")
    series(axes[0], "onset", "sign_change", "t*_onset (λ sign change)", "s", "tab:red", 0.03)
    series(axes[1], "onset", "lag", "onset lag", "s", "tab:red")
    series(axes[1], "decay", "lag", "decay lag (after the stop)", "D", "tab:blue", 0.03)
    for xi, r in zip(x, rows):
        for branch, color, off in (("onset", "tab:red", 0.0), ("decay", "tab:blue", 0.03)):
            s = r[branch]["spearman"]
            if s["rho"] is not None:
                axes[2].errorbar(xi * (1 + off) if numeric else xi + off, s["rho"], yerr=s["err"],
                                 fmt="o", color=color, capsize=3)
    axes[2].plot([], [], "o", color="tab:red", label="onset")
    axes[2].plot([], [], "o", color="tab:blue", label="decay")
    xlabel = f"{parameter} [{unit}]" if unit not in ("", "1") else parameter
    log = numeric and bool(np.all(x > 0))
    for ax, ylabel in zip(axes, ("t [s]", "lag [s]", "Spearman ρ(V̄, λ̄) [1]")):
        if log:
            ax.set_xscale("log")
            ax.set_xlim(x.min() / 1.4, x.max() * 1.4)
            ax.minorticks_off()
        ax.set_xticks(x, [r["label"] for r in rows])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[2].set_ylim(-1.05, 1.05)
    fig.suptitle("hollow: root outside its fit window", fontsize=8)
    return fig


def plot_sweep_fig5(values: list, parameter: str) -> Figure:
    """Fig. 5 for every value of a sweep on one plot: lambda-bar [1/s] against V-bar (log scale)
    on the onset branch (left, from the avalanche onset) and the decay branch (right, from the
    drum stop), one colour per value; top row V-bar [m/s], bottom row V-bar / v_scale [1] (e.g.
    the solid-body scale omega R sqrt(N), so curves of different speeds can be compared).

    values: [(label, runs, curves, v_scale)] with curves {"onset"|"decay": {"lambda_bar",
    "V_bar", "branch"}} (arrays; branch a boolean mask of the samples on the branch) and v_scale
    [m/s]."""
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(10.0, 7.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2)
    for i, (label, runs, curves, v_scale) in enumerate(values):
        for col, name in enumerate(("onset", "decay")):
            c = curves.get(name)
            if c is None:
                continue
            keep = np.asarray(c["branch"], bool)
            V = np.asarray(c["V_bar"], float)[keep]
            V = np.where(V > 0, V, np.nan)
            lam = np.asarray(c["lambda_bar"], float)[keep]
            for row, x in enumerate((V, V / v_scale)):
                axes[row, col].plot(x, lam, "-", color=f"C{i}", lw=1.1,
                                    label=f"{parameter} = {label} ({runs} runs)")
                _time_arrows(axes[row, col], x, lam, f"C{i}", n_arrows=1)
    for col, name in enumerate(("onset", "decay")):
        for row, xlabel in enumerate(("V̄ [m/s]", "V̄ / (ω R √N) [1]")):
            ax = axes[row, col]
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(xlabel)
            ax.set_ylabel(r"$\bar\lambda$ [1/s]")
            ax.grid(alpha=0.3)
        axes[0, col].set_title(f"avalanche {name}")
    axes[0, 0].legend(fontsize=7)
    return fig


ANGLE_SHOWN_DEG = 40.0
"""Drum angle [deg] shown by :func:`plot_drum_frame_ratio`: the rise of R and its plateau."""


def plot_drum_frame_ratio(values: list, level: float) -> Figure:
    """The drum-frame onset rule at every value of a period sweep (docs/rotation-speed.md): left,
    R = <V_drum> / <V> [1] against the drum angle omega t [deg] (log scale) with the level R*;
    right, lambda-bar [1/s] against the same angle; the estimated onset t_a and sign change t_l
    marked on each curve.

    values: [(label, runs, omega [rad/s], t (B,) [s], ratio (B,) [1], lambda_bar (B,) [1/s],
    V_drum (B,) [m/s], t_a [s] or None, t_l [s] or None)].  A third panel: lambda-bar against
    V_drum (log scale), the collapse of Fig. 5 in the drum's frame."""
    fig = Figure(figsize=(14.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    left, right, third = fig.subplots(1, 3)
    for i, (label, runs, omega, t, ratio, lam, v_drum, t_a, t_l) in enumerate(values):
        third.plot(np.where(np.asarray(v_drum, float) > 0, v_drum, np.nan), lam, "-", color=f"C{i}", lw=1.0)
        deg = np.degrees(abs(omega)) * np.asarray(t, float)
        ratio = np.where(np.asarray(ratio, float) > 0, ratio, np.nan)
        left.plot(deg, ratio, "-", color=f"C{i}", lw=1.0, label=f"T = {label} s ({runs} runs)")
        right.plot(deg, lam, "-", color=f"C{i}", lw=1.0)
        for ax, at, y in ((left, t_a, level), (right, t_l, 0.0)):
            if at is not None:
                ax.plot([np.degrees(abs(omega)) * at], [y], "o", color=f"C{i}", ms=5)
    left.axhline(level, color="k", lw=0.6, ls="--")
    right.axhline(0.0, color="k", lw=0.6)
    left.set_yscale("log")
    left.set_ylabel(r"$\langle V_{drum}\rangle / \langle V\rangle$ [1]")
    right.set_ylabel(r"$\bar\lambda$ [1/s]")
    for ax in (left, right):
        ax.set_xlabel("drum angle ωt [deg]")
        ax.grid(alpha=0.3)
    for ax in (left, right):
        ax.set_xlim(0.0, ANGLE_SHOWN_DEG)
    third.axhline(0.0, color="k", lw=0.6)
    third.set_xscale("log")
    third.set_xlabel(r"$\langle V_{drum}\rangle$ [m/s]")
    third.set_ylabel(r"$\bar\lambda$ [1/s]")
    third.grid(alpha=0.3)
    third.set_title("Fig. 5 in the drum's frame")
    left.legend(fontsize=7)
    left.set_title(f"avalanche onset: R crosses R* = {level:g} (dots)")
    right.set_title("sign change of λ̄ (dots)")
    return fig
