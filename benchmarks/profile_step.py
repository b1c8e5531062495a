"""Where the time of one engine step goes (issue 10): the paper's drum, one core, medians.

    python3 benchmarks/profile_step.py [--seed 0] [--calls 2000] [--repeats 5]

Settles a Table 1 drum, rotates it 3 s, then times the whole state step and state + tangent step
(:func:`granchaos.stepping.advance`), the pair loops alone (with and without the JVP; the JVP
loop on the packed records run_steps keeps, prepared once outside the timing, where the kernels
have them), the
Verlet-list displacement test, one list rebuild, and counts rebuilds while rotating; where the
tree has the near list (issue 10), also the pair loops over it, one selection, and the whole
steps with it off (``advance(..., near_reach=1)``, the same process) and with the drum at rest
(as in settling).  Prints a table in microseconds per step with each part's share (of the
step it belongs to); see benchmarks/README.md.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from granchaos import Config, Simulation
from granchaos.stepping import advance
from granchaos.kernels.contact import accumulate_forces, accumulate_forces_jvp
from granchaos.kernels.neighbors import build_pairs, needs_rebuild

try:  # the packed per-disk records of run_steps (issue 10); older trees time the (M, 2) loop
    from granchaos.kernels.contact import (PAIR_TOKEN, accumulate_forces_jvp_packed,
                                           contact_distance_arrays, pack_disks)
except ImportError:
    accumulate_forces_jvp_packed = None
try:  # the near list of run_steps (issue 10); older trees have none
    from granchaos.kernels.contact import accumulate_forces_w
    from granchaos.kernels.neighbors import NEAR_REACH, select_near_pairs
except ImportError:
    select_near_pairs = None


def median_seconds(fn, calls: int, repeats: int) -> float:
    """Median over repeats of the time of `calls` calls of fn, per call [s]."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    sim = Simulation.from_seed(Config(), args.seed)
    t0 = time.perf_counter()
    settled = sim.settle()
    settle_wall = time.perf_counter() - t0
    sim.run(3.0, rotating=True)
    s, m = sim.state, sim.model
    tg = sim.init_perturbation()
    kn, gn, gt, mu = m.contact_params
    steps = 5000
    whole_state = median_seconds(lambda: advance(s.copy(), m, steps, m.omega), 1, args.repeats)
    whole_tan = median_seconds(lambda: advance(s.copy(), m, steps, m.omega, tg.copy()), 1,
                               args.repeats)
    f = np.zeros_like(s.pos)
    df = np.zeros_like(s.pos)
    nc = np.zeros(s.n_disks, np.int64)
    bc = np.zeros(3, np.int64)
    if select_near_pairs is None:
        pair = median_seconds(lambda: accumulate_forces(s.pos, s.vel, s.diam, s.pairs, s.npairs,
                                                        kn, gn, gt, mu, f, nc), args.calls,
                              args.repeats)
    else:  # the loop of run_steps on the whole Verlet list, contact distances computed once
        wcd, wmd = contact_distance_arrays(s.diam, s.pairs, s.npairs)
        pair = median_seconds(lambda: accumulate_forces_w(
            s.pos, s.vel, wcd, wmd, s.pairs, s.npairs, kn, gn, gt, mu, f, nc, PAIR_TOKEN),
            args.calls, args.repeats)
    if accumulate_forces_jvp_packed is None:
        pair_jvp = median_seconds(lambda: accumulate_forces_jvp(
            s.pos, s.vel, tg.dpos, tg.dvel, s.diam, s.pairs, s.npairs, kn, gn, gt, mu, f, df, nc,
            bc), args.calls, args.repeats)
    else:  # the loop as run_steps calls it, on records packed once
        q = np.empty((s.n_disks, 8))
        pack_disks(s.pos, s.vel, tg.dpos, tg.dvel, q)
        cd, md = contact_distance_arrays(s.diam, s.pairs, s.npairs)
        g = np.zeros((s.n_disks, 4))
        pair_jvp = median_seconds(lambda: accumulate_forces_jvp_packed(
            q, cd, md, s.pairs, s.npairs, kn, gn, gt, mu, g, nc, bc, PAIR_TOKEN),
            args.calls, args.repeats)
    check = median_seconds(lambda: needs_rebuild(s.pos, s.pos_at_build, m.skin), args.calls,
                           args.repeats)
    rebuild = median_seconds(lambda: build_pairs(s.pos, s.diam, s.is_wall, m.skin, s.pairs),
                             max(args.calls // 10, 1), args.repeats)
    probe = s.copy()
    probe.n_rebuilds = 0
    advance(probe, m, 25_000, m.omega)
    near_rows = []
    if select_near_pairs is not None:
        near = np.empty_like(s.pairs)
        ncd, nmd = np.zeros(len(near)), np.zeros(len(near))
        reach = NEAR_REACH * m.skin
        nnear = select_near_pairs(s.pos, s.diam, s.pairs, s.npairs, reach, near, ncd, nmd)
        select = median_seconds(lambda: select_near_pairs(s.pos, s.diam, s.pairs, s.npairs, reach,
                                                          near, ncd, nmd), args.calls, args.repeats)
        near_pair = median_seconds(lambda: accumulate_forces_w(
            s.pos, s.vel, ncd, nmd, near, nnear, kn, gn, gt, mu, f, nc, PAIR_TOKEN), args.calls,
            args.repeats)
        near_jvp = median_seconds(lambda: accumulate_forces_jvp_packed(
            q, ncd, nmd, near, nnear, kn, gn, gt, mu, g, nc, bc, PAIR_TOKEN), args.calls,
            args.repeats)
        wide_state = median_seconds(lambda: advance(s.copy(), m, steps, m.omega, near_reach=1.0),
                                    1, args.repeats)
        wide_tan = median_seconds(lambda: advance(s.copy(), m, steps, m.omega, tg.copy(),
                                                  near_reach=1.0), 1, args.repeats)
        rest = median_seconds(lambda: advance(s.copy(), m, steps, 0.0), 1, args.repeats)
        wide_rest = median_seconds(lambda: advance(s.copy(), m, steps, 0.0, near_reach=1.0), 1,
                                   args.repeats)
        near_rows = [
            (f"  pair loop over the near list ({nnear} pairs, as run_steps)", near_pair,
             whole_state / steps),
            ("  pair loop with JVP over the near list", near_jvp, whole_tan / steps),
            ("  near-list selection (each; not amortised)", select, whole_state / steps),
            ("state step, near list off (advance near_reach=1)", wide_state / steps,
             whole_state / steps),
            ("state + tangent step, near list off", wide_tan / steps, whole_tan / steps),
            ("state step, drum at rest (omega = 0, as settling)", rest / steps, rest / steps),
            ("state step, drum at rest, near list off", wide_rest / steps, rest / steps)]
    us = 1e6
    print(f"drum: {s.n_disks} disks, {s.npairs} Verlet pairs, settle {settled.steps} steps "
          f"({settled.time:.2f} s simulated) in {settle_wall:.2f} s wall (incl. compile if cold), "
          f"{s.n_rebuilds} rebuilds")
    print(f"{'part':70s} {'us/step':>9s} {'share':>7s}")
    rows = [("state step (advance)", whole_state / steps, whole_state / steps),
            (f"  pair loop over the Verlet list ({s.npairs} pairs)", pair, whole_state / steps),
            ("  displacement test (needs_rebuild, standalone)", check, whole_state / steps),
            ("state + tangent step (advance)", whole_tan / steps, whole_tan / steps),
            ("  pair loop with JVP over the Verlet list", pair_jvp, whole_tan / steps),
            (f"list rebuilds amortised ({probe.n_rebuilds} per 25,000 rotating steps, "
             f"{rebuild * us:.0f} us each)", rebuild * probe.n_rebuilds / 25_000,
             whole_state / steps)] + near_rows
    for name, value, whole in rows:
        print(f"{name:70s} {value * us:9.2f} {100 * value / whole:6.1f}%")


if __name__ == "__main__":
    main()
