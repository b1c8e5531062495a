"""Lyapunov spectrum benchmark: cost per step against the number k of tangent vectors.

    python3 benchmarks/spectrum.py [--state SETTLED.h5] [--steps 2000] [--repeats 7] [--qr-every 1]
                                   [--json out.json] [--profile]

A Table 1 drum (736 mobile + 150 wall disks; filled and settled from seed 0 unless --state gives
a state saved by ``granchaos settle``), rotated 0.2 s, is timed while the drum turns: the state
alone (``advance``, no tangent), the paper's one vector (``advance``: run_steps with lambda, PR,
lambda_all, lambda_si) and k = 1, 2, 4, 8 vectors with QR every step (``advance_k``).  The
timings are interleaved over the repeats; medians and minima are printed (the machine is shared).
--profile adds, for each k, the same run without any QR (the QR share is the difference) and the
pair loop alone (state forces; one vector's JVP; k vectors in the k-vector kernel's layout).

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
from granchaos.stepping import advance, advance_k
from granchaos.formats.run_file import load_state
from granchaos.kernels.contact import accumulate_forces, accumulate_forces_jvp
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
    ap.add_argument("--profile", action="store_true",
                    help="also time each k without QR, and the pair loops alone")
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
        if args.profile:  # no QR within the run
            cases[f"k = {k}, no QR"] = lambda s, k=k: advance_k(s, m, n, omega, sets[k].copy(),
                                                                n + 1)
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
        k = 1 if name.startswith("one") else (int(name.split()[2].rstrip(","))
                                              if name.startswith("k") else 0)
        per_med = (med[name] - base_med) / (k * base_med) if k else float("nan")
        per_min = (low[name] - base_min) / (k * base_min) if k else float("nan")
        print(f"{name:28s} {med[name]:15.1f} {low[name]:12.1f} {med[name] / base_med:13.2f} "
              f"{per_med:17.2f} {per_min:17.2f}")
    if args.profile:
        out["qr_share_us"] = {k: med[f"k = {k} (advance_k)"] - med[f"k = {k}, no QR"] for k in KS}
        out["pair_loop_us"] = pair_loops(sim, args.repeats)
        print(f"QR share (median with QR - median without, us/step): "
              + ", ".join(f"k = {k}: {v:.1f}" for k, v in out["qr_share_us"].items()))
        print("pair loop alone (us/call, median): "
              + ", ".join(f"{k}: {v:.1f}" for k, v in out["pair_loop_us"].items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


def pair_loops(sim, repeats: int, calls: int = 300) -> dict[str, float]:
    """Median time of one pair-loop call [us]: state forces, one vector's JVP, k vectors."""
    try:
        from granchaos.kernels.spectrum import accumulate_forces_lanes, lanes_per_row, token_for
    except ImportError:  # the kernel before the (M, 2, L) layout: k-vector pair loops not timed
        accumulate_forces_lanes = None

    st, (kn, gn, gt, mu) = sim.state, sim.model.contact_params
    rng = np.random.default_rng(2)
    shape = st.pos.shape
    f, nc, branches = np.zeros(shape), np.zeros(st.n_disks, np.int64), np.zeros(3, np.int64)
    dp, dv, df = rng.standard_normal(shape), rng.standard_normal(shape), np.zeros(shape)
    fns = {"state": lambda: accumulate_forces(st.pos, st.vel, st.diam, st.pairs, st.npairs, kn,
                                              gn, gt, mu, f, nc),
           "one vector (JVP)": lambda: accumulate_forces_jvp(st.pos, st.vel, dp, dv, st.diam,
                                                             st.pairs, st.npairs, kn, gn, gt, mu,
                                                             f, df, nc, branches)}
    try:  # run_steps' JVP loop on its packed records (issue 10), prepared once outside the timing
        from granchaos.kernels.contact import (PAIR_TOKEN, accumulate_forces_jvp_packed,
                                               contact_distance_arrays, pack_disks)
    except ImportError:
        pass
    else:
        q = np.empty((st.n_disks, 8))
        pack_disks(st.pos, st.vel, dp, dv, q)
        cd, md = contact_distance_arrays(st.diam, st.pairs, st.npairs)
        g = np.zeros((st.n_disks, 4))
        fns["one vector (JVP)"] = lambda: accumulate_forces_jvp_packed(
            q, cd, md, st.pairs, st.npairs, kn, gn, gt, mu, g, nc, branches, PAIR_TOKEN)
    for k in KS if accumulate_forces_lanes else ():
        a = [rng.standard_normal(dp.size * lanes_per_row(k)) for _ in range(3)]
        fns[f"k = {k}"] = lambda a=a, t=token_for(k): accumulate_forces_lanes(
            st.pos, st.vel, *a, t, st.diam, st.pairs, st.npairs, kn, gn, gt, mu, f, nc)
    out = {}
    for name, fn in fns.items():
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            times.append((time.perf_counter() - t0) / calls * 1e6)
        out[name] = statistics.median(times)
    return out


if __name__ == "__main__":
    main()
