"""Wall time of one pair run at the paper's durations and the share of its settling (issue 10).

    python benchmarks/pair_run.py [--rounds 3] [--index 0 | --indices 0-9] [--baseline OLD_TREE/src]

Each measurement is a fresh process on one core (warm Numba cache): run ``--index`` of
ensemble seed 0 in its phases, back to back on one simulation (``protocols.prepare``: fill and
settle, state steps only; then ``record_onset`` and ``record_decay``, with the tangent), whose
times give the settling share of that run, then the whole pair run
(``ensemble.run_single("pair", Config(), 0, index)``: fill, settle, 1° equilibration, 25 s
onset record, 15 s decay record), Table 1 throughout.  With ``--baseline``
(the ``src`` folder of another checkout, e.g. from ``git worktree add /tmp/old <commit>``) the
same run is timed with that tree in alternating processes (old, new, old, new, ...; each tree its
own ``NUMBA_CACHE_DIR``) and the new / old ratios of the minima and medians are printed.  The
machines are shared: quote medians and ratios, with the load printed beside them.

A run's settling time depends on its seed (3-13 s of simulated time in the shipped reference,
median 7.9 s; run 0 takes 10.6 s), so its share of a pair run does too.  ``--indices 0-9`` (or
``0,4,7``) times one round of each of several runs and prints, besides each run's share, the
ensemble's: the summed settling over the summed pair runs, the fraction of an ensemble's core
time that goes into settling.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from granchaos.config import Config
from granchaos.ensemble import run_seed, run_single, warm_numba_cache
from granchaos.protocols import prepare, record_decay, record_onset


def time_one(index: int, whole: bool = True) -> dict:
    """In this process: the phases of run index (fill and settle, then the onset and decay
    records on the same simulation: the settling share of one run, timed back to back), then
    (whole) the whole pair run as an ensemble runs it [s]; without, pair_run_s is the phases'."""
    warm_numba_cache()
    cfg = Config()
    t0 = time.perf_counter()
    sim, _ = prepare(cfg, run_seed(0, index), False)
    t1 = time.perf_counter()
    record_onset(sim)
    record_decay(sim)
    t2 = time.perf_counter()
    total = t2 - t0
    if whole:
        run_single("pair", cfg, 0, index)
        total = time.perf_counter() - t2
    return {"pair_run_s": total, "settle_s": t1 - t0, "records_s": t2 - t1,
            "load": os.getloadavg()[0]}


def share(row: dict) -> float:
    """Settling over settling + records, both from the same process, back to back."""
    return row["settle_s"] / (row["settle_s"] + row["records_s"])


def measure(src: Path | None, cache: Path, index: int, whole: bool = True) -> dict:
    """One child process timing the settling and the pair run; src None = this checkout."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    if src is not None:
        env["PYTHONPATH"] = str(src)
    cmd = [sys.executable, __file__, "--child", str(index)] + ([] if whole else ["--phases"])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def parse_indices(text: str) -> list[int]:
    """'0-9' -> [0, ..., 9]; '0,4,7' -> [0, 4, 7] (argparse type)."""
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-"))
            out = list(range(lo, hi + 1))
        else:
            out = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give 'A-B' or 'A,B,C' (run indices)")
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: no run indices, or a negative one")
    return out


def ensemble_share(indices: list[int], baseline: Path | None) -> None:
    """One measurement of each run index per tree (alternating trees run by run), its phases
    only; prints each run's settling share and the ensemble's (summed settling over the summed
    phases)."""
    trees = {"new": None} if baseline is None else {"old": baseline, "new": None}
    rows: dict[str, list[dict]] = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        caches = {name: Path(tmp) / name for name in trees}
        for name, src in trees.items():  # compile once per tree, untimed
            measure(src, caches[name], indices[0], whole=False)
        for index in indices:
            for name, src in trees.items():
                row = measure(src, caches[name], index, whole=False)
                rows[name].append(row)
                print(f"run {index} {name}: pair run {row['pair_run_s']:.2f} s, settling "
                      f"{row['settle_s']:.2f} s of {row['settle_s'] + row['records_s']:.2f} s "
                      f"({100 * share(row):.1f} %),"
                      f" load {row['load']:.2f}", flush=True)
    for name, rs in rows.items():
        settle = sum(r["settle_s"] for r in rs)
        phases = sum(r["settle_s"] + r["records_s"] for r in rs)
        total = sum(r["pair_run_s"] for r in rs)
        shares = [share(r) for r in rs]
        print(f"{name}: runs {indices[0]}..{indices[-1]} ({len(rs)}): pair runs {total:.1f} s "
              f"(mean {total / len(rs):.2f} s); settling {settle:.1f} s of {phases:.1f} s: "
              f"ensemble share {100 * settle / phases:.1f} % (per run {100 * min(shares):.1f}-"
              f"{100 * max(shares):.1f} %, median {100 * statistics.median(shares):.1f} %)")
    if baseline is not None:
        old = sum(r["pair_run_s"] for r in rows["old"])
        new = sum(r["pair_run_s"] for r in rows["new"])
        print(f"new / old summed pair runs: {new / old:.3f}")


def summary(rows: list[dict], key: str) -> tuple[float, float]:
    values = [r[key] for r in rows]
    return min(values), statistics.median(values)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="processes per tree (default 3)")
    ap.add_argument("--index", type=int, default=0, help="run index in ensemble seed 0")
    ap.add_argument("--indices", type=parse_indices, default=None,
                    help="several run indices, one round each: '0-9' or '0,4,7'")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="the src folder of another checkout to time against (alternating)")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--phases", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:  # one measurement, in the tree PYTHONPATH selects
        print(json.dumps(time_one(args.child, whole=not args.phases)))
        return
    if args.baseline is not None and not (args.baseline / "granchaos").is_dir():
        sys.exit(f"--baseline {args.baseline}: no granchaos package there (give a tree's src)")
    if args.indices is not None:
        ensemble_share(args.indices, args.baseline)
        return
    trees = {"new": None} if args.baseline is None else {"old": args.baseline, "new": None}
    rows: dict[str, list[dict]] = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        caches = {name: Path(tmp) / name for name in trees}
        for name, src in trees.items():  # compile once per tree, untimed
            measure(src, caches[name], args.index)
        for r in range(args.rounds):
            for name, src in trees.items():
                row = measure(src, caches[name], args.index)
                rows[name].append(row)
                print(f"round {r + 1} {name}: pair run {row['pair_run_s']:.2f} s, settling "
                      f"{row['settle_s']:.2f} s of {row['settle_s'] + row['records_s']:.2f} s "
                      f"({100 * share(row):.1f} %),"
                      f" load {row['load']:.2f}", flush=True)
    print(f"\n{'tree':5s} {'pair run min / median [s]':>27s} {'settling min / median [s]':>27s} "
          f"{'settling share (median)':>24s}")
    for name, rs in rows.items():
        pmin, pmed = summary(rs, "pair_run_s")
        smin, smed = summary(rs, "settle_s")
        med_share = statistics.median(share(r) for r in rs)
        print(f"{name:5s} {pmin:12.2f} / {pmed:<12.2f} {smin:12.2f} / {smed:<12.2f} "
              f"{100 * med_share:22.1f} %")
    if args.baseline is not None:
        (omin, omed), (nmin, nmed) = summary(rows["old"], "pair_run_s"), summary(rows["new"],
                                                                                 "pair_run_s")
        print(f"new / old pair run: {nmin / omin:.3f} (minima), {nmed / omed:.3f} (medians)")


if __name__ == "__main__":
    main()
