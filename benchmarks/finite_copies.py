"""Cost of the finite-perturbation study's copies (issue 26 item 3): the Table 1 drum with the
study's copies, 8 epsilons x (n = 10, 100) steps, ridden on the reference for --steps steps.

    python3 benchmarks/finite_copies.py [--steps 2000] [--repeats 3] [--seed 0] [--json out.json]

The drum is filled and settled from --seed (Eq. (1)), its tangent set, turned 0.1 s; then each
repeat rides fresh copies (granchaos.finite_lyapunov.FinitePerturbations) for --steps steps
while the drum turns, and the plain reference run of the same steps (tangent on) is timed beside
it.  Printed: ms per 100 steps of both, their ratio (the copies' cost in reference runs), medians
over the repeats.  To compare two trees, run it with PYTHONPATH=/other/tree/src in alternating
processes.
"""
from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from _timing import cpu_name, numba_target, write_json
from granchaos import Config, Simulation
from granchaos.finite_lyapunov import FinitePerturbations

EPSILONS = [10.0 ** -k for k in range(10, 2, -1)]
EVERY = [10, 100]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    sim = Simulation.from_seed(Config(), a.seed)
    sim.settle()
    sim.init_perturbation()
    sim.run(0.1)
    riders, plain = [], []
    for _ in range(a.repeats):
        ref = copy.deepcopy(sim)
        t0 = time.perf_counter()
        ref.run(steps=a.steps)
        plain.append(time.perf_counter() - t0)
        ride = copy.deepcopy(sim)
        fp = FinitePerturbations(ride, EPSILONS, EVERY)
        t0 = time.perf_counter()
        fp.run(a.steps)
        riders.append(time.perf_counter() - t0)
    per = 100.0 / a.steps * 1e3
    med_r, med_p = float(np.median(riders)) * per, float(np.median(plain)) * per
    print(f"CPU {cpu_name()}; Numba target {numba_target()}")
    print(f"reference alone: {med_p:.1f} ms per 100 steps; with 16 copies: {med_r:.1f} ms; "
          f"ratio {med_r / med_p:.2f}")
    if a.json:
        write_json(a.json, {"steps": a.steps, "repeats": a.repeats, "with_copies_s": riders,
                            "plain_s": plain, "ms_per_100_steps": [med_r, med_p]})


if __name__ == "__main__":
    main()
