"""Where the spring step's time goes beyond the Eq. (1) step (issue 24 item 1): one process.

    python3 benchmarks/profile_spring.py [--seed 0] [--calls 1000] [--repeats 5]

The Table 1 drum settled from --seed (Eq. (1)), then each model started from it and turned
0.2 s, as benchmarks/skeleton.py does.  Times (us per step or per call, medians over repeats):
the whole step (`advance`, 2000 steps) of Eq. (1) and spring, state and state + tangent; the
pair loops alone as the run loops call them, on the same configuration (the spring lanes loops
over the spring near list, the Eq. (1) SIMD loops over the Eq. (1) near list, the JVP one on
packed records); the step without its pair loop (step minus pair loop).  Each spring pair-loop
call starts from a copy of the history (restored outside the loop's arithmetic, inside the
timing: a copy of (P, 2) floats); the pair loops are called from a compiled loop, so
the Python call overhead of a kernel with 13-22 arguments is not counted.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from numba import njit

from granchaos import Config, Simulation
from granchaos.stepping import advance, frictional_params
from granchaos.kernels import frictional as fr
from granchaos.kernels.contact import PAIR_TOKEN, accumulate_forces_jvp_packed, \
    accumulate_forces_w, pack_disks
from granchaos.kernels.frictional_lanes import (accumulate_spring_jvp_lanes,
                                                accumulate_spring_lanes, pair_radii,
                                                select_near_indices)
from granchaos.kernels.neighbors import NEAR_REACH, select_near_pairs

from skeleton import start


def per_call(fn, calls: int):
    """(fn, calls): one timed case, fn doing `calls` steps or calls."""
    return fn, calls


def interleaved(cases: list, repeats: int) -> dict:
    """name -> (median, min) over repeats of the time per step or call [s]; the cases are
    timed in turn within each repeat, so a change of the machine's load hits them alike."""
    for _, (fn, _) in cases:
        fn()
    times = {name: [] for name, _ in cases}
    for _ in range(repeats):
        for name, (fn, calls) in cases:
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) / calls)
    return {name: (statistics.median(t), min(t)) for name, t in times.items()}


@njit
def radii(diam, pairs, sel, nsel):
    rad_i = np.empty(pairs.shape[0])
    rad_j = np.empty(pairs.shape[0])
    pair_radii(diam, pairs, sel, nsel, rad_i, rad_j)
    return rad_i, rad_j


@njit
def repeat_eq1(n, pos, vel, cd, md, near, nnear, kn, gn, gt, mu, f, nc):
    for _ in range(n):
        accumulate_forces_w(pos, vel, cd, md, near, nnear, kn, gn, gt, mu, f, nc, PAIR_TOKEN)


@njit
def repeat_eq1_jvp(n, q, cd, md, near, nnear, kn, gn, gt, mu, g, nc, bc):
    for _ in range(n):
        accumulate_forces_jvp_packed(q, cd, md, near, nnear, kn, gn, gt, mu, g, nc, bc,
                                     PAIR_TOKEN)


@njit
def repeat_spring(n, pos, vel, omg, diam, pairs, sel, nsel, hist0, hist, law, f, tq, nc, bc):
    rad_i, rad_j = radii(diam, pairs, sel, nsel)
    for _ in range(n):
        hist[:] = hist0
        accumulate_spring_lanes(pos, vel, omg, diam, pairs, sel, nsel, rad_i, rad_j, hist, law,
                                f, tq, nc, bc)


@njit
def repeat_spring_jvp(n, pos, vel, omg, dpos, dvel, domg, diam, pairs, sel, nsel, hist0, hist,
                      dh0, dh, law, f, tq, df, dtq, nc, bc):
    rad_i, rad_j = radii(diam, pairs, sel, nsel)
    for _ in range(n):
        hist[:] = hist0
        dh[:] = dh0
        accumulate_spring_jvp_lanes(pos, vel, omg, dpos, dvel, domg, diam, pairs, sel, nsel,
                                    rad_i, rad_j, hist, dh, law, f, tq, df, dtq, nc, bc)


