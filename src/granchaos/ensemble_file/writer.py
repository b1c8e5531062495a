"""Writing ensemble files: records, snapshots, identity and bookkeeping, and the atomic
:func:`checkpoint` (temporary sibling + ``os.replace``, held under the output lock).
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import uuid
from pathlib import Path

import h5py
import numpy as np

from ..errors import GranchaosError
from ..integrity import create_checked
from .records import Accumulated, Meta, RecordPart
from .schema import (ATTRIBUTE_UNITS, BLOCK_QUANTITIES, FORMAT, MISSING_ALLOWED, OBSERVABLES,
                     _BLOCK_CHUNK_ROWS, _INDEX_CHUNK, _LIBVER, as_str, bin_edges, count_name,
                     fixed, held_observables, seed_attr)


def _write_record(g: h5py.Group, part: RecordPart) -> None:
    g.attrs["dt"] = part.dt
    g.attrs["t0"] = float(part.t[0])
    g.attrs["model_dt"] = float(part.model_dt if part.model_dt is not None else part.dt)
    if part.stop_time is not None:
        g.attrs["stop_time"] = float(part.stop_time)
    if part.binned:
        g.attrs["sampling"] = "bin"
        g.attrs["bin_width"] = part.dt
        g.attrs["steps_per_bin"] = int(part.bin_steps)
        edges = bin_edges(float(part.t[0]) - 0.5 * (part.bin_steps - 1) * part.model_dt,
                          part.model_dt, part.bin_steps, part.t.size)
        g.attrs["bin_origin"] = float(edges[0])
        g.attrs["bin_edges"] = edges
        g.attrs["bin_time"] = "mean of the times of the bin's steps"
    else:
        g.attrs["sampling"] = "step"
    g.attrs["observables"] = json.dumps(list(part.stats))
    g.attrs["attribute_units"] = json.dumps(ATTRIBUTE_UNITS)
    create_checked(g, "t", data=part.t).attrs["units"] = "s"
    for q in part.stats:
        ob = OBSERVABLES[q]
        create_checked(g, f"{q}_mean", shape=part.t.shape, dtype="f8").attrs["units"] = ob.unit
        create_checked(g, f"{q}_var", shape=part.t.shape, dtype="f8").attrs["units"] = ob.var_unit
        # Chan's M2 itself, so that --resume and merges continue the sums exactly.
        create_checked(g, f"{q}_m2", shape=part.t.shape, dtype="f8").attrs["units"] = ob.var_unit
    create_checked(g, "lambda_count", shape=part.t.shape, dtype="i8").attrs["units"] = "1"
    create_checked(g, "count", shape=part.t.shape, dtype="i8").attrs["units"] = "1"
    _ensure_statistics(g, part)
    b = g.create_group("blocks")
    b.attrs["steps_per_block"] = int(part.block_steps)
    create_checked(b, "t", data=part.block_t).attrs["units"] = "s"
    nb = part.block_t.size
    create_checked(b, "run_index", shape=(0,), maxshape=(None,), dtype="i8",
                     chunks=(_INDEX_CHUNK,)).attrs["units"] = "1"
    for q in BLOCK_QUANTITIES:
        _create_blocks(b, q, nb)


def _create_blocks(b: h5py.Group, q: str, nb: int, rows: int = 0) -> None:
    """The extensible (rows, nb) dataset blocks/q [unit of q], NaN in its first rows."""
    ds = create_checked(b, q, shape=(rows, nb), maxshape=(None, nb), dtype="f8",
                        chunks=(_BLOCK_CHUNK_ROWS, max(nb, 1)), compression="gzip",
                        compression_opts=4, shuffle=True)
    ds.attrs["units"] = OBSERVABLES[q].unit
    if rows:
        ds[...] = np.nan


def _ensure_statistics(g: h5py.Group, part: RecordPart) -> None:
    """Create the statistics datasets of the part's observables that the group lacks (all of
    them for a new group; PR, lambda_all, lambda_si when fresh runs are merged into a file
    written before they existed) and record the observables held."""
    for q in part.stats:
        ob = OBSERVABLES[q]
        for suffix, unit in (("mean", ob.unit), ("var", ob.var_unit), ("m2", ob.var_unit)):
            if f"{q}_{suffix}" not in g:
                create_checked(g, f"{q}_{suffix}", shape=part.t.shape, dtype="f8").attrs["units"] = unit
        if count_name(q) not in g:
            create_checked(g, count_name(q), shape=part.t.shape, dtype="i8").attrs["units"] = "1"
    held = json.dumps(held_observables(g))
    # Rewritten only when it changes (every new variable-length string attribute written into an
    # existing file leaks a 4 KiB heap collection; checkpoints rewrite records thousands of times).
    if as_str(g.attrs.get("observables")) != held:
        g.attrs["observables"] = held


def _counts_of(part: RecordPart) -> dict[str, np.ndarray]:
    """The count datasets of a part ({"count": ..., "lambda_count": ..., "PR_count": ...});
    GranchaosError if an observable that cannot be missing has a count of its own (a non-finite
    V would be a blow-up, reported before this)."""
    count = part.stats["V"].count
    for q, s in part.stats.items():
        if q not in MISSING_ALLOWED and not np.array_equal(s.count, count):
            raise GranchaosError(f"observable {q} has non-finite samples; cannot store it")
    out = {"count": count}
    out.update({count_name(q): s.count for q, s in part.stats.items() if q in MISSING_ALLOWED})
    return out


def _update_record(g: h5py.Group, part: RecordPart) -> None:
    """Overwrite the statistics (same shapes) and append the blocks not yet written."""
    _ensure_statistics(g, part)
    for q, s in part.stats.items():
        g[f"{q}_mean"][...] = s.mean_or_nan()
        g[f"{q}_var"][...] = s.variance(ddof=0)
        g[f"{q}_m2"][...] = s.m2
    for name, count in _counts_of(part).items():
        g[name][...] = count
    if part.block_run_index:
        b = g["blocks"]
        n0, n1 = b["run_index"].shape[0], len(part.block_run_index)
        b["run_index"].resize((n0 + n1,))
        b["run_index"][n0:] = np.asarray(part.block_run_index, np.int64)
        for q in BLOCK_QUANTITIES:
            if q not in b:  # an optional quantity the file's older runs lack: NaN rows for them
                _create_blocks(b, q, b["t"].shape[0], rows=n0)
            b[q].resize((n0 + n1, b[q].shape[1]))
            b[q][n0:] = np.stack(part.blocks[q])


def write_snapshots(f: h5py.File, index: int, snaps: dict[str, dict]) -> None:
    """(Re)write snapshots/ from run `index`'s snapshot dicts (SI; ``record_time`` [s])."""
    if "snapshots" in f:
        del f["snapshots"]
    g = f.create_group("snapshots")
    g.attrs["run_index"] = int(index)
    units = {"positions": "m", "velocities": "m/s", "diameters": "m", "is_wall": "1"}
    for name, snap in snaps.items():
        s = g.create_group(name)
        for key, unit in units.items():
            create_checked(s, key, data=snap[key]).attrs["units"] = unit
        if "weights" in snap:  # w_i of the first tangent vector (runs with a perturbation)
            create_checked(s, "weights", data=snap["weights"]).attrs["units"] = "1"
        for key in ("spearman_speed", "spearman_contacts"):
            if key in snap:
                s.attrs[key] = float(snap[key])
        s.attrs["time"] = float(snap["record_time"])
        s.attrs["time_units"] = "s"
        s.attrs["simulation_time"] = float(snap["time"])
        s.attrs["angle_deg"] = float(snap["angle_deg"])
        s.attrs["run_index"] = int(index)


