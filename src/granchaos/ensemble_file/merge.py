"""Whole files: :func:`read_stored` / :func:`write_stored`, exact merges of disjoint runs
(:func:`merge_files`, :func:`fold_into`), binning a per-step file (:func:`bin_file`), and the
stored rows a recomputed run is compared with (:func:`stored_block_rows`,
:func:`first_difference`; the recomputation is :func:`granchaos.ensemble.verify_runs`).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..errors import GranchaosError
from ..filelock import holding_output_lock
from ..integrity import read_dataset
from ..stats import RunningStats
from .reader import describe_file, open_ensemble, read_ensemble
from .records import RecordPart
from .resume import config_diff, read_record_part
from .schema import (BLOCK_QUANTITIES, OBSERVABLES, OPTIONAL_BLOCK_QUANTITIES, UNAVAILABLE_ATTR,
                     as_str, bin_times, block_rows, canonical_config, decoded_attrs, file_records,
                     fixed, steps_per_bin)
from .writer import (_update_record, _write_record, fsync, new_file, tmp_path, write_bookkeeping,
                     write_snapshots)


@dataclass
class StoredEnsemble:
    """An ensemble file read in full for merging or binning: root attributes (raw, decoded),
    records as RecordParts holding every block row, snapshots (dicts) and their run index."""

    path: Path
    attrs: dict
    records: dict[str, RecordPart]
    unavailable: dict[str, list[str]]
    snapshot_index: int | None
    snapshots: dict[str, dict]

    @property
    def kind(self) -> str:
        return self.attrs["kind"]

    @property
    def runs_done(self) -> list[int]:
        return self.attrs["runs_done"]

    @property
    def failed(self) -> dict[int, str]:
        return {int(k): v for k, v in json.loads(self.attrs.get("runs_failed") or "{}").items()}

    @property
    def sessions(self) -> list:
        return json.loads(self.attrs.get("sessions") or "[]")

    @property
    def steps_per_bin(self) -> int | None:
        return int(self.attrs["steps_per_bin"]) if self.attrs.get("sampling") == "bin" else None


def _fail(path, message) -> GranchaosError:
    return GranchaosError(f"{path}: {' '.join(str(message).split())}")


def read_stored(path) -> StoredEnsemble:
    """Read a whole ensemble file, checking it with :func:`read_ensemble` first
    (format, names, shapes, units); GranchaosError naming the file and the field otherwise
    (missing, not HDF5, truncated, or without the M2 datasets an exact merge needs)."""
    path = Path(path)
    read_ensemble(path)  # raises a one-line EnsembleFileError naming file and field
    try:
        with open_ensemble(path) as f:
            attrs = decoded_attrs(f.attrs)
            attrs["runs_done"] = [int(i) for i in np.atleast_1d(
                f.attrs["runs_done"] if "runs_done" in f.attrs else read_dataset(f["runs_done"]))]
            attrs.setdefault("sampling", "step")
            records, unavailable = {}, {}
            for name in file_records(f, attrs.get("kind")):
                g = f[name]
                if "V_m2" not in g or "lambda_m2" not in g:
                    raise _fail(path, f"dataset {name}/lambda_m2 or {name}/V_m2 is missing (files of "
                                      "granchaos before the M2 datasets cannot be merged exactly)")
                part = read_record_part(g)
                b = g["blocks"]
                part.block_run_index = [int(i) for i in read_dataset(b["run_index"])]
                part.blocks = {q: list(block_rows(b, q)) for q in BLOCK_QUANTITIES}
                records[name] = part
                unavailable[name] = json.loads(as_str(g.attrs.get(UNAVAILABLE_ATTR)) or "[]")
            snap_index, snaps = None, {}
            if "snapshots" in f:
                snap_index = int(f["snapshots"].attrs["run_index"])
                for name, s in f["snapshots"].items():
                    snaps[name] = {key: read_dataset(s[key]) for key in s}
                    snaps[name].update(record_time=float(s.attrs["time"]),
                                       time=float(s.attrs.get("simulation_time", np.nan)),
                                       angle_deg=float(s.attrs.get("angle_deg", np.nan)))
                    snaps[name].update({key: float(s.attrs[key]) for key in
                                        ("spearman_speed", "spearman_contacts") if key in s.attrs})
    except (OSError, KeyError, ValueError) as exc:
        raise _fail(path, f"cannot read it ({type(exc).__name__}: {exc}); truncated or damaged?") from None
    return StoredEnsemble(path, attrs, records, unavailable, snap_index, snaps)


def _identity(e: StoredEnsemble) -> dict:
    """The fields two files must share to be pieces of one ensemble."""
    return {"format": e.attrs.get("format"), "kind": e.kind,
            "config": canonical_config(e.attrs.get("config")),
            "seed": str(e.attrs.get("seed")), "sampling": e.attrs.get("sampling"),
            "steps_per_bin": e.steps_per_bin}


def _bins_text(e: StoredEnsemble) -> str:
    return "per step" if e.steps_per_bin is None else f"{float(e.attrs['bin_width']):g} s"


def check_mergeable(files: list[StoredEnsemble]) -> None:
    """GranchaosError naming the file and the field unless the files are disjoint pieces of one
    ensemble: same kind, canonical config, seed and bins, the same records and observables, no
    run in two files."""
    if len(files) < 2:
        raise GranchaosError("merge needs at least two input files")
    ref = files[0]
    want = _identity(ref)
    for e in files[1:]:
        got = _identity(e)
        for key in want:
            if got[key] != want[key]:
                if key == "config":
                    diff = config_diff(json.loads(ref.attrs["config"]), json.loads(e.attrs["config"]))
                    diff = diff.replace("in the file", f"in {ref.path.name}").replace("now", f"in {e.path.name}")
                    raise _fail(e.path, f"field config differs from {ref.path} ({diff})")
                if key == "steps_per_bin":
                    raise _fail(e.path, f"field bins (bin_width) = {_bins_text(e)}, but {ref.path} has "
                                        f"{_bins_text(ref)}")
                raise _fail(e.path, f"field {key} = {got[key]}, but {ref.path} has {want[key]}")
        if set(e.records) != set(ref.records):
            raise _fail(e.path, f"field records = {sorted(e.records)}, but {ref.path} has {sorted(ref.records)}")
        for name, part in e.records.items():
            why = ref.records[name].compatible(part)
            if why is not None:
                raise _fail(e.path, f"record {name}/ does not match {ref.path} ({why})")
            if not np.array_equal(part.t, ref.records[name].t):
                raise _fail(e.path, f"dataset {name}/t differs from {ref.path}")
    _refuse_repeated_runs(files)
    for e in files:
        for name, part in e.records.items():
            if sorted(part.block_run_index) != sorted(e.runs_done):
                raise _fail(e.path, f"dataset {name}/blocks/run_index does not list the runs of runs_done")


def _refuse_repeated_runs(files: list[StoredEnsemble]) -> None:
    """GranchaosError unless every run index (done or failed) occurs once over all the inputs,
    whatever their paths: the same file given twice, a copy, a symlink, a hard link or
    overlapping ranges would otherwise count the same runs twice (error bars too small)."""
    seen: dict[int, int] = {}
    for k, e in enumerate(files):
        mine = list(e.runs_done) + list(e.failed)
        if len(set(mine)) != len(mine):
            twice = sorted(i for i in set(mine) if mine.count(i) > 1)
            raise _fail(e.path, f"field runs_done lists run {twice[0]} twice; damaged file")
        clash = sorted(i for i in mine if i in seen)
        if clash:
            first = files[seen[clash[0]]].path
            same = " (the same file)" if _same_file(first, e.path) else ""
            listed = ", ".join(map(str, clash[:5])) + (" ..." if len(clash) > 5 else "")
            raise _fail(e.path, f"field runs_done overlaps {first}{same}: runs {listed} would be "
                                "counted twice")
        seen.update((i, k) for i in mine)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def file_digest(path: Path) -> str:
    """SHA-256 hex digest of the bytes of the file `path`."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _input_entry(e: StoredEnsemble) -> dict:
    runs = sorted(e.runs_done)
    return {"file": e.path.name, "sha256": file_digest(e.path), "runs": len(runs),
            "first_index": runs[0] if runs else None, "last_index": runs[-1] if runs else None,
            "runs_failed": len(e.failed), "package_version": e.attrs.get("package_version"),
            "git_commit": e.attrs.get("git_commit"), "created": e.attrs.get("created"),
            "command": e.attrs.get("command"), "inputs": json.loads(e.attrs.get("inputs") or "[]")}


