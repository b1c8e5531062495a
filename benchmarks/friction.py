"""Cost per step of static friction and rotation (issue 12): granchaos against its own Eq. (1)
engine and against LAMMPS running the same model on the same drum, one core.

    python3 benchmarks/friction.py [--steps 2000] [--repeats 3] [--seed 0] [--json out.json]

The Table 1 drum (736 mobile + 150 wall disks) is filled and settled once by granchaos with Eq. (1)
(the viscous model); every model then starts from that same configuration (history zero, spins
zero, walls spinning with the drum when disks rotate), turns for 0.2 s, and is timed while the drum
turns: granchaos state, granchaos state + tangent (lambda every step), and LAMMPS with the
matching input (``tangential linear_history`` / ``linear_nohistory``, ``fix nve`` or
``fix nve/sphere disc``; walls by ``fix move variable``).  Timings are interleaved over the
repeats; medians (and, on a loaded machine the more robust, minima) are printed with the ratios
to the viscous model.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from granchaos import Config, Simulation  # noqa: E402
from granchaos.config import ModelParams  # noqa: E402
from granchaos.stepping import advance, refresh_forces  # noqa: E402

from peers import lammps as lmp  # noqa: E402

OPTIONS = {  # name: (friction, rotation)
    "viscous (Eq. 1)": ("viscous", False),
    "spring": ("spring", False),
    "viscous + rotation": ("viscous", True),
    "spring + rotation": ("spring", True),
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


def time_granchaos(sim: Simulation, steps: int, tangent: bool) -> float:
    state = sim.state.copy()
    tg = Simulation(sim.config, state, sim.seed).init_perturbation() if tangent else None
    t0 = time.perf_counter()
    advance(state, sim.model, steps, sim.model.omega, tg)
    return (time.perf_counter() - t0) / steps


def time_lammps(sim: Simulation, steps: int, friction: str, rotation: bool) -> float:
    m = sim.model
    s = sim.state
    masses = np.where(s.is_wall == 1, 1.0, 1.0 / np.where(s.inv_mass > 0, s.inv_mass, 1.0))
    line = lmp.pair_coeff_line_friction(m.kn, m.gamma_n, m.gamma_t, m.mu, friction, m.kt)
    res = lmp.lammps_timing(s.pos, s.vel, s.diam, masses, s.is_wall.astype(bool), m.kn,
                            m.gamma_n, m.gamma_t, m.mu, m.dt, steps, m.gravity, s.center,
                            m.omega, m.skin, warmup=max(200, steps // 5), pair_line=line,
                            rotation=rotation, spins=s.spin if rotation else None)
    return res["per_step"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)

    settled = Simulation.from_seed(Config(), a.seed)
    settled.settle()
    sims = {name: start(settled, *opt) for name, opt in OPTIONS.items()}
    for sim in sims.values():  # compile
        time_granchaos(sim, 20, False)
        time_granchaos(sim, 20, True)
    have_lmp = lmp.lmp_available()
    times = {name: {"state": [], "tangent": [], "lammps": []} for name in OPTIONS}
    for _ in range(a.repeats):
        for name, (friction, rotation) in OPTIONS.items():
            t = times[name]
            t["state"].append(time_granchaos(sims[name], a.steps, False))
            t["tangent"].append(time_granchaos(sims[name], a.steps, True))
            if have_lmp:
                t["lammps"].append(time_lammps(sims[name], a.steps, friction, rotation))
    stats = {"median": statistics.median, "min": min}
    result = {}
    for label, fn in stats.items():
        tab = {name: {k: (fn(v) * 1e6 if v else float("nan")) for k, v in t.items()}
               for name, t in times.items()}
        result[label] = tab
        base = tab["viscous (Eq. 1)"]
        print(f"drum: {settled.state.n_mobile} mobile + "
              f"{settled.state.n_disks - settled.state.n_mobile} wall disks, rotating; {a.steps} "
              f"steps x {a.repeats} repeats ({label}s, one core), us/step")
        print(f"{'model':22s} {'state':>8s} {'tangent':>8s} {'LAMMPS':>8s} {'state/visc':>11s} "
              f"{'tang/visc':>10s} {'state/LAMMPS':>13s} {'tang/LAMMPS':>12s}")
        for name, r in tab.items():
            print(f"{name:22s} {r['state']:8.2f} {r['tangent']:8.2f} {r['lammps']:8.2f} "
                  f"{r['state'] / base['state']:11.2f} {r['tangent'] / base['tangent']:10.2f} "
                  f"{r['state'] / r['lammps']:13.2f} {r['tangent'] / r['lammps']:12.2f}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"steps": a.steps, "repeats": a.repeats, "us_per_step": result}, fh,
                      indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
