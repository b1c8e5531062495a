"""The worked example of docs/lyapunov.md: an onset run's lambda_1..lambda_4(t), PR(t) and a w_i
frame at the avalanche.

    python docs/lyapunov_example.py [--out docs/figures] [--seed 1]

The paper's drum (Table 1: 736 + 150 disks, dt = 40 us) except the rotation period: T = 90 s
instead of 900 s (10x faster, so that the first avalanche comes within a few seconds and the
script runs in a few minutes on one core).  Fill and settle from --seed, rotate 1 deg
(equilibration), start k = 4 tangent vectors (vector 0 = the paper's perturbation) with QR
every step, and record 6 s of rotation with snapshots every 0.05 s.  Writes
lyapunov_example.png (lambda_1..4 bin averages, the paper's lambda and lambda_all, PR and V
against t) and lyapunov_frame.png (speed and w_i at the snapshot of largest V: the avalanche),
and lyapunov_example.json with the numbers quoted in docs/lyapunov.md.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from granchaos import Config, Simulation
from granchaos.config import LyapunovParams, ModelParams
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from granchaos.plots import plot_snapshot_panels, snapshot_title
from granchaos.protocols import equilibration_time
from granchaos.stats import block_means

K = 4
PERIOD = 90.0  # s
DURATION = 6.0  # s
SNAPSHOT_EVERY = 0.05  # s
BIN = 0.05  # s, bins of the plotted curves


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "figures"))
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cfg = Config(model=ModelParams(period=PERIOD), lyapunov=LyapunovParams(vectors=K, qr_every=1))
    sim = Simulation.from_seed(cfg, args.seed)
    settled = sim.settle()
    sim.run(duration=equilibration_time(cfg), rotating=True)
    sim.init_perturbation()
    rec = sim.run(duration=DURATION, rotating=True, snapshot_every=SNAPSHOT_EVERY)
    wall = time.perf_counter() - t0
    steps = max(1, int(round(BIN / cfg.model.dt)))
    tb = block_means(rec.t, steps)
    fig = Figure(figsize=(7.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax_l, ax_p, ax_v = fig.subplots(3, 1, sharex=True)
    for q in range(K):
        ax_l.plot(tb, block_means(rec.local[:, q], steps), lw=1.0, label=f"$\\lambda_{q + 1}$")
    ax_l.plot(tb, block_means(rec.lam, steps), "k--", lw=0.8, label="$\\lambda$ (paper)")
    ax_l.axhline(0.0, color="0.5", lw=0.5)
    ax_l.set_ylabel(f"{BIN:g} s bin average [1/s]")
    ax_l.legend(ncol=5, fontsize=8, loc="upper left")
    ax_p.semilogy(tb, block_means(rec.pr, steps), lw=1.0)
    ax_p.set_ylabel("PR [1]")
    ax_v.plot(tb, block_means(rec.V, steps), lw=1.0, color="C3")
    ax_v.set_ylabel("V [m/s]")
    ax_v.set_xlabel("t since the perturbation [s] (drum turning, T = 90 s)")
    fig.savefig(out / "lyapunov_example.png", dpi=80)
    speeds = [float(np.sqrt(np.sum(s["velocities"][~s["is_wall"].astype(bool)] ** 2)))
              for s in rec.snapshots]
    k = int(np.argmax(speeds))
    snap = rec.snapshots[k]
    frame = plot_snapshot_panels(snap, ("speed", "lyapunov"), title=snapshot_title(snap),
                                 width_in=4.5, height_in=4.0)
    frame.savefig(out / "lyapunov_frame.png", dpi=80)
    summary = {
        "seed": args.seed, "period_s": PERIOD, "duration_s": DURATION,
        "settle_time_s": settled.time, "wall_clock_s": wall,
        "exponents_1_per_s": [float(x) for x in rec.running[-1]],
        "lambda_mean_1_per_s": float(np.nanmean(rec.lam)),
        "lambda_all_mean_1_per_s": float(np.nanmean(rec.lam_all)),
        "PR_median": float(np.nanmedian(rec.pr)),
        "avalanche_snapshot": {"time_s": snap["time"], "angle_deg": snap["angle_deg"],
                               "V_m_per_s": speeds[k], "PR": float(rec.pr[(k + 1) * sim.steps_for(SNAPSHOT_EVERY) - 1]),
                               "spearman_speed": snap.get("spearman_speed"),
                               "spearman_contacts": snap.get("spearman_contacts")},
    }
    (out / "lyapunov_example.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
