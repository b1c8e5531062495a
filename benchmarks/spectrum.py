"""Lyapunov spectrum benchmark: cost per step against the number k of tangent vectors.

    python3 benchmarks/spectrum.py [--state SETTLED.h5] [--steps 2000] [--repeats 7] [--qr-every 1]
                                   [--json out.json]

A Table 1 drum (736 mobile + 150 wall disks; filled and settled from seed 0 unless --state gives
a state saved by ``granchaos settle``), rotated 0.2 s, is timed while the drum turns: the state
alone (``advance``, no tangent), the paper's one vector (``advance``: run_steps with lambda, PR,
lambda_all, lambda_si) and k = 1, 2, 4, 8 vectors with QR every step (``advance_k``).  The
timings are interleaved over the repeats; medians and minima are printed (the machine is shared).

Target (issue 11): each extra vector costs <= 0.8 of a state step, i.e.
(t_k - t_state) / (k t_state) <= 0.8.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from granchaos import Config, Simulation
from granchaos.integrate import advance, advance_k
from granchaos.io import load_state
from granchaos.lyapunov import random_tangent_set

KS = (1, 2, 4, 8)


def drum(path: str | None) -> Simulation:
    if path:
        sim = load_state(path)
    else:
        sim = Simulation.from_seed(Config(), 0)
        sim.settle()
    sim.init_perturbation()
    advance(sim.state, sim.model, sim.steps_for(0.2), sim.model.omega, sim.tangent)
    return sim


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--state", default=None)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None)
    ap.add_argument("--qr-every", type=int, default=1, help="steps between QRs (default 1)")
    args = ap.parse_args()
    sim = drum(args.state)
    m, omega, n = sim.model, sim.model.omega, args.steps
    rng = np.random.default_rng(1)
    sets = {k: random_tangent_set(sim.state, rng, k) for k in KS}
    cases = {"state": lambda s: advance(s, m, n, omega),
             "one vector (run_steps)": lambda s: advance(s, m, n, omega, sim.tangent.copy())}
    for k in KS:
        cases[f"k = {k} (advance_k)"] = lambda s, k=k: advance_k(s, m, n, omega, sets[k].copy(),
                                                                 args.qr_every)
    for fn in cases.values():  # compile and warm up
        fn(sim.state.copy())
    times = {name: [] for name in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            s = sim.state.copy()
            times[name].append(timed(lambda: fn(s)) / n * 1e6)
    med = {name: statistics.median(t) for name, t in times.items()}
    low = {name: min(t) for name, t in times.items()}
    base_med, base_min = med["state"], low["state"]
    print(f"{n} steps x {args.repeats} interleaved repeats, {sim.state.n_mobile} mobile disks, "
          f"QR every {args.qr_every} steps")
    print(f"{'case':28s} {'median us/step':>15s} {'min us/step':>12s} {'/state (med)':>13s} "
          f"{'per vector (med)':>17s} {'per vector (min)':>17s}")
    out = {"steps": n, "repeats": args.repeats, "qr_every": args.qr_every, "median_us": med,
           "min_us": low}
    for name in cases:
        k = 1 if name.startswith("one") else (int(name.split()[2]) if name.startswith("k") else 0)
        per_med = (med[name] - base_med) / (k * base_med) if k else float("nan")
        per_min = (low[name] - base_min) / (k * base_min) if k else float("nan")
        print(f"{name:28s} {med[name]:15.1f} {low[name]:12.1f} {med[name] / base_med:13.2f} "
              f"{per_med:17.2f} {per_min:17.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