def _sort_blocks(part: RecordPart) -> None:
    """Block rows in ascending run index (so a merged file does not depend on input order)."""
    order = np.argsort(np.asarray(part.block_run_index, np.int64), kind="stable")
    part.block_run_index = [part.block_run_index[k] for k in order]
    part.blocks = {q: [rows[k] for k in order] for q, rows in part.blocks.items()}


def write_stored(out: Path, attrs: dict, records: dict[str, RecordPart], unavailable: dict,
                 snapshot_index, snapshots, prov: dict, history: list, runs_done, failed,
                 n_requested: int, extra: dict | None = None) -> None:
    """Write a whole ensemble file atomically (temporary sibling, then os.replace)."""
    out = Path(out)
    tmp = tmp_path(out)
    try:
        with new_file(tmp) as f:
            for key in ("format", "kind", "config", "seed", "sampling", "bin_width", "steps_per_bin"):
                if key in attrs and attrs[key] is not None:
                    value = attrs[key]
                    f.attrs[key] = int(value) if key == "seed" and not isinstance(value, str) else value
            f.attrs["first_run"] = int(min(runs_done, default=attrs.get("first_run", 0) or 0))
            write_bookkeeping(f, prov, runs_done, n_requested, failed, history,
                              (extra or {}).pop("command", ""))
            for key, value in (extra or {}).items():
                f.attrs[key] = fixed(value) if isinstance(value, str) else value
            for name, part in records.items():
                g = f.create_group(name)
                _write_record(g, part)
                _update_record(g, part)
                if unavailable.get(name):
                    g.attrs[UNAVAILABLE_ATTR] = json.dumps(sorted(unavailable[name]))
            if snapshot_index is not None:
                write_snapshots(f, snapshot_index, snapshots)
        fsync(tmp)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _refuse_output(out: Path, inputs) -> None:
    if out.exists():
        raise _fail(out, "exists; choose another --out (the output is never overwritten)")
    for p in inputs:
        if Path(p).resolve() == out.resolve():
            raise _fail(out, "is also an input")
    if not out.parent.exists():
        raise _fail(out, f"its directory {out.parent} does not exist")


