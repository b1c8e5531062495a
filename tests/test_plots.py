"""Tests of granchaos.plots: every figure draws, carries SI units on its axes, and saves to PNG + PDF."""
import re

import numpy as np
import pytest
from matplotlib.collections import EllipseCollection
from matplotlib.text import Annotation

from granchaos import analysis as A
from granchaos import plots as P

UNIT = re.compile(r"\[[^\]]+\]|\([^)]+\)")


def _assert_labelled_with_units(fig):
    data_axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert data_axes
    main = data_axes[0]
    for label in (main.get_xlabel(), main.get_ylabel()):
        assert label and UNIT.search(label), label
    for ax in fig.axes:  # twin and colorbar axes: every label they show names a unit
        labels = [lab for lab in (ax.get_xlabel(), ax.get_ylabel()) if lab]
        assert labels and all(UNIT.search(lab) for lab in labels), labels
    fig.canvas.draw()


def _snapshot(seed, speed_scale):
    rng = np.random.default_rng(seed)
    angle = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    wall = 0.2 * np.column_stack([np.cos(angle), np.sin(angle)])
    inner = rng.uniform(-0.1, 0.1, size=(40, 2))
    return {
        "positions": np.vstack([wall, inner]),
        "diameters": np.concatenate([np.full(60, 1.6615e-2), rng.choice([1.2e-2, 1.4e-2], 40)]),
        "velocities": np.vstack([np.zeros((60, 2)), speed_scale * rng.normal(size=(40, 2))]),
        "is_wall": np.arange(100) < 60,
    }


def test_plot_snapshot_true_sizes_and_speed_colours():
    snap = _snapshot(0, 0.1)
    speeds = A.disk_speeds(snap["velocities"])
    fig = P.plot_snapshot(None, snap["positions"], snap["diameters"], speeds, snap["is_wall"], title="t = 0 s")
    _assert_labelled_with_units(fig)
    ax = fig.axes[0]
    walls, mobile = [c for c in ax.collections if isinstance(c, EllipseCollection)]
    assert len(walls.get_offsets()) == 60 and len(mobile.get_offsets()) == 40
    np.testing.assert_allclose(mobile.get_widths(), snap["diameters"][60:])  # data units [m]
    assert ax.get_aspect() == 1.0
    colors = mobile.get_facecolors()
    slow, fast = np.argmin(speeds[60:]), np.argmax(speeds[60:])
    assert colors[slow][2] > colors[slow][0]  # slow disk is blue
    assert colors[fast][0] > colors[fast][2]  # fast disk is red
    np.testing.assert_allclose(walls.get_facecolors()[0][:3], 0.6)  # walls grey


def test_plot_fig2_two_panels_share_speed_scale():
    fig = P.plot_fig2(_snapshot(1, 1e-3), _snapshot(2, 0.2))
    _assert_labelled_with_units(fig)
    mobile = [ax.collections[1] for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(mobile) == 2 and mobile[0].norm.vmax == mobile[1].norm.vmax > 0


def _lambda_series():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 25.0, 0.01)
    lam = 0.3 * (t - 14.5) + rng.normal(size=t.size)
    fit = A.linear_zero_crossing(t, lam, (10.0, 20.0))
    lam_avg = A.moving_average(lam, A.window_samples(0.5, 0.01))
    return t, lam, lam_avg, A.lowpass(lam, keep_fraction=4e-3), fit


def test_plot_lambda_and_speed():
    t, lam, lam_avg, lam_low, fit = _lambda_series()
    fig = P.plot_lambda_and_speed(t, lam, lam_avg, lam_low, fit, (10.0, 20.0), t, 0.01 * t, "onset")
    _assert_labelled_with_units(fig)
    assert len(fig.axes) == 2  # lambda axis and its V twin
    assert len(fig.axes[0].get_legend().get_texts()) == 6
    assert any("V [m/s]" == ax.get_ylabel() for ax in fig.axes)


def test_plot_lambda_and_speed_without_optional_curves():
    t, lam, *_ = _lambda_series()
    fig = P.plot_lambda_and_speed(t, lam, None, None, None, (10.0, 20.0), t, 0.01 * t, None)
    _assert_labelled_with_units(fig)


def test_plot_lambda_vs_speed_arrows_follow_time():
    s = np.linspace(0, 1, 200)
    V_on, lam_on = 0.05 * s, -1 + 2 * s
    V_off, lam_off = 0.05 * (1 - s), 1 - 2 * s
    lam_on[:5] = np.nan  # moving-average edges
    fig = P.plot_lambda_vs_speed(V_on, lam_on, V_off, lam_off)
    _assert_labelled_with_units(fig)
    arrows = [a for a in fig.axes[0].texts if isinstance(a, Annotation)]
    assert len(arrows) == 6
    dx = [a.xy[0] - a.xyann[0] for a in arrows]
    assert sum(d > 0 for d in dx) == 3 and sum(d < 0 for d in dx) == 3  # onset speeds up, decay slows


def test_save_figure_writes_png_and_pdf(tmp_path):
    fig = P.plot_lambda_vs_speed([0, 1, 2.0], [0, 1, 2.0], [2, 1, 0.0], [2, 1, 0.0])
    png, pdf = P.save_figure(fig, tmp_path / "figs" / "fig5")
    assert png.name == "fig5.png" and pdf.name == "fig5.pdf"
    assert png.read_bytes().startswith(b"\x89PNG") and png.stat().st_size > 1000
    assert pdf.read_bytes().startswith(b"%PDF") and pdf.stat().st_size > 1000


@pytest.mark.parametrize("stem", ["fig3.onset", "fig3"])
def test_save_figure_keeps_dots_in_stem(tmp_path, stem):
    fig = P.plot_lambda_vs_speed([0, 1, 2.0], [0, 1, 2.0], [2, 1, 0.0], [2, 1, 0.0])
    png, pdf = P.save_figure(fig, tmp_path / stem)
    assert png == tmp_path / f"{stem}.png" and pdf.exists()