@njit
def repeat_copy(n, hist0, hist):
    for _ in range(n):
        hist[:] = hist0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--rotation", action="store_true", help="spring + rotation")
    a = ap.parse_args()
    settled = Simulation.from_seed(Config(), a.seed)
    settled.settle()
    eq1 = start(settled, "viscous", False)
    spr = start(settled, "spring", a.rotation)
    steps = 2000
    rows = []
    for name, sim in (("eq1", eq1), ("spring", spr)):
        tg = sim.init_perturbation()
        rows.append((f"{name} state step", per_call(
            lambda sim=sim: advance(sim.state.copy(), sim.model, steps, sim.model.omega),
            steps)))
        rows.append((f"{name} state + tangent step", per_call(
            lambda sim=sim, tg=tg: advance(sim.state.copy(), sim.model, steps, sim.model.omega,
                                           tg.copy()), steps)))
    # Eq. (1) pair loops over its near list
    s, m = eq1.state, eq1.model
    kn, gn, gt, mu = m.contact_params
    near = np.empty_like(s.pairs)
    cd, md = np.zeros(len(near)), np.zeros(len(near))
    nnear = select_near_pairs(s.pos, s.diam, s.pairs, s.npairs, NEAR_REACH * m.skin, near, cd, md)
    f = np.zeros_like(s.pos)
    nc = np.zeros(s.n_disks, np.int64)
    bc = np.zeros(3, np.int64)
    tg = eq1.init_perturbation()
    q = np.empty((s.n_disks, 8))
    pack_disks(s.pos, s.vel, tg.dpos, tg.dvel, q)
    g = np.zeros((s.n_disks, 4))
    n = a.calls
    rows.append((f"eq1 pair loop, near list ({nnear} of {s.npairs} pairs)", per_call(
        lambda: repeat_eq1(n, s.pos, s.vel, cd, md, near, nnear, kn, gn, gt, mu, f, nc), n)))
    rows.append(("eq1 pair loop with JVP, packed records", per_call(
        lambda: repeat_eq1_jvp(n, q, cd, md, near, nnear, kn, gn, gt, mu, g, nc, bc), n)))
    # spring pair loops over the spring near list
    s, m = spr.state, spr.model
    prm = frictional_params(m)
    law = (prm[fr.P_KN], prm[fr.P_GN], prm[fr.P_GT], prm[fr.P_MU], prm[fr.P_KT], prm[fr.P_DT])
    tg = spr.init_perturbation()
    hist0 = s.history[: s.npairs].copy()  # the pairs in use: the copy per call stays small
    dh0 = tg.dhistory[: s.npairs].copy()
    hist = hist0.copy()
    dh = dh0.copy()
    sel = np.empty(s.pairs.shape[0], np.int64)
    nsel = select_near_indices(s.pos, s.diam, s.pairs, s.npairs, prm[fr.P_NEAR] * m.skin, sel,
                               hist0, dh0, True)
    tq = np.zeros(s.n_disks)
    df = np.zeros_like(s.pos)
    dtq = np.zeros(s.n_disks)

    rows.append((f"spring pair loop, near list ({nsel} of {s.npairs} pairs)", per_call(
        lambda: repeat_spring(n, s.pos, s.vel, s.spin, s.diam, s.pairs, sel, nsel, hist0, hist,
                              law, f, tq, nc, bc), n)))
    rows.append(("spring pair loop with JVP", per_call(
        lambda: repeat_spring_jvp(n, s.pos, s.vel, s.spin, tg.dpos, tg.dvel, tg.dspin, s.diam,
                                  s.pairs, sel, nsel, hist0, hist, dh0, dh, law, f, tq, df, dtq,
                                  nc, bc), n)))
    rows.append(("  (history copy alone, inside both)", per_call(
        lambda: repeat_copy(n, hist0, hist), n)))
    repeat_spring(1, s.pos, s.vel, s.spin, s.diam, s.pairs, sel, nsel, hist0, hist, law, f, tq,
                  nc, bc)
    print(f"spring branches (open, stick, slip) over the near list: {tuple(bc)}")
    res = interleaved(rows, a.repeats)
    print(f"{'part':60s} {'median':>8s} {'min':>8s}  (us)")
    for k, (med, low) in res.items():
        print(f"{k:60s} {med * 1e6:8.1f} {low * 1e6:8.1f}")
    names = list(res)
    for step, loop in ((0, 4), (1, 5), (2, 6), (3, 7)):
        med = res[names[step]][0] - res[names[loop]][0]
        low = res[names[step]][1] - res[names[loop]][1]
        print(f"{names[step] + ' without its pair loop':60s} {med * 1e6:8.1f} {low * 1e6:8.1f}")


if __name__ == "__main__":
    main()
