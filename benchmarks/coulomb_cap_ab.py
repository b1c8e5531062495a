"""Same-process A/B of the Eq. (1) step: this tree against another tree's package, and the
elastic Coulomb cap against the default (issue 26 item 4, model.coulomb_cap).

    cp -r /other/tree/src/granchaos /tmp/ab/granchaos_main     # the other tree, renamed
    python3 benchmarks/coulomb_cap_ab.py --other /tmp/ab [--name granchaos_main]
                                         [--steps 1000] [--repeats 21] [--json out.json]

Both packages fill and settle the Table 1 drum from seed 0 (the settled states must be bitwise
equal: the default path is unchanged) and turn it 0.2 s; then, interleaved over the repeats,
each times `steps` steps of the state alone and of the state + tangent (lambda every step), the
two trees back to back, and this tree also with model.coulomb_cap = "elastic".  Printed: median
and minimum us/step of every case, and the medians of the per-repeat ratios of adjacent timings
(this tree / other, elastic / default), which a loaded machine disturbs far less than the
absolute times of separate processes.  The package imports itself with relative imports only,
so the renamed copy is an independent package with its own Numba cache (next to its files).
"""
from __future__ import annotations

import argparse
import importlib
import json
import statistics
import sys

import numpy as np

import granchaos
from _timing import interleaved_times


def settled_sim(pkg):
    sim = pkg.Simulation.from_seed(pkg.Config(), 0)
    sim.settle()
    return sim


def turned(pkg, settled, cap: str | None = None):
    """A copy of the settled drum (under coulomb_cap = cap, if given) turned 0.2 s."""
    from dataclasses import replace

    cfg = settled.config
    if cap is not None:
        cfg = cfg.replace(model=replace(cfg.model, coulomb_cap=cap))
    sim = pkg.Simulation(cfg, settled.state.copy(), settled.seed)
    sim.run(0.2, rotating=True)
    return sim


def cases(pkg, sim, steps: int, label: str) -> dict:
    adv = importlib.import_module(pkg.__name__ + ".stepping").advance
    m = sim.model
    t = sim.init_perturbation()
    return {f"{label} state": lambda: adv(sim.state.copy(), m, steps, m.omega),
            f"{label} tangent": lambda: adv(sim.state.copy(), m, steps, m.omega, t.copy())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--other", required=True, help="directory holding the other tree's package")
    ap.add_argument("--name", default="granchaos_main", help="its (renamed) package name")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    sys.path.insert(0, a.other)
    other = importlib.import_module(a.name)
    s_branch, s_other = settled_sim(granchaos), settled_sim(other)
    for f in ("pos", "vel", "force"):
        assert np.array_equal(getattr(s_branch.state, f), getattr(s_other.state, f)), f
    fns = {}
    c_other = cases(other, turned(other, s_other), a.steps, "other")
    c_branch = cases(granchaos, turned(granchaos, s_branch), a.steps, "branch")
    c_elastic = cases(granchaos, turned(granchaos, s_branch, "elastic"), a.steps, "elastic")
    for kind in ("state", "tangent"):  # adjacent: other, branch, elastic
        fns[f"other {kind}"] = c_other[f"other {kind}"]
        fns[f"branch {kind}"] = c_branch[f"branch {kind}"]
        fns[f"elastic {kind}"] = c_elastic[f"elastic {kind}"]
    times, med, low = interleaved_times(fns, a.repeats, a.steps)
    ratios = {}
    for kind in ("state", "tangent"):
        for num, den in (("branch", "other"), ("elastic", "branch")):
            r = [x / y for x, y in zip(times[f"{num} {kind}"], times[f"{den} {kind}"])]
            ratios[f"{num} / {den}, {kind}"] = {"median": statistics.median(r), "min": min(r),
                                                "max": max(r)}
    print(f"{a.steps} steps x {a.repeats} interleaved repeats, Table 1 drum turning; us/step")
    print(f"{'case':22s} {'median':>8s} {'min':>8s}")
    for k in fns:
        print(f"{k:22s} {med[k]:8.1f} {low[k]:8.1f}")
    for k, r in ratios.items():
        print(f"{k:26s} median {r['median']:.3f}  (min {r['min']:.3f}, max {r['max']:.3f})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"steps": a.steps, "repeats": a.repeats, "median_us": med, "min_us": low,
                       "ratios": ratios, "times_us": times}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