@holding_output_lock(make_parent=False)
def merge_files(inputs, out, *, prov: dict, command: str = "") -> dict:
    """Merge ensemble files of disjoint runs of one ensemble into `out` (exact Chan merge of the
    statistics, block rows concatenated in ascending run index, runs_done the union, every input's
    provenance in the attribute ``inputs``).  Inputs are merged in order of their lowest run index,
    so the result does not depend on the order they are given in.  Nothing is written unless
    every input is readable and compatible (GranchaosError naming the file and the field).
    Returns {"runs": n, "inputs": k, "out": path}."""
    out = Path(out)
    _refuse_output(out, inputs)
    files = [read_stored(p) for p in inputs]
    check_mergeable(files)
    files.sort(key=lambda e: min(list(e.runs_done) + list(e.failed), default=0))
    ref = files[0]
    records = {name: part for name, part in ref.records.items()}
    for e in files[1:]:
        for name, part in e.records.items():
            records[name].merge(part)
    for part in records.values():
        _sort_blocks(part)
    unavailable = {name: sorted(set().union(*(e.unavailable.get(name, []) for e in files)))
                   for name in records}
    runs_done = sorted(i for e in files for i in e.runs_done)
    failed = {k: v for e in files for k, v in e.failed.items()}
    n_requested = sum(max(int(e.attrs.get("n_runs_requested", 0)), len(e.runs_done) + len(e.failed))
                      for e in files)
    snap = min((e for e in files if e.snapshot_index is not None),
               key=lambda e: e.snapshot_index, default=None)
    history = [dict(s, file=e.path.name) for e in files for s in e.sessions]
    history.append({"package_version": prov["package_version"], "git_commit": prov["git_commit"],
                    "started": prov["created"], "merged": len(files), "command": command})
    write_stored(out, ref.attrs, records, unavailable,
                 None if snap is None else snap.snapshot_index, {} if snap is None else snap.snapshots,
                 prov, history, runs_done, failed, n_requested,
                 extra={"command": command, "inputs": json.dumps([_input_entry(e) for e in files])})
    return {"runs": len(runs_done), "inputs": len(files), "out": str(out)}


