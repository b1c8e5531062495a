"""Ensemble throughput and overhead (not a test): 1 vs 2 workers, scheduling/I-O cost, paper cost.

    python benchmarks/ensemble_throughput.py                  # everything (~4-5 min on 2 cores)
    python benchmarks/ensemble_throughput.py --skip-paper     # without the paper-size pair run
    python benchmarks/ensemble_throughput.py --json out.json  # also write the numbers

1. Throughput: the same ensemble of short pair runs (a 60-disk drum, 4 s onset + 4 s decay
   records, ~0.7 s per run) on the default LocalCluster with 1 and with 2 single-threaded workers.  Throughput is
   runs / wall time from the first submission to the last merged batch (the cluster start-up,
   ~1-2 s, is reported separately); 1 and 2 workers alternate --repeats times and the best of
   each is kept.  Goal: 2 workers >= 1.8x 1 worker on a 2-core machine.
2. Overhead, from the batch timeline of the 2-worker ensemble: the time workers sit idle between
   consecutive batches (scheduling, transfers) and the time the client spends merging and
   checkpointing, each relative to the summed run time.  Goal: < 2 %.
3. Checkpoint cost at the paper's scale: a pair file holding 70,000 runs' blocks (~0.5 GB),
   updated with one more batch (copy + update + os.replace), timed.
4. One real pair run at the paper's defaults (Table 1, 25 s onset + 15 s decay records): seconds
   per run -> runs per core-hour and projected core-hours for 70,000 pairs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from granchaos.config import Config
from granchaos.ensemble import (CHECKPOINT_OVERHEAD, run_ensemble, run_single, step_quantities,
                                warm_numba_cache)
from granchaos.ensemble_file import BLOCK_QUANTITIES, Accumulated, Meta, RecordPart, checkpoint
from granchaos.formats.run_file import provenance
from granchaos.stats import RunningStats

BENCH = {
    "model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
    "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0},
    "protocol": {"equilibration_angle": 1.0, "onset_duration": 4.0, "decay_rotating": 2.0,
                 "decay_total": 4.0, "block": 0.1},
}


def gaps(timeline) -> tuple[float, float]:
    """(summed idle time between consecutive batches of each worker, summed batch time) [s]."""
    by_worker = defaultdict(list)
    for worker, start, end, _ in timeline:
        by_worker[worker].append((start, end))
    idle = busy = 0.0
    for spans in by_worker.values():
        spans.sort()
        busy += sum(e - s for s, e in spans)
        idle += sum(max(0.0, s1 - e0) for (_, e0), (s1, _) in zip(spans, spans[1:]))
    return idle, busy


def throughput(cfg: Config, runs: int, workers: int, tmp: Path) -> dict:
    out = tmp / f"bench-{workers}.h5"
    t0 = time.perf_counter()
    prog = run_ensemble("pair", cfg, 1, runs, out, n_workers=workers, progress=False)
    total = time.perf_counter() - t0
    idle, busy = gaps(prog.timeline)
    return {"workers": workers, "runs": runs, "batch_size": prog.batch_size,
            "wall_s": prog.wall_s, "total_s_with_startup": total,
            "runs_per_hour": prog.runs_per_hour, "compute_s": prog.compute_s,
            "s_per_run": prog.compute_s / runs, "utilisation": prog.compute_s / (prog.wall_s * workers),
            "worker_idle_between_batches_s": idle, "batch_time_s": busy,
            "client_merge_s": prog.merge_s, "client_checkpoint_s": prog.checkpoint_s,
            "checkpoints": prog.checkpoints, "file_bytes": out.stat().st_size}


def checkpoint_at_scale(tmp: Path, runs: int = 70_000, batch: int = 16) -> dict:
    """Time one checkpoint of a pair file already holding `runs` runs (paper record lengths)."""
    cfg = Config()
    dt, p = cfg.model.dt, cfg.protocol
    lengths = {"onset": round(p.onset_duration / dt), "decay": round(p.decay_total / dt)}
    nblocks = {k: round(v * dt / p.block) for k, v in lengths.items()}
    rng = np.random.default_rng(0)

    def acc_with(nruns, first):
        acc = Accumulated()
        for name, k in lengths.items():
            t = dt + dt * np.arange(k)
            stats = {q: RunningStats(np.full(k, first + nruns, np.int64), rng.random(k), rng.random(k))
                     for q in step_quantities()}
            acc.records[name] = RecordPart(
                t=t, dt=dt, stop_time=p.decay_rotating if name == "decay" else None, stats=stats,
                block_t=np.arange(nblocks[name]) * p.block + p.block / 2, block_steps=2500,
                block_run_index=list(range(first, first + nruns)),
                blocks={q: [rng.random(nblocks[name]) for _ in range(nruns)] for q in BLOCK_QUANTITIES},
                model_dt=dt)
        acc.runs_done = list(range(first + nruns))
        acc.unwritten = nruns
        return acc

    out = tmp / "scale.h5"
    meta = Meta("pair", cfg, 0, runs + batch)
    # Build the big file in one go (its blocks as one stacked write), then time one update.
    big = acc_with(runs, 0)
    t0 = time.perf_counter()
    checkpoint(out, meta, big, False, [], provenance())
    first = time.perf_counter() - t0
    del big
    nxt = acc_with(batch, runs)
    t0 = time.perf_counter()
    checkpoint(out, meta, nxt, True, [], provenance())
    update = time.perf_counter() - t0
    size = out.stat().st_size
    out.unlink()
    return {"runs_in_file": runs, "file_bytes": size, "first_write_s": first,
            "update_checkpoint_s": update,
            "adaptive_interval_s": update / CHECKPOINT_OVERHEAD}


def paper_pair(seed: int) -> dict:
    cfg = Config()
    t0 = time.perf_counter()
    res = run_single("pair", cfg, seed, 0, progress=True)
    s = time.perf_counter() - t0
    steps = sum(r.t.size for r in res.records.values())
    return {"seconds": s, "settle_time_s": res.settle_time, "recorded_steps": steps,
            "runs_per_core_hour": 3600.0 / s, "core_hours_70000_pairs": 70_000 * s / 3600.0,
            "result_bytes_per_batch": int(steps * (len(step_quantities()) * 24 + 8))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=24, help="runs per throughput ensemble (default 24)")
    ap.add_argument("--repeats", type=int, default=2, help="trials per worker count (best kept)")
    ap.add_argument("--skip-paper", action="store_true", help="skip the paper-size pair run")
    ap.add_argument("--skip-scale", action="store_true", help="skip the 70,000-run checkpoint")
    ap.add_argument("--paper-seed", type=int, default=0)
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()}")
    print(f"numba cache warm: {warm_numba_cache():.2f} s")
    cfg = Config.from_dict(BENCH)
    results = {"cpus": os.cpu_count(), "load_average_start": os.getloadavg()}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        # Alternate 1 and 2 workers and keep the best of each: other jobs on a shared machine
        # only ever slow a measurement down.
        trials = {1: [], 2: []}
        for _ in range(args.repeats):
            for w in (1, 2):
                trials[w].append(throughput(cfg, args.runs, w, tmp))
                (tmp / f"bench-{w}.h5").unlink()
        one = max(trials[1], key=lambda r: r["runs_per_hour"])
        two = max(trials[2], key=lambda r: r["runs_per_hour"])
        results["one_worker"], results["two_workers"] = one, two
        results["trials_runs_per_hour"] = {w: [r["runs_per_hour"] for r in t] for w, t in trials.items()}
        print("runs/h of every trial: " + "; ".join(
            f"{w} worker(s): " + ", ".join(f"{r['runs_per_hour']:.0f}" for r in t)
            for w, t in trials.items()))
        speedup = two["runs_per_hour"] / one["runs_per_hour"]
        results["speedup_2_vs_1"] = speedup
        for r in (one, two):
            print(f"{r['workers']} worker(s): {r['runs']} runs (batch {r['batch_size']}) in "
                  f"{r['wall_s']:.2f} s (+{r['total_s_with_startup'] - r['wall_s']:.2f} s start-up): "
                  f"{r['runs_per_hour']:.0f} runs/h, {r['s_per_run']:.3f} s/run, "
                  f"utilisation {100 * r['utilisation']:.1f} %")
        slowdown = two["s_per_run"] / one["s_per_run"]
        results["per_run_slowdown_2_vs_1"] = slowdown
        print(f"speedup 2 vs 1 workers: {speedup:.2f}x (goal >= 1.8x) = 2 x utilisation ratio "
              f"{two['utilisation'] / one['utilisation']:.3f} / per-run slowdown {slowdown:.3f} "
              f"(the runs themselves are slower when both cores are busy: other jobs on the "
              f"machine, shared caches and memory bandwidth)")
        idle = two["worker_idle_between_batches_s"] / two["compute_s"]
        client = (two["client_merge_s"] + two["client_checkpoint_s"]) / two["compute_s"]
        results["overhead_worker_idle_fraction"] = idle
        results["overhead_client_fraction"] = client
        print(f"overhead (2 workers): workers idle between batches {100 * idle:.2f} % of run time, "
              f"client merge + {two['checkpoints']} checkpoints {100 * client:.2f} % "
              f"(total {100 * (idle + client):.2f} %, goal < 2 %)")
        if not args.skip_scale:
            sc = checkpoint_at_scale(tmp)
            results["checkpoint_at_scale"] = sc
            print(f"checkpoint of a 70,000-run pair file ({sc['file_bytes'] / 1e9:.2f} GB): "
                  f"{sc['update_checkpoint_s']:.2f} s -> adaptive interval "
                  f"{sc['adaptive_interval_s']:.0f} s")
    if not args.skip_paper:
        print("one pair run at the paper's defaults (Table 1, 25 s onset + 15 s decay) ...")
        pp = paper_pair(args.paper_seed)
        results["paper_pair"] = pp
        print(f"paper pair run: {pp['seconds']:.1f} s (settled after {pp['settle_time_s']:.2f} s "
              f"simulated) -> {pp['runs_per_core_hour']:.1f} pair runs per core-hour; "
              f"70,000 pairs = {pp['core_hours_70000_pairs']:.0f} core-hours "
              f"({pp['core_hours_70000_pairs'] / 24:.0f} core-days); batch result "
              f"{pp['result_bytes_per_batch'] / 1e6:.0f} MB")
    results["load_average_end"] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
