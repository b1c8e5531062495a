"""Reading a file back to continue it (``--resume``): :func:`load` rebuilds the
``Accumulated`` of a checkpoint and refuses a damaged or foreign file in one line.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from ..errors import GranchaosError
from ..integrity import check_file, read_dataset
from ..stats import RunningStats
from .records import Accumulated, Meta, RecordPart
from .reader import _Reader
from .schema import BLOCK_QUANTITIES, FORMAT, RECORDS_OF_KIND, as_str, count_name, held_observables
from .writer import _hold_open


def read_record_part(g: h5py.Group) -> RecordPart:
    """A record group back as a RecordPart with its full statistics and no unwritten blocks."""
    t = read_dataset(g["t"])
    names = held_observables(g)
    stats = {}
    for q in names:
        count = read_dataset(g[count_name(q)]).astype(np.int64)
        mean = np.where(count > 0, read_dataset(g[f"{q}_mean"]), 0.0)
        stats[q] = RunningStats(count, mean, read_dataset(g[f"{q}_m2"]))
    bin_steps = int(g.attrs["steps_per_bin"]) if as_str(g.attrs.get("sampling")) == "bin" else None
    dt = float(g.attrs["dt"])
    return RecordPart(
        t=t, dt=dt, stop_time=float(g.attrs["stop_time"]) if "stop_time" in g.attrs else None,
        stats=stats, block_t=read_dataset(g["blocks"]["t"]),
        block_steps=int(g["blocks"].attrs.get("steps_per_block", 0)),
        blocks={q: [] for q in BLOCK_QUANTITIES}, bin_steps=bin_steps,
        model_dt=float(g.attrs.get("model_dt", dt)))


def config_diff(a: dict, b: dict) -> str:
    """The first differing fields of two config dicts, as 'section.key = A in the file, B now'."""
    out = []
    for section in sorted(set(a) | set(b)):
        sa, sb = a.get(section, {}), b.get(section, {})
        for key in sorted(set(sa) | set(sb)):
            if sa.get(key) != sb.get(key):
                out.append(f"{section}.{key} = {sa.get(key)!r} in the file, {sb.get(key)!r} now")
    return "; ".join(out[:3]) + ("; ..." if len(out) > 3 else "") if out else "canonical JSON differs"


def _sampling_text(bin_steps: int | None, dt: float) -> str:
    return "per-step statistics" if bin_steps is None else f"bins of {bin_steps * dt:g} s"


def load(out: Path, meta: Meta) -> tuple[Accumulated, list[dict]]:
    """Read an ensemble file back for --resume; refuse one of another kind, config, seed, first
    run or sampling."""
    try:
        f = h5py.File(out, "r")
    except OSError as exc:
        raise GranchaosError(f"cannot open {out} to resume: {' '.join(str(exc).split())}") from None
    with f:
        if as_str(f.attrs.get("format")) != FORMAT:
            raise GranchaosError(f"{out} is not a granchaos ensemble file; cannot resume it")
        _refuse_damaged(out)
        ident = _Reader(out, f).identity()
        kind, seed, config = ident["kind"], ident["seed"], as_str(f.attrs["config"])
        if kind != meta.kind:
            raise GranchaosError(f"cannot resume {out}: it holds a {kind} ensemble, not {meta.kind}")
        if seed != meta.seed:
            raise GranchaosError(f"cannot resume {out}: it was made with --seed {seed}, not {meta.seed}")
        if ident["config"] != meta.config.to_json():
            diff = config_diff(json.loads(config), meta.config.to_dict())
            raise GranchaosError(f"cannot resume {out}: its config differs ({diff})")
        first = ident["first_run"]
        if first != meta.first:
            raise GranchaosError(f"cannot resume {out}: it was made with --first {first}, "
                                 f"not {meta.first}")
        steps = ident["steps_per_bin"]
        if steps != meta.bin_steps:
            dt = meta.config.model.dt
            raise GranchaosError(f"cannot resume {out}: it holds {_sampling_text(steps, dt)}, "
                                 f"not {_sampling_text(meta.bin_steps, dt)} (--bin)")
        acc = Accumulated()
        done = f.attrs["runs_done"] if "runs_done" in f.attrs else read_dataset(f["runs_done"])
        acc.runs_done = [int(i) for i in np.atleast_1d(done)]
        if len(set(acc.runs_done)) != len(acc.runs_done):
            raise GranchaosError(f"{out} lists a run twice in runs_done; the file is inconsistent")
        acc.failed = {int(k): v for k, v in
                      json.loads(as_str(f.attrs.get("runs_failed", "{}"))).items()}
        history = json.loads(as_str(f.attrs.get("sessions", "[]")))
        for name in RECORDS_OF_KIND[kind]:
            if name not in f:
                continue
            acc.records[name] = read_record_part(f[name])
            n_blocks = f[name]["blocks"]["run_index"].shape[0]
            if n_blocks != len(acc.runs_done):
                raise GranchaosError(f"{out}: {name}/blocks holds {n_blocks} runs but runs_done "
                                     f"{len(acc.runs_done)}; the file is inconsistent")
        if "snapshots" in f:
            acc.snapshot_index = int(f["snapshots"].attrs["run_index"])
    _hold_open(out, acc)
    return acc, history


def _refuse_damaged(out: Path) -> None:
    """GranchaosError naming the first damaged dataset of `out` (its checksum does not match):
    a checkpoint copies the file, so resuming would carry the damage into every later version."""
    rep = check_file(out)
    if not rep.ok:
        raise GranchaosError(f"cannot resume: {rep.line()}")