def fold_into(target, chunks, *, prov: dict, command: str = "") -> dict:
    """Fold finished chunk files into the ensemble file `target` (the data policy of
    docs/data.md: one copy of each datum).  `target` becomes the exact merge of itself and the
    chunks (:func:`merge_files`: a left fold in run order, so folding chunk by chunk is bitwise
    the one-shot merge of every chunk), written beside it and moved over it atomically; then the
    chunks are deleted (each stays named in target's ``inputs`` with its sha256, runs and
    command).  Unfinished chunks (runs left to compute: they must stay resumable) and any merge
    that :func:`merge_files` refuses leave every file as it was (GranchaosError, one line).
    Returns {"runs": n, "folded": k, "out": target}."""
    from ..filelock import OutputLock

    target = Path(target)
    if not target.is_file():
        raise _fail(target, "does not exist: make it with `granchaos ensemble merge ... --out`")
    chunks = [Path(c) for c in chunks]
    if not chunks:
        raise _fail(target, "nothing to fold into it: name at least one chunk")
    for c in chunks:
        d = describe_file(c)
        if not d["complete"]:
            raise _fail(c, f"is unfinished ({d['runs_done']} of {d['runs_requested']} runs "
                           "done): finish it with --resume before folding it in")
    with OutputLock(target):
        tmp = target.with_name(target.name + ".fold")
        if tmp.exists():
            tmp.unlink()  # left by an interrupted fold: target and the chunks are intact
        try:
            merge_files([target, *chunks], tmp, prov=prov, command=command)
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()
    for c in chunks:
        c.unlink()
    return {"runs": len(read_stored(target).runs_done), "folded": len(chunks),
            "out": str(target)}


def _bin_exact_mean(mean, count, all_count, steps):
    """Per bin from per-step statistics: the mean over runs of each run's bin average and its
    count, where that is exact (every run has the same finite steps in the bin: each step's count
    is 0 or the number of runs), else NaN with count 0.  Returns (mean, count, n_inexact)."""
    nb = mean.size // steps
    m = mean[: nb * steps].reshape(nb, steps)
    c = count[: nb * steps].reshape(nb, steps)
    n_all = all_count[: nb * steps].reshape(nb, steps)
    runs = n_all.max(axis=1)
    uniform = np.all(n_all == runs[:, None], axis=1)
    full = c == runs[:, None]
    missing = np.all(c == 0, axis=1)
    exact = uniform & np.all(full | (c == 0), axis=1) & ~missing & (runs > 0)
    k = full.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(full, m, 0.0).sum(axis=1) / np.where(k > 0, k, 1)
    return (np.where(exact, out, np.nan), np.where(exact, runs, 0).astype(np.int64),
            int(np.count_nonzero(~exact & ~missing & (runs > 0))))


