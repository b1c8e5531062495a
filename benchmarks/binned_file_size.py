"""Size of a binned pair ensemble file at the paper's durations (issue 9: 400 runs at 0.01 s < 5 MB).

Builds the file with the real writer (granchaos.ensemble_file.checkpoint, a checkpoint every 16
runs as an ensemble does) from synthetic runs: the paper's record lengths (25 s onset, 15 s decay),
0.1 s blocks, 0.01 s bins, 886-disk snapshots, and per-step values drawn as full-precision random
doubles (noise does not compress, so this is an upper bound for real data).  The per-step series
are generated at a step of 1 ms instead of 40 us: the file holds only bins and blocks, whose
numbers and shapes do not depend on it.

    python benchmarks/binned_file_size.py [RUNS] [OUT.h5]
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from granchaos.config import Config
from granchaos.ensemble_file import Accumulated, Meta, RecordPart, checkpoint
from granchaos.formats.run_file import provenance
from granchaos.stats import steps_per_block

DT = 1e-3  # s, synthetic step (see the docstring)
BIN = 0.01  # s


def fake_record(rng, seconds):
    k = int(round(seconds / DT))
    lam = rng.normal(0.0, 100.0, k)
    lam[rng.random(k) < 1e-3] = np.nan
    return SimpleNamespace(t=DT * np.arange(1, k + 1), lam=lam, V=np.abs(rng.normal(0.05, 0.02, k)),
                           rattlers=rng.integers(0, 30, k).astype(float),
                           contacts=rng.integers(1500, 1800, k).astype(float),
                           max_overlap=np.abs(rng.normal(0.05, 0.01, k)))


def snapshot(rng, n=886 + 200):
    return {"positions": rng.normal(size=(n, 2)), "velocities": rng.normal(size=(n, 2)),
            "diameters": rng.random(n), "is_wall": (rng.random(n) < 0.2).astype(np.uint8),
            "time": 1.0, "angle_deg": -1.0, "record_time": 0.0}


def build(runs: int, out: Path) -> int:
    cfg = Config()
    rng = np.random.default_rng(0)
    block = steps_per_block(cfg.protocol.block, DT)
    bin_steps = int(round(BIN / DT))
    meta = Meta("pair", cfg, 0, runs)
    acc, exists = Accumulated(), False
    for start in range(0, runs, 16):
        res = SimpleNamespace(indices=[], failed={}, records={}, snapshot_index=None, snapshots={})
        for i in range(start, min(runs, start + 16)):
            for name, seconds, stop in (("onset", 25.0, None), ("decay", 15.0, 5.0)):
                rec = fake_record(rng, seconds)
                part = res.records.get(name)
                if part is None:
                    part = res.records[name] = RecordPart.for_record(rec, DT, block, stop, bin_steps)
                part.add_run(i, rec)
            res.indices.append(i)
        if start == 0:
            res.snapshot_index, res.snapshots = 0, {"settled": snapshot(rng), "avalanche": snapshot(rng)}
        acc.merge(res)
        checkpoint(out, meta, acc, exists, [{"runs": len(acc.runs_done)}], provenance())
        exists = True
    return out.stat().st_size


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 400
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(tmp) / "pairs.h5"
        size = build(n, path)
        print(f"{n} runs, bins of {BIN} s: {size / 1e6:.2f} MB ({size / n / 1e3:.2f} kB per run)")
