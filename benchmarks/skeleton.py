"""Cost per step of every model on the step loops, against the Eq. (1) step, in one process
(issue 24 item 1).

    python3 benchmarks/skeleton.py [--steps 2000] [--repeats 5] [--seed 0] [--cases eq1]
                                   [--json out.json]

The Table 1 drum (736 mobile + 150 wall disks) is filled and settled from --seed with Eq. (1);
each model starts from that configuration (history zero, spins zero), turns for 0.2 s and is
then timed while the drum turns, state alone and state + tangent (lambda every step):
Eq. (1) (``advance``), the spectrum with k = 1 (``advance_k``, QR every step; and the K-vector
kernel ``run_steps_k`` called directly with K = 1, the route advance_k took before), spring
friction, and spring + rotation.  Timings are interleaved over the repeats; medians and minima
(us/step) are printed and written with the ratios of the issue's targets:

    spectrum k = 1 / Eq. (1) one vector <= 1.1
    spring / Eq. (1) <= 1.6, spring + rotation / Eq. (1) <= 2   (state alone and with tangent)

--cases eq1 times the Eq. (1) cases only (to compare a tree with another one in alternating
processes: ``PYTHONPATH=/other/tree/src python3 benchmarks/skeleton.py --cases eq1``).  The
JSON records the CPU (/proc/cpuinfo), Numba's target (NUMBA_CPU_NAME, NUMBA_CPU_FEATURES) and
the git commit of the package timed.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from _timing import cpu_name, interleaved_times, numba_target, write_json
from granchaos import Config, Simulation
from granchaos.config import ModelParams
from granchaos.stepping import (SpectrumStepRecord, advance, advance_k, packed_params,
                                refresh_forces, run_k_vectors, si_metric)
from granchaos.lyapunov import random_tangent_set

MODELS = {"eq1": ("viscous", False), "spring": ("spring", False),
          "spring+rot": ("spring", True)}
TARGETS = {  # ratio name: (numerator case, denominator case, bound)
    "k1 / eq1 tangent": ("k1 advance_k", "eq1 tangent", 1.1),
    "k1 run_steps_k / eq1 tangent": ("k1 run_steps_k", "eq1 tangent", None),
    "spring state / eq1 state": ("spring state", "eq1 state", 1.6),
    "spring tangent / eq1 tangent": ("spring tangent", "eq1 tangent", 1.6),
    "spring+rot state / eq1 state": ("spring+rot state", "eq1 state", 2.0),
    "spring+rot tangent / eq1 tangent": ("spring+rot tangent", "eq1 tangent", 2.0),
}


def start(settled: Simulation, friction: str, rotation: bool) -> Simulation:
    """The settled drum under another model, turned 0.2 s."""
    cfg = Config(model=ModelParams(friction=friction, rotation=rotation))
    state = settled.state.copy()
    state.spin = state.torque = state.history = None
    sim = Simulation(cfg, state, settled.seed)
    refresh_forces(sim.state, sim.model)
    sim.run(0.2, rotating=True)
    return sim


def run_steps_k_direct(state, model, nsteps, tangents) -> None:
    """The K-vector kernel with QR every step, as advance_k called it for every K before K = 1
    moved to the one-vector loop (state and tangents updated in place)."""
    k = tangents.k
    out = SpectrumStepRecord.empty(nsteps, local=np.empty((nsteps, k)))
    run_k_vectors(state, packed_params(model), nsteps, tangents, 1, out, si_metric(model))


def cases(settled: Simulation, which: str, steps: int) -> dict:
    """name -> function of nothing that runs `steps` steps from a copy of its model's state."""
    sims = {name: start(settled, *opt) for name, opt in MODELS.items()
            if which == "all" or name == "eq1"}
    out = {}
    for name, sim in sims.items():
        m = sim.model
        tangent = sim.init_perturbation()
        out[f"{name} state"] = (lambda sim=sim, m=m: advance(sim.state.copy(), m, steps,
                                                              m.omega))
        out[f"{name} tangent"] = (lambda sim=sim, m=m, t=tangent:
                                  advance(sim.state.copy(), m, steps, m.omega, t.copy()))
    eq1 = sims["eq1"]
    one = random_tangent_set(eq1.state, np.random.default_rng(1), 1)
    out["k1 advance_k"] = lambda: advance_k(eq1.state.copy(), eq1.model, steps, eq1.model.omega,
                                            one.copy())
    out["k1 run_steps_k"] = lambda: run_steps_k_direct(eq1.state.copy(), eq1.model, steps,
                                                       one.copy())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", choices=("all", "eq1"), default="all")
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)
    settled = Simulation.from_seed(Config(), a.seed)
    settled.settle()
    fns = cases(settled, a.cases, a.steps)
    times, med, low = interleaved_times(fns, a.repeats, a.steps)
    ratios = {}
    for label, (num, den, bound) in TARGETS.items():
        if num in med and den in med:
            ratios[label] = {"median": med[num] / med[den], "min": low[num] / low[den],
                             "target": bound}
    target = numba_target()
    print(f"{cpu_name()}, Numba target {target}; {a.steps} steps x {a.repeats} interleaved "
          f"repeats, {settled.state.n_mobile} mobile disks, drum turning")
    print(f"{'case':22s} {'median us/step':>15s} {'min us/step':>12s}")
    for name in fns:
        print(f"{name:22s} {med[name]:15.1f} {low[name]:12.1f}")
    for label, r in ratios.items():
        bound = "" if r["target"] is None else f"  (target <= {r['target']})"
        print(f"{label:34s} median {r['median']:5.2f}  min {r['min']:5.2f}{bound}")
    write_json(a.json, {"steps": a.steps, "repeats": a.repeats, "median_us": med, "min_us": low,
                        "ratios": ratios, "times_us": times})
    return 0


if __name__ == "__main__":
    sys.exit(main())
