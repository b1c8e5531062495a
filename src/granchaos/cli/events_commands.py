"""``granchaos events drum``: reorganization events and event-triggered averages (docs/events.md).
"""
from __future__ import annotations

import argparse

from ..argtypes import (bin_width, nonneg_float, nonneg_int, pos_float, pos_int, run_count,
                        worker_count)
from .common import _check_bootstrap, _check_out_dir


def add_events_commands(subparsers) -> argparse.ArgumentParser:
    """``granchaos events drum``: reorganization events and event-triggered averages
    (docs/events.md)."""
    ev = subparsers.add_parser("events", help="reorganization events and event-triggered "
                               "averages of lambda and V (docs/events.md)")
    evs = ev.add_subparsers(dest="events", required=True, metavar="SYSTEM")
    d = evs.add_parser("drum", help="per-run onset records of the drum -> avalanche onsets and V "
                       "bursts -> triggered averages (events.h5) and figure (events.png)")
    d.add_argument("--runs", type=run_count, required=True, help="onset runs 0..N-1 of the ensemble")
    d.add_argument("--seed", type=nonneg_int, default=0,
                   help="ensemble seed S (default 0: the runs of the shipped reference ensemble)")
    d.add_argument("--out", required=True, help="directory: records.h5 (resumed), events.h5, "
                   "events.png")
    d.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    d.add_argument("--bin", type=bin_width, default=0.01, metavar="SECONDS",
                   help="bin width of the per-run records (default 0.01 s)")
    d.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler, or 'serial' for this process (default: a "
                        "local cluster of --workers)")
    d.add_argument("--workers", type=worker_count, default=1,
                   help="worker processes of the local cluster (default 1)")
    d.add_argument("--onset-window", type=pos_float, default=20.0, metavar="T",
                   help="half-width T of the onset-triggered average (default 20 s)")
    d.add_argument("--burst-window", type=pos_float, default=2.0, metavar="T",
                   help="half-width T of the burst-triggered average (default 2 s)")
    d.add_argument("--onset-rise", type=pos_float, default=0.25, metavar="F",
                   help="onset: smoothed V reaches (1 + F) x its median over the first second "
                        "(default 0.25)")
    d.add_argument("--burst-k", type=pos_float, default=4.0, metavar="K",
                   help="burst threshold in robust spreads of V about its running median (default 4)")
    d.add_argument("--burst-baseline", type=pos_float, default=2.0, metavar="SECONDS",
                   help="width of the running median of V (default 2 s)")
    d.add_argument("--burst-refractory", type=nonneg_float, default=1.0, metavar="SECONDS",
                   help="shortest time between two bursts of a run (default 1 s)")
    d.add_argument("--burst-after", type=nonneg_float, default=3.0, metavar="SECONDS",
                   help="bursts are sought from this long after a run's onset (default 3 s)")
    d.add_argument("--smooth", type=pos_float, default=0.5, metavar="SECONDS",
                   help="Eq. (2) width of the reported averages and their lags (default 0.5 s)")
    d.add_argument("--bootstrap", type=pos_int, default=1000, help="bootstrap replicates (default 1000)")
    d.add_argument("--bootstrap-seed", type=nonneg_int, default=0, help="bootstrap seed (default 0)")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_events_drum)
    return ev


def cmd_events_drum(args) -> int:
    """``granchaos events drum``: per-run onset records, their events and the event-triggered
    averages (events.h5, events.png in --out); 0 on success."""
    from ..config import load_config
    from ..drum_events import DrumEventParams, run_drum_events, summary_lines

    _check_bootstrap(args.bootstrap)
    _check_out_dir(args.out, "events drum")
    params = DrumEventParams(onset_rise=args.onset_rise, onset_half_width=args.onset_window,
                             burst_half_width=args.burst_window, burst_k=args.burst_k,
                             burst_baseline=args.burst_baseline,
                             burst_refractory=args.burst_refractory, burst_after=args.burst_after,
                             smooth=args.smooth, n_boot=args.bootstrap,
                             bootstrap_seed=args.bootstrap_seed)
    out = run_drum_events(load_config(args.config), args.runs, args.out, ensemble_seed=args.seed,
                          bin_s=args.bin, params=params, scheduler=args.scheduler,
                          n_workers=args.workers, progress=not args.quiet,
                          command=getattr(args, "command_line", ""))
    if out["failed"]:
        print(f"{len(out['failed'])} runs failed and are left out: "
              + "; ".join(f"run {i}: {why}" for i, why in sorted(out["failed"].items())[:3]))
    for line in summary_lines(out["result"]):
        print(line)
    print(f"wrote {out['paths']['result']} and {out['paths']['figure']} "
          f"({out['records'].runs} runs; records in {out['paths']['records']})")
    return 0
