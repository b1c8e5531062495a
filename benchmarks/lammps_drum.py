"""LAMMPS peer benchmark: single-core µs/step for the paper's drum.

736 mobile bidisperse disks + 150 wall disks (Table 1, reduced units), settled
under gravity by LAMMPS itself, then timed while the drum rotates clockwise
with period T = 900 s (omega = -2 pi t0 / 900 s).

    python3 benchmarks/lammps_drum.py [--settle 20000] [--steps 5000] [--seed 0]
                                      [--save settled.npz]

The settled configuration can be saved (--save) for engine-side benchmarks.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "tests"))

import reference as ref  # noqa: E402
from peers import lammps as lmp  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--settle", type=int, default=20000, help="LAMMPS settling steps (gravity, no rotation)")
    ap.add_argument("--steps", type=int, default=5000, help="timed steps")
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--skin", type=float, default=0.3)
    ap.add_argument("--save", default=None, help="write the settled drum to this .npz")
    a = ap.parse_args(argv)

    if not lmp.lmp_available():
        sys.exit("LAMMPS binary 'lmp' not found (apt-get install lammps)")
    p = ref.table1_reduced()
    t0 = time.perf_counter()
    cfg = lmp.build_lammps_settled_drum(a.seed, nsteps=a.settle)
    t_settle = time.perf_counter() - t0
    w = cfg["is_wall"]
    print(f"settled {int((~w).sum())} mobile + {int(w.sum())} wall disks in {a.settle} steps ({t_settle:.1f} s wall); "
          f"max mobile speed {np.abs(cfg['velocities'][~w]).max():.3g}")
    if a.save:
        np.savez(a.save, **cfg)
        print(f"saved {a.save}")

    omega = -p["omega_drum"]  # clockwise, as in Fig. 2(b)
    res = lmp.lammps_timing(
        cfg["positions"], cfg["velocities"], cfg["diameters"], cfg["masses"], w,
        p["kn"], p["gamma_n"], p["gamma_t"], p["mu"], p["dt"], a.steps, p["g"], cfg["center"], omega, a.skin,
        warmup=a.warmup,
    )
    us = res["per_step"] * 1e6
    sec = ", ".join(f"{k} {v * 1e6:.1f}" for k, v in res["sections"].items())
    print(f"LAMMPS (1 core) drum: {us:.1f} us/step over {res['nsteps']} steps  [{sec} us/step]")
    return res


if __name__ == "__main__":
    main()
