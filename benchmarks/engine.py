"""Engine benchmark: granchaos (state, state + tangent) against LAMMPS on the paper's drum, one core.

    python3 benchmarks/engine.py [--steps 5000] [--repeats 5] [--seed 0] [--json out.json]

A Table 1 drum (736 mobile + 150 wall disks) is filled and settled by granchaos, rotated 0.5 s, and
then timed while the drum turns, with the same configuration, dt and skin given to LAMMPS
(`pair_style granular`, `fix nve`, walls moved by `fix move variable`).  The three timings are
interleaved over the repeats and medians are reported, with the ratios the issues set as targets:

    granchaos state / LAMMPS          <= 0.25   (issue 2)
    granchaos state+tangent / state   <= 2      (issue 3)
    granchaos state+tangent / LAMMPS  <= 0.5    (issue 3)

It also measures the Numba compile time cold (empty cache) and the start-up with a warm cache
(process start -> first step done), each in a fresh Python process.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from _timing import write_json  # noqa: E402
from granchaos import Config, Simulation  # noqa: E402
from granchaos.stepping import advance  # noqa: E402

from peers import lammps as lmp  # noqa: E402

START_SCRIPT = """
import time; t0 = time.perf_counter()
from granchaos import Config, Simulation
sim = Simulation.from_seed(Config(), 0)
sim.init_perturbation()
sim.run(steps=2, rotating=True)
sim.tangent = None
sim.run(steps=2, rotating=True)
print(time.perf_counter() - t0)
"""


def time_start(cache_dir: str) -> float:
    """Seconds from process start to two finished steps (state and tangent), given a cache dir."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", START_SCRIPT], env=env, capture_output=True,
                   text=True, check=True)
    return time.perf_counter() - t0


def settled_drum(seed: int) -> Simulation:
    sim = Simulation.from_seed(Config(), seed)
    sim.settle()
    sim.run(0.5, rotating=True)
    return sim


def time_granchaos(sim: Simulation, steps: int, tangent: bool) -> float:
    """Seconds per step of `steps` rotating steps on a copy of the drum."""
    state = sim.state.copy()
    tg = None
    if tangent:
        sim2 = Simulation(sim.config, state, sim.seed)
        tg = sim2.init_perturbation()
    t0 = time.perf_counter()
    advance(state, sim.model, steps, sim.model.omega, tg)
    return (time.perf_counter() - t0) / steps


def time_lammps(sim: Simulation, steps: int) -> dict:
    m = sim.model
    s = sim.state
    masses = np.where(s.is_wall == 1, 1.0, 1.0 / np.where(s.inv_mass > 0, s.inv_mass, 1.0))
    return lmp.lammps_timing(s.pos, s.vel, s.diam, masses, s.is_wall.astype(bool), m.kn,
                             m.gamma_n, m.gamma_t, m.mu, m.dt, steps, m.gravity, s.center,
                             m.omega, m.skin, warmup=max(500, steps // 5))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as cache:
        cold = time_start(cache)
        cached = statistics.median(time_start(cache) for _ in range(3))

    sim = settled_drum(a.seed)
    time_granchaos(sim, 200, False)
    time_granchaos(sim, 200, True)
    state_t, tangent_t, lammps_t, lammps_pair = [], [], [], []
    have_lmp = lmp.lmp_available()
    for _ in range(a.repeats):
        state_t.append(time_granchaos(sim, a.steps, False))
        tangent_t.append(time_granchaos(sim, a.steps, True))
        if have_lmp:
            res = time_lammps(sim, a.steps)
            lammps_t.append(res["per_step"])
            lammps_pair.append(res["sections"].get("Pair", float("nan")))
    n_mobile = sim.state.n_mobile
    med = statistics.median
    res = {
        "n_mobile": n_mobile, "n_wall": sim.state.n_disks - n_mobile, "steps": a.steps,
        "repeats": a.repeats, "pairs_in_list": int(sim.state.npairs),
        "granchaos_state_us": med(state_t) * 1e6,
        "granchaos_tangent_us": med(tangent_t) * 1e6,
        "compile_cold_s": cold, "start_cached_s": cached,
    }
    res["granchaos_state_ns_per_disk"] = res["granchaos_state_us"] * 1e3 / n_mobile
    res["granchaos_tangent_ns_per_disk"] = res["granchaos_tangent_us"] * 1e3 / n_mobile
    res["tangent_over_state"] = res["granchaos_tangent_us"] / res["granchaos_state_us"]
    if lammps_t:
        res["lammps_us"] = med(lammps_t) * 1e6
        res["lammps_pair_us"] = med(lammps_pair) * 1e6
        res["lammps_ns_per_disk"] = res["lammps_us"] * 1e3 / n_mobile
        res["state_over_lammps"] = res["granchaos_state_us"] / res["lammps_us"]
        res["tangent_over_lammps"] = res["granchaos_tangent_us"] / res["lammps_us"]

    print(f"drum: {n_mobile} mobile + {res['n_wall']} wall disks, rotating; "
          f"{a.steps} steps x {a.repeats} repeats (medians, one core)")
    print(f"{'engine':28s} {'us/step':>9s} {'ns/disk-step':>13s}")
    print(f"{'granchaos state':28s} {res['granchaos_state_us']:9.2f} "
          f"{res['granchaos_state_ns_per_disk']:13.2f}")
    print(f"{'granchaos state + tangent':28s} {res['granchaos_tangent_us']:9.2f} "
          f"{res['granchaos_tangent_ns_per_disk']:13.2f}")
    if lammps_t:
        print(f"{'LAMMPS (pair granular)':28s} {res['lammps_us']:9.2f} "
              f"{res['lammps_ns_per_disk']:13.2f}   (Pair section {res['lammps_pair_us']:.2f})")
        print(f"ratio state / LAMMPS           {res['state_over_lammps']:.3f}  (target <= 0.25)")
        print(f"ratio state+tangent / LAMMPS   {res['tangent_over_lammps']:.3f}  (target <= 0.5)")
    else:
        print("LAMMPS not found (apt-get install lammps): no peer timing")
    print(f"ratio state+tangent / state    {res['tangent_over_state']:.3f}  (target <= 2)")
    print(f"numba compile, cold cache      {res['compile_cold_s']:.2f} s")
    print(f"start with warm cache          {res['start_cached_s']:.2f} s  (target < 2 s)")
    write_json(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
