"""Cell step against drum step (issue 22): "a cell step costs no more than 1.2x a drum step
with the same numbers of disks and contacts".

    python3 benchmarks/cell_step.py [--steps 4000] [--repeats 7] [--phi 0.82] [--json out.json]

The drum: the paper's Table 1 drum (736 mobile + 150 wall disks) filled and settled by
granchaos, rotated 0.5 s, timed while it turns.  The cell: a couette cell (inner ring radius
10 d_s, wall disks d_s, outer radius chosen so that it holds the drum's 736 mobile disks at
`--phi`), its fill compressed to the targets by :func:`granchaos.rings.compress` (overlap
tolerance `--overlap`, kinetic energy below 1e-4 m_s g d_s a disk: above the cell's jamming fraction the overlaps are set by the
pressure, so the packing is in contact everywhere, as the drum's pile is), then timed while the
inner ring turns (the outer at rest).  Both through :func:`granchaos.stepping.advance`, state
alone and state + one tangent vector (the paper's perturbation), timings alternating in one
process (drum, cell, drum, cell, ...), medians of the repeats; printed with the numbers of
mobile disks, wall disks, Verlet pairs and contacts of each, the CPU's name and
NUMBA_CPU_NAME.
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time

import numpy as np

from _timing import cpu_name, numba_target, write_json
from granchaos import Config, Simulation
from granchaos.couette import CouetteCell
from granchaos.lyapunov import random_perturbation
from granchaos.rings import compress, state_from_geometry
from granchaos.stepping import advance
from granchaos.units import ReducedCell

R_INNER = 10.0
OMEGA_INNER = 0.01  # rad per sqrt(d_s/g), the inner ring; outer at rest


def settled_drum(seed: int) -> Simulation:
    sim = Simulation.from_seed(Config(), seed)
    sim.settle()
    sim.run(0.5, rotating=True)
    return sim


def cell_geometry(model, n_mobile: int, phi: float) -> CouetteCell:
    """The cell of inner radius R_INNER holding n_mobile disks at phi (outer radius searched
    in steps of 1e-3 d_s)."""
    mean_area = np.pi / 4 * 0.5 * (model.d_small ** 2 + model.d_large ** 2)
    a = R_INNER + 0.5
    b = np.sqrt(a * a + n_mobile * mean_area / (phi * np.pi))
    for k in range(4000):
        for r_out in (b + 0.5 + 1e-3 * k, b + 0.5 - 1e-3 * k):
            cell = ReducedCell(gravity=0.0, inner_schedule=((0.0,), (OMEGA_INNER,)),
                               outer_schedule=((0.0,), (0.0,)), r_inner=R_INNER, r_outer=r_out,
                               d_wall=1.0, phi=phi, small_fraction=0.5, fill_phi=0.4)
            g = CouetteCell(cell, model.d_small, model.d_large)
            if g.n_mobile == n_mobile:
                return g
    raise RuntimeError(f"no outer radius gives {n_mobile} disks at phi = {phi}")


def compressed_cell(model, n_mobile: int, phi: float, overlap: float, seed: int):
    g = cell_geometry(model, n_mobile, phi)
    fill = g.fill(np.random.default_rng(seed))
    state = state_from_geometry(model, g, fill.positions, fill.fill_diameters,
                                masses_from=fill.diameters)
    t0 = time.perf_counter()
    rec = compress(state, model, g, fill.diameters, overlap_tol=overlap, stage_overlap=overlap,
                   kinetic_tol=1e-4)
    return g, state, rec, time.perf_counter() - t0


def time_steps(state, model, steps: int, omega, tangent: bool, seed: int) -> float:
    """Seconds per step of `steps` steps of advance on a copy of `state`."""
    s = state.copy()
    tg = random_perturbation(s, np.random.default_rng(seed), 0.1) if tangent else None
    t0 = time.perf_counter()
    advance(s, model, steps, omega, tg)
    return (time.perf_counter() - t0) / steps


def counts(state, model, omega) -> dict:
    s = state.copy()
    rec = advance(s, model, 1, omega)
    return {"n_mobile": s.n_mobile, "n_wall": s.n_disks - s.n_mobile,
            "pairs_in_list": int(s.npairs), "contacts": int(rec.contacts[-1])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--phi", type=float, default=0.82)
    ap.add_argument("--overlap", type=float, default=0.05,
                    help="compress's overlap tolerance (of a diameter)")
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)

    sim = settled_drum(a.seed)
    drum_model, drum = sim.model, sim.state
    drum_omega = drum_model.omega
    geo, cell, prep, prep_s = compressed_cell(drum_model, drum.n_mobile, a.phi, a.overlap,
                                              a.seed)
    cell_model = dataclasses.replace(drum_model, gravity=geo.gravity)
    cell_omega = np.array([OMEGA_INNER, 0.0])
    # the cell sheared 0.5 s of its time as the drum turned 0.5 s before timing
    advance(cell, cell_model, int(round(0.5 / drum_model.units.to_si(drum_model.dt, "time"))),
            cell_omega)
    for tangent in (False, True):  # compile and warm both
        time_steps(drum, drum_model, 200, drum_omega, tangent, a.seed)
        time_steps(cell, cell_model, 200, cell_omega, tangent, a.seed)
    t = {k: [] for k in ("drum_state", "cell_state", "drum_tangent", "cell_tangent")}
    for _ in range(a.repeats):
        for tangent, tag in ((False, "state"), (True, "tangent")):
            t[f"drum_{tag}"].append(time_steps(drum, drum_model, a.steps, drum_omega, tangent,
                                               a.seed))
            t[f"cell_{tag}"].append(time_steps(cell, cell_model, a.steps, cell_omega, tangent,
                                               a.seed))
    med = statistics.median
    res = {"steps": a.steps, "repeats": a.repeats, "phi": a.phi,
           "cell_r_outer": geo.cell.r_outer, "compress_steps": prep.steps,
           "compress_s": prep_s, "compress_max_overlap": prep.max_overlap,
           "drum": counts(drum, drum_model, drum_omega),
           "cell": counts(cell, cell_model, cell_omega)}
    for k, v in t.items():
        res[f"{k}_us"] = med(v) * 1e6
    res["ratio_state"] = res["cell_state_us"] / res["drum_state_us"]
    res["ratio_tangent"] = res["cell_tangent_us"] / res["drum_tangent_us"]
    res["ratio_state_per_step"] = [c / d for c, d in zip(t["cell_state"], t["drum_state"])]
    res["ratio_tangent_per_step"] = [c / d for c, d in zip(t["cell_tangent"], t["drum_tangent"])]

    print(f"CPU {cpu_name()}; Numba target {numba_target()}")
    for name in ("drum", "cell"):
        c = res[name]
        print(f"{name}: {c['n_mobile']} mobile + {c['n_wall']} wall disks, "
              f"{c['pairs_in_list']} Verlet pairs, {c['contacts']} contacts")
    print(f"cell: phi = {a.phi}, R_out = {geo.cell.r_outer:.3f} d_s, compressed in "
          f"{prep.steps} steps ({prep_s:.1f} s), max overlap {prep.max_overlap:.3g}")
    print(f"{a.steps} steps x {a.repeats} alternating repeats, medians (us/step):")
    print(f"  state    drum {res['drum_state_us']:8.2f}   cell {res['cell_state_us']:8.2f}   "
          f"cell/drum {res['ratio_state']:.3f}  (target <= 1.2)")
    print(f"  tangent  drum {res['drum_tangent_us']:8.2f}   cell {res['cell_tangent_us']:8.2f}   "
          f"cell/drum {res['ratio_tangent']:.3f}  (target <= 1.2)")
    write_json(a.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