def fsync(path: Path) -> None:
    """Flush the file or directory `path` to disk (os.fsync; best effort where the OS refuses)."""
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def tmp_path(out: Path) -> Path:
    """A temporary sibling of `out` (removed by :func:`remove_stale_temps` if its writer died)."""
    return out.with_name(f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def remove_stale_temps(out: Path) -> None:
    """Delete temporary files of `out` left by a process that was killed while writing."""
    for tmp in out.parent.glob(f".{out.name}.tmp-*"):
        try:
            pid = int(tmp.name[len(out.name) + 6:].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except (ValueError, OSError):
            pass


def new_file(path: Path) -> h5py.File:
    """A new, empty ensemble HDF5 file (dense attributes, persistent free-space manager)."""
    return h5py.File(path, "w", libver=_LIBVER, fs_strategy="fsm", fs_persist=True)


def write_identity(f: h5py.File, meta: Meta) -> None:
    """The attributes fixed at creation: format, kind, config, seed, sampling, first run."""
    f.attrs["format"] = FORMAT
    f.attrs["kind"] = meta.kind
    f.attrs["config"] = meta.config.to_json()
    f.attrs["seed"] = seed_attr(meta.seed)
    f.attrs["sampling"] = "step" if meta.bin_s is None else "bin"
    if meta.bin_s is not None:
        f.attrs["bin_width"] = meta.bin_steps * float(meta.config.model.dt)
        f.attrs["steps_per_bin"] = int(meta.bin_steps)
    f.attrs["first_run"] = int(meta.first)


def write_bookkeeping(f: h5py.File, prov: dict, runs_done, n_requested: int, failed: dict,
                      history: list, command: str = "") -> None:
    """The attributes rewritten at every checkpoint (fixed-length strings, see :func:`fixed`)."""
    f.attrs["package_version"] = fixed(prov["package_version"])
    f.attrs["git_commit"] = fixed(prov["git_commit"])
    for key in ("python_version", "numpy_version", "numba_version", "llvmlite_version"):
        if key in prov:  # the toolchain that made the bits (granchaos.formats.run_file.toolchain_versions)
            f.attrs[key] = fixed(prov[key])
    f.attrs["created"] = fixed(prov["created"])  # time of the last write
    f.attrs["runs_done"] = np.sort(np.asarray(list(runs_done), np.int64))
    f.attrs["n_runs_requested"] = int(n_requested)
    f.attrs["runs_failed"] = fixed(json.dumps({str(k): v for k, v in sorted(failed.items())}))
    f.attrs["sessions"] = fixed(json.dumps(history))
    if command:
        f.attrs["command"] = fixed(command)


def checkpoint(out: Path, meta: Meta, acc: Accumulated, exists: bool, history: list[dict],
               prov: dict) -> None:
    """Write everything merged so far into `out` atomically: build the new version in a temporary
    sibling (a copy of the current file updated in place, or a fresh file) and os.replace it."""
    tmp = tmp_path(out)
    try:
        if exists:
            _copy_last_checkpoint(out, acc, tmp)
        with (h5py.File(tmp, "r+", libver=_LIBVER) if exists else new_file(tmp)) as f:
            if not exists:
                write_identity(f, meta)
            n_requested = len(set(meta.requested) | set(acc.runs_done) | set(acc.failed))
            write_bookkeeping(f, prov, acc.runs_done, n_requested, acc.failed, history,
                              meta.command)
            for name, part in acc.records.items():
                if name not in f:
                    _write_record(f.create_group(name), part)
                _update_record(f[name], part)
            if acc.snapshots_dirty:
                write_snapshots(f, acc.snapshot_index, acc.snapshots)
        fsync(tmp)
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise checkpoint_failed(out, acc, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _hold_open(out, acc)
    for part in acc.records.values():  # the blocks are in the file now
        part.block_run_index = []
        part.blocks = {q: [] for q in BLOCK_QUANTITIES}
    acc.unwritten = 0
    acc.snapshots_dirty = False


def _hold_open(out: Path, acc: Accumulated) -> None:
    """Keep the checkpoint just written open, so that its data survive the file's deletion
    (the inode lives while a descriptor is open) and the next checkpoint can still copy it."""
    acc.close()
    try:
        acc.held = open(out, "rb")
    except OSError:
        acc.held = None


def _copy_last_checkpoint(out: Path, acc: Accumulated, tmp: Path) -> None:
    """Copy the last checkpoint into `tmp`: from the descriptor held open since it was written
    (the same bytes, also when `out` was deleted or replaced meanwhile), else from `out`."""
    if acc.held is None:
        shutil.copyfile(out, tmp)
        return
    if not out.exists():
        print(f"granchaos: {out} was deleted while the ensemble ran; writing it again from its "
              "last checkpoint (still open) and the runs merged since", file=sys.stderr)
    acc.held.seek(0)
    with open(tmp, "wb") as dst:
        shutil.copyfileobj(acc.held, dst, 1 << 20)


def checkpoint_failed(out: Path, acc: Accumulated, exc: OSError) -> GranchaosError:
    """The one-line error of a checkpoint that could not be written (disk full, quota, a
    read-only or vanished directory): what failed, and what the file on disk still holds."""
    why = exc.strerror or " ".join(str(exc).split())
    kept = len(acc.runs_done) + len(acc.failed) - acc.unwritten
    return GranchaosError(
        f"cannot write the checkpoint of {out} ({why}); {out} still holds its last checkpoint "
        f"({kept} runs), the {acc.unwritten} runs merged since are not saved: fix the cause "
        "(free space, permissions) and continue with the same command and --resume")
