"""The finite-perturbation runs file (format ``granchaos-finite-runs/1``): binned per-run
:class:`~granchaos.formats.finite_records.FiniteRecord`\\ s of many runs of one protocol, the
paired ensemble of two-trajectory and tangent growth rates (granchaos.finite_lyapunov).

Layout: attrs format, config (canonical JSON, SI), protocol, ensemble_seed, runs (R,) (the run
indices, increasing), bin [s], command, provenance; one group per record and inside it one group
``every_<n>`` per renormalisation interval length n, attrs every [1], dt [s], datasets epsilons
(E,) [1], t (B,) [s] (bin centres), lam_eps and lam_eps_nr (R, E, B) [1/s], lam_tangent_all,
lam_tangent (R, B) [1/s] and V (R, B) [m/s], each with its units attribute and a checksum.

A run is added by rewriting the file atomically with the run in its place (:func:`add_run`):
the file is complete after every run, so a stopped loop resumes from the runs it holds.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from ..errors import GranchaosError
from ..integrity import create_checked, read_dataset
from .finite_records import FINITE_UNITS, FiniteRecord
from .run_file import atomic_path, provenance

FORMAT = "granchaos-finite-runs/1"
SERIES = ("lam_eps", "lam_eps_nr", "lam_tangent_all", "lam_tangent", "V")
IDENTITY = ("config", "protocol", "ensemble_seed", "bin")
"""Root attributes every run of one file shares (a run of another is refused)."""

Runs = dict[str, dict[int, FiniteRecord]]
"""{record name: {n: FiniteRecord whose series carry a leading run axis (R, ...)}}."""


def read_runs(path) -> tuple[dict, Runs]:
    """(root attrs with runs as an int array, records) of a runs file; GranchaosError (one line)
    for a file of another format."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise GranchaosError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise GranchaosError(f"{path}: not a {FORMAT} file "
                                 f"(format {f.attrs.get('format')!r})")
        attrs = dict(f.attrs)
        attrs["runs"] = np.atleast_1d(np.asarray(attrs["runs"], dtype=np.int64))
        out: Runs = {}
        for name in f:
            out[name] = {}
            for key, g in f[name].items():
                data = {k: read_dataset(g[k]) for k in ("epsilons", "t", *SERIES)}
                out[name][int(g.attrs["every"])] = FiniteRecord(
                    int(g.attrs["every"]), float(g.attrs["dt"]), **data)
    return attrs, out


def write_runs(path, identity: dict, runs, records: Runs, command: str) -> None:
    """Write a runs file (atomically): identity {config, protocol, ensemble_seed, bin}, the run
    indices (R,), records {record: {n: FiniteRecord with (R, ...) series}}."""
    path = Path(path)
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        for k in IDENTITY:
            f.attrs[k] = identity[k]
        f.attrs["bin_units"] = "s"
        f.attrs["runs"] = np.asarray(runs, dtype=np.int64)
        f.attrs["command"] = command
        f.attrs.update(provenance())
        for name, by_n in records.items():
            grp = f.create_group(name)
            for n, rec in sorted(by_n.items()):
                g = grp.create_group(f"every_{n}")
                g.attrs["every"] = n
                g.attrs["dt"] = rec.dt
                g.attrs["dt_units"] = "s"
                for k in ("epsilons", "t", *SERIES):
                    d = create_checked(g, k, data=getattr(rec, k))
                    d.attrs["units"] = FINITE_UNITS[k]
    os.replace(tmp, path)


def run_indices(path) -> np.ndarray:
    """The run indices a runs file holds (empty when it does not exist)."""
    if not Path(path).exists():
        return np.zeros(0, dtype=np.int64)
    return read_runs(path)[0]["runs"]


def add_run(path, identity: dict, index: int, run: dict[str, list[FiniteRecord]],
            command: str) -> None:
    """Add run `index` (its binned records {record: [FiniteRecord per n]}) to the runs file at
    path, made if it does not exist.  GranchaosError (one line, file unchanged) for a run the
    file holds already, another config / protocol / seed / bin, or other records, intervals or
    epsilons."""
    index = int(index)
    new = {name: {rec.every: _stack([rec]) for rec in recs} for name, recs in run.items()}
    if not Path(path).exists():
        write_runs(path, identity, [index], new, command)
        return
    attrs, old = read_runs(path)
    runs, merged = _join(path, attrs, old, identity, [index], new)
    write_runs(path, identity, runs, merged, command)


def read_many(paths) -> tuple[dict, Runs]:
    """(root attrs of the first file with runs of all, records) of the runs files of one study
    read together, runs in index order, as if one file held them (a study computed in several
    files, e.g. one per worker).  GranchaosError (one line) for no file, or files of another
    config / protocol / seed / bin, other records, intervals or epsilons, or a run in two."""
    paths = list(paths)
    if not paths:
        raise GranchaosError("no runs file given")
    attrs, runs = read_runs(paths[0])
    for path in paths[1:]:
        more_attrs, more = read_runs(path)
        twice = np.intersect1d(attrs["runs"], more_attrs["runs"])
        if twice.size:
            raise GranchaosError(f"{path}: run {twice[0]} is in an earlier file too "
                                 "(one copy of each run)")
        identity = {k: more_attrs[k] for k in IDENTITY}
        attrs["runs"], runs = _join(path, attrs, runs, identity, more_attrs["runs"], more)
    return attrs, runs


def _join(path, attrs: dict, old: Runs, identity: dict, new_runs, new: Runs):
    """(run indices, records) of the runs `old` (root attrs attrs) and `new` (runs new_runs, of
    identity) together, in index order; GranchaosError naming path where they do not belong
    to one study (see :func:`add_run`)."""
    for k in IDENTITY:
        if not _same(attrs[k], identity[k]):
            raise GranchaosError(f"{path}: its {k} differs from this run's; "
                                 "write the run into another file")
    runs = attrs["runs"]
    new_runs = np.asarray(new_runs, dtype=np.int64)
    twice = np.intersect1d(runs, new_runs)
    if twice.size:
        raise GranchaosError(f"{path} holds run {twice[0]} already")
    if set(old) != set(new) or any(set(old[r]) != set(new[r]) for r in old):
        raise GranchaosError(f"{path}: its records and intervals differ from this run's")
    both = np.concatenate([runs, new_runs])
    order = np.argsort(both, kind="stable")
    merged = {}
    for name, by_n in old.items():
        merged[name] = {}
        for n, rec in by_n.items():
            add = new[name][n]
            if not (np.array_equal(rec.epsilons, add.epsilons) and rec.t.size == add.t.size):
                raise GranchaosError(f"{path}: record {name}, every {n}: other epsilons or "
                                     "bins than this run's")
            merged[name][n] = FiniteRecord(
                rec.every, rec.dt, rec.epsilons, rec.t,
                *(np.concatenate([getattr(rec, k), getattr(add, k)])[order] for k in SERIES))
    return both[order], merged


def _same(a, b) -> bool:
    if isinstance(a, (bytes, np.bytes_)):
        a = a.decode()
    if isinstance(b, str) and b.startswith("{"):
        return json.loads(str(a)) == json.loads(b)
    if isinstance(b, float):
        return float(a) == b
    return a == b


def _stack(recs: list[FiniteRecord]) -> FiniteRecord:
    first = recs[0]
    return FiniteRecord(first.every, first.dt, first.epsilons, first.t,
                        *(np.stack([getattr(r, k) for r in recs]) for k in SERIES))
