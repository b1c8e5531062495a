"""The near list of the Eq. (1) pair loops against the whole Verlet list, same process (issue 10).

    python3 benchmarks/near_list.py [--rounds 9] [--steps 4000] [--seed 0]

Settles the Table 1 drum of ``--seed``, turns it 3 s, then times ``advance`` over ``--steps``
steps from copies of that state with the near list (``near_reach`` = 0.05 skins, the default)
and with it off (``near_reach=1``: the loops visit the whole Verlet list), alternating the order
every round, for the state step, the state + tangent step, the state step with the drum at
rest (as in settling), and the Lyapunov-spectrum step (``advance_k``, 4 vectors, QR every 10
steps).  The trajectories are bitwise the same (tests/test_engine.py); only the
time differs.  Prints medians and minima in microseconds per step and the ratio near / whole.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from granchaos import Config, Simulation
from granchaos.stepping import advance, advance_k
from granchaos.lyapunov import random_tangent_set

REACHES = (1.0, 0.05)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sim = Simulation.from_seed(Config(), args.seed)
    sim.settle()
    sim.run(3.0, rotating=True)
    s, m = sim.state, sim.model
    tangent = sim.init_perturbation()
    vectors = random_tangent_set(s, np.random.default_rng(1), 4)
    cases = {"state, turning": (m.omega, False), "state + tangent, turning": (m.omega, True),
             "state, drum at rest": (0.0, False), "spectrum, 4 vectors, turning": (m.omega, None)}

    def step(omega, tan, reach, nsteps):
        state = s.copy()
        if tan is None:
            return lambda: advance_k(state, m, nsteps, omega, vectors.copy(), qr_every=10,
                                     near_reach=reach)
        tg = tangent.copy() if tan else None
        return lambda: advance(state, m, nsteps, omega, tg, near_reach=reach)
    times: dict[tuple[str, float], list[float]] = {(c, r): [] for c in cases for r in REACHES}
    for c, (omega, tan) in cases.items():  # compile and warm up, untimed
        for r in REACHES:
            step(omega, tan, r, 10)()
    for rnd in range(args.rounds):
        for c, (omega, tan) in cases.items():
            for r in (REACHES if rnd % 2 == 0 else REACHES[::-1]):
                run = step(omega, tan, r, args.steps)
                t0 = time.perf_counter()
                run()
                times[(c, r)].append((time.perf_counter() - t0) / args.steps * 1e6)
    print(f"Table 1 drum, seed {args.seed}, {s.npairs} Verlet pairs; {args.rounds} rounds of "
          f"{args.steps} steps, us/step (median, min); load {os.getloadavg()[0]:.2f}")
    print(f"{'step':28s} {'whole list':>18s} {'near list':>18s} {'near / whole':>13s}")
    for c in cases:
        whole, near = times[(c, 1.0)], times[(c, 0.05)]
        print(f"{c:28s} {statistics.median(whole):9.2f} {min(whole):8.2f} "
              f"{statistics.median(near):9.2f} {min(near):8.2f} "
              f"{statistics.median(near) / statistics.median(whole):13.3f}")


if __name__ == "__main__":
    main()