@holding_output_lock(make_parent=False)
def bin_file(inp, out, bin_s: float, *, prov: dict, command: str = "") -> dict:
    """Convert a per-step ensemble file into a binned one (bins of bin_s seconds).

    Exact: the blocks (copied bit for bit), runs_done, snapshots, and per bin the mean over runs
    of each run's bin average and its count wherever every run has the same finite samples in
    the bin (always for V, rattlers; for lambda unless some runs lack lambda at a step where
    others have it: such bins are NaN with count 0, counted in the attribute ``inexact_bins``).
    Not recoverable from per-step moments: the variance over runs of the bin averages (it needs
    the covariances between the steps of a bin), so ``<q>_var`` and ``<q>_m2`` are NaN and listed
    in the record attribute ``unavailable``.  Returns {"bins": {...}, "out": path}."""
    out = Path(out)
    _refuse_output(out, [inp])
    e = read_stored(inp)
    if e.attrs.get("sampling") == "bin":
        raise _fail(e.path, f"field sampling = 'bin': the file is binned already "
                            f"(bins of {float(e.attrs.get('bin_width', 0)):g} s)")
    records, unavailable, info = {}, {}, {}
    for name, part in e.records.items():
        dt = float(part.model_dt if part.model_dt is not None else part.dt)
        steps = steps_per_bin(bin_s, dt)
        nb = part.t.size // steps
        if nb < 1:
            raise _fail(e.path, f"record {name}/ ({part.t.size * dt:g} s) is shorter than --bin {bin_s:g} s")
        all_count = part.stats["V"].count
        stats, n_inexact = {}, {}
        for q, s in part.stats.items():
            mean, count, n_inexact[q] = _bin_exact_mean(s.mean_or_nan(), s.count, all_count, steps)
            stats[q] = RunningStats(count, np.where(count > 0, mean, 0.0), np.full(nb, np.nan))
        t0 = float(part.t[0])
        new = RecordPart(t=bin_times(t0, dt, steps, nb), dt=steps * dt, stop_time=part.stop_time,
                         stats=stats, block_t=part.block_t, block_steps=part.block_steps,
                         block_run_index=part.block_run_index, blocks=part.blocks,
                         bin_steps=steps, model_dt=dt)
        if n_inexact["V"]:
            raise _fail(e.path, f"record {name}/: the number of runs changes within a bin; "
                                "cannot bin an unfinished ensemble")
        records[name] = new
        unavailable[name] = sorted(f"{q}_{k}" for q in stats for k in ("var", "m2"))
        info[name] = {"bins": nb, "inexact_lambda_bins": n_inexact["lambda"]}
    attrs = dict(e.attrs, sampling="bin", bin_width=steps * dt, steps_per_bin=steps)
    history = e.sessions + [{"package_version": prov["package_version"], "git_commit": prov["git_commit"],
                             "started": prov["created"], "binned_from": e.path.name, "command": command}]
    write_stored(out, attrs, records, unavailable, e.snapshot_index, e.snapshots, prov, history,
                 e.runs_done, e.failed, int(e.attrs.get("n_runs_requested", len(e.runs_done))),
                 extra={"command": command, "binned_from": json.dumps(_input_entry(e))})
    with h5py.File(out, "r+") as f:  # small attributes on a fresh file: no checkpoint churn
        for name, d in info.items():
            f[name].attrs["inexact_bins"] = int(d["inexact_lambda_bins"])
    return {"bins": info, "out": str(out)}


def stored_block_rows(path, indices=None) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    """Block rows of the runs `indices` (default: all) of a file: {index: {record: {q: (B,) for q
    in BLOCK_QUANTITIES, "t": (B,) block centres [s]}}}, each q in the unit of OBSERVABLES[q]
    ("lambda" [1/s], "V", "V_drum" [m/s]); an optional quantity (OPTIONAL_BLOCK_QUANTITIES) only
    for runs that have it (files and runs from before it existed do not); GranchaosError for an
    index the file does not hold."""
    ens = read_ensemble(path)
    wanted = sorted(int(i) for i in ens.runs_done) if indices is None else [int(i) for i in indices]
    out = {}
    for i in wanted:
        out[i] = {}
        for name, rec in ens.records.items():
            rows = np.nonzero(rec.block_run_index == i)[0]
            if rows.size != 1:
                raise _fail(path, f"run {i} is not in {name}/blocks/run_index")
            out[i][name] = {q: rec.blocks[q][rows[0]] for q in BLOCK_QUANTITIES
                            if q not in OPTIONAL_BLOCK_QUANTITIES
                            or not np.isnan(rec.blocks[q][rows[0]]).all()}
            out[i][name]["t"] = rec.block_t
    return out


def first_difference(stored: dict, fresh: dict) -> str | None:
    """None if every block row is bitwise equal (NaN where NaN), else 'record/blocks/q block b
    (t = ... s): stored X, recomputed Y; largest difference D'."""
    for name in sorted(stored):
        if name not in fresh:
            return f"record {name}/ was not recomputed"
        for q in [q for q in BLOCK_QUANTITIES if q in stored[name]]:
            a, b = np.asarray(stored[name][q]), np.asarray(fresh[name][q])
            if a.shape != b.shape:
                return f"{name}/blocks/{q}: {a.size} blocks stored, {b.size} recomputed"
            same = (a == b) | (np.isnan(a) & np.isnan(b))
            same &= np.signbit(a) == np.signbit(b)
            if not same.all():
                k = int(np.nonzero(~same)[0][0])
                with np.errstate(invalid="ignore"):
                    d = np.abs(a - b)
                biggest = float(np.nanmax(np.where(same, 0.0, np.where(np.isnan(d), np.inf, d))))
                unit = OBSERVABLES[q].unit
                return (f"{name}/blocks/{q} block {k} (t = {stored[name]['t'][k]:.6g} s): stored "
                        f"{a[k]!r}, recomputed {b[k]!r}; largest difference {biggest:.3g} {unit}")
    return None
