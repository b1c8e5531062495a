"""The layout of ``granchaos-ensemble/1``: its names, units and sampling (no I/O of runs).

The declared observables a record stores (:data:`OBSERVABLES`, :data:`BIN_OBSERVABLES`), the
records a protocol kind has (:data:`RECORDS_OF_KIND`, from the protocol registry), dataset and
attribute names and units, and the sampling helpers (:func:`steps_per_bin`, :func:`bin_times`,
:func:`run_series`) that turn one run's per-step series into what a record accumulates.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import h5py
import numpy as np

from ..errors import GranchaosError
from ..integrity import read_dataset
from ..observables import Observable, is_spectrum, run_observables, spectrum_observable
from ..protocols import protocol_names, record_names, records_of
from ..stats import block_means


FORMAT = "granchaos-ensemble/1"
"""Root attribute ``format`` of an ensemble file (per-step and binned files alike)."""


class _RecordsOfKind(Mapping):
    """{protocol name: its record names} of the registered protocols (a live view of the
    registry in :mod:`granchaos.protocols`)."""

    def __getitem__(self, kind):
        if kind not in protocol_names():
            raise KeyError(kind)
        return records_of(kind)

    def __iter__(self):
        return iter(protocol_names())

    def __len__(self):
        return len(protocol_names())


RECORDS_OF_KIND = _RecordsOfKind()
"""The records (HDF5 groups) each protocol kind produces, from the protocol registry."""


def file_records(h5, kind: str) -> list[str]:
    """The records of protocol `kind` that the open file (or group) `h5` holds, in the
    protocol's order (every registered record name if `kind` is not registered)."""
    names = RECORDS_OF_KIND[kind] if kind in RECORDS_OF_KIND else record_names()
    return [name for name in names if name in h5]


class _Observables(Mapping):
    """The declared observables by name (a live view of :func:`granchaos.observables.
    run_observables`, registered ones included), which also resolves the spectrum's lambda_1,
    lambda_2, ... (present in the records of ensembles with lyapunov.vectors = k > 1) by
    ``[]`` (``in`` and iteration give the declared ones only)."""

    def __getitem__(self, name):
        for ob in run_observables():
            if ob.name == name:
                return ob
        ob = spectrum_observable(name) if isinstance(name, str) else None
        if ob is None:
            raise KeyError(name)
        return ob

    def __contains__(self, name) -> bool:
        return any(ob.name == name for ob in run_observables())

    def __iter__(self):
        return iter([ob.name for ob in run_observables()])

    def __len__(self):
        return len(run_observables())


class _Names(Sequence):
    """The names of the declared observables that satisfy `keep` (a live, read-only sequence:
    an observable registered later is in it; ``+`` with a tuple gives a tuple)."""

    def __init__(self, keep, spectrum: bool = False):
        self._keep, self._spectrum = keep, spectrum

    def _names(self) -> tuple[str, ...]:
        return tuple(ob.name for ob in run_observables() if self._keep(ob))

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self):
        return len(self._names())

    def __contains__(self, name) -> bool:
        return name in self._names() or (self._spectrum and isinstance(name, str)
                                         and is_spectrum(name))

    def __add__(self, other):
        return self._names() + tuple(other)

    def __radd__(self, other):
        return tuple(other) + self._names()

    def __eq__(self, other):
        return tuple(self) == tuple(other)

    def __hash__(self):
        return hash(self._names())

    def __repr__(self):
        return repr(self._names())


OBSERVABLES: Mapping[str, Observable] = _Observables()
"""Every per-step observable an ensemble can keep, by dataset name (``<name>_mean`` ...), from
the declared list of :mod:`granchaos.observables` (registered ones included).  Files written
before PR, lambda_all and lambda_si existed (the shipped reference chunks) hold the first five,
files written before V_drum existed the first eight; they still read, resume, merge and verify: a
merge keeps the union of the observables, an observable a file lacks contributing count 0 (its
``<q>_count`` counts only the runs that had it)."""

STEP_OBSERVABLES = _Names(lambda ob: ob.step_file)
"""Observables of a per-step file (each costs 3 x 8 bytes per step: ~24 MB per pair record)."""

BIN_OBSERVABLES = _Names(lambda ob: True)
"""Observables of a binned file (all of them: a few kB per record each)."""

MISSING_ALLOWED = _Names(lambda ob: ob.missing or ob.added, spectrum=True)
"""Observables whose samples may be non-finite (missing data, with a count of their own:
``lambda_count``, ``PR_count``, ``lambda_1_count``, ...), and the observables added after the
first files were written (their count is that of the runs that had them: ``V_drum_count``);
every other observable counts the runs merged (``count``).  Every lambda_q of the spectrum is
in it (NaN on the steps without a QR)."""


def held_observables(g) -> list[str]:
    """The observables whose statistics a record group holds (fixed ones first, then the
    spectrum's lambda_1 .. lambda_k in order)."""
    fixed = [q for q in OBSERVABLES if f"{q}_m2" in g]
    spectrum = sorted((name[:-3] for name in g if name.endswith("_m2") and is_spectrum(name[:-3])),
                      key=lambda q: int(q.split("_")[1]))
    return fixed + spectrum


BLOCK_QUANTITIES = _Names(lambda ob: ob.blocks)
"""Quantities whose per-run block averages are stored (``blocks/lambda``, ``blocks/V``,
``blocks/V_drum``)."""

OPTIONAL_BLOCK_QUANTITIES = _Names(lambda ob: ob.blocks and ob.added)
"""Block quantities that files written before them lack: read as NaN rows (a run computed then
has no value), and a file that gains runs with them gets the dataset, NaN in the older rows."""


def block_rows(b, q: str, read=None) -> np.ndarray:
    """The (runs, nblocks) block averages of quantity q [unit of OBSERVABLES[q]] in a ``blocks``
    group b, as read(b, q) returns them (default: :func:`granchaos.integrity.read_dataset` of
    b[q]); for an optional quantity (:data:`OPTIONAL_BLOCK_QUANTITIES`) the file does not hold,
    NaN rows of shape (len(b["run_index"]), len(b["t"])) (the runs computed before it existed have
    no value).  The one definition of that rule (the analysis reader and the merge use it); any
    other missing q is read(b, q)'s to refuse (default: KeyError)."""
    if q in b or q not in OPTIONAL_BLOCK_QUANTITIES:
        return read_dataset(b[q]) if read is None else read(b, q)
    return np.full((b["run_index"].shape[0], b["t"].shape[0]), np.nan)

ATTRIBUTE_UNITS = {"dt": "s", "t0": "s", "stop_time": "s", "bin_width": "s", "bin_origin": "s",
                   "bin_edges": "s", "model_dt": "s"}
"""Units of the numeric attributes of a record group (stored as JSON in ``attribute_units``)."""

UNAVAILABLE_ATTR = "unavailable"
"""Record attribute: JSON list of the datasets that hold NaN because the file's data cannot give
them (e.g. the variances over runs of bin averages in a file binned from per-step statistics)."""

_INDEX_CHUNK = 4096

_BLOCK_CHUNK_ROWS = 256

_LIBVER = ("v108", "latest")  # dense attribute storage: runs_done may exceed 64 KiB

# Files are created with a persistent free-space manager, so that the space of the attributes and
# snapshots rewritten at every checkpoint is reused (otherwise each checkpoint would leak the old
# runs_done, ~0.5 MB at 70,000 runs).
BIN_TOLERANCE = 1e-6
"""A bin width must be a whole number of time steps to this relative tolerance."""


def steps_per_bin(bin_s: float, dt: float) -> int:
    """Time steps in a bin of `bin_s` seconds at step `dt` [s]; GranchaosError unless bin_s is a
    positive whole multiple of dt (to BIN_TOLERANCE)."""
    if not (isinstance(bin_s, (int, float)) and math.isfinite(bin_s) and bin_s > 0):
        raise GranchaosError(f"--bin {bin_s!r} must be a positive number of seconds")
    ratio = bin_s / dt
    if not ratio < 2.0 ** 53:  # int(round(inf)) overflows; beyond 2^53 steps no bin is exact
        raise GranchaosError(f"--bin {bin_s:g} s is {ratio:g} time steps of model.dt = {dt:g} s: "
                             "far longer than any record")
    steps = int(round(ratio))
    if steps < 1 or abs(steps * dt - bin_s) > BIN_TOLERANCE * bin_s:
        raise GranchaosError(f"--bin {bin_s:g} s is not a whole number of time steps of "
                             f"model.dt = {dt:g} s (e.g. {max(steps, 1) * dt:g} s)")
    return steps


def record_times(rec, dt: float) -> np.ndarray:
    """The stored time axis of a per-step record: t0 + dt * arange(K) [s] with t0 = rec.t[0]
    (the end of its first step); equal to rec.t up to rounding."""
    k = rec.t.size
    t0 = float(rec.t[0]) if k else 0.0
    return t0 + float(dt) * np.arange(k)


def bin_times(t0: float, dt: float, steps: int, n_bins: int) -> np.ndarray:
    """Time [s] of each bin: the mean of the times of its steps, t0 + dt (steps k + (steps-1)/2)."""
    return t0 + dt * (steps * np.arange(n_bins) + 0.5 * (steps - 1))


def bin_edges(t0: float, dt: float, steps: int, n_bins: int) -> np.ndarray:
    """Edges [s] of the bins: bin k holds the steps ending in (edge_k, edge_k+1], i.e. the
    samples at t0 + dt * j for j in [k steps, (k+1) steps); edge_0 = t0 - dt."""
    return (t0 - dt) + dt * steps * np.arange(n_bins + 1)


def run_series(rec, names, bin_steps: int | None) -> dict[str, np.ndarray]:
    """What one run contributes to a record, float64 per observable in `names`: its per-step
    series (bin_steps None), or its bin averages -- the mean of its finite samples in each bin of
    bin_steps consecutive steps (NaN if none; a trailing partial bin is dropped)."""
    out = {}
    for q in names:
        x = np.asarray(OBSERVABLES[q].values(rec), np.float64)
        out[q] = x if bin_steps is None else block_means(x, bin_steps)
    return out


def seed_attr(seed: int):
    """The ensemble seed as stored: int64 when it fits, else its decimal string."""
    return seed if seed <= np.iinfo(np.int64).max else str(seed)


def fixed(text: str) -> np.bytes_:
    """A fixed-length UTF-8 string attribute value (every new variable-length string written
    into an existing file costs a fresh 4 KiB global-heap collection that is never reused)."""
    return np.bytes_(text.encode("utf-8"))


def count_name(q: str) -> str:
    """The dataset counting the samples of observable q: ``lambda_count`` or ``count``."""
    return f"{q}_count" if q in MISSING_ALLOWED else "count"


def _one_line(text) -> str:
    return " ".join(str(text).split())


def as_str(value) -> str | None:
    """An HDF5 attribute value as str (bytes decoded as UTF-8), None stays None."""
    if value is None:
        return None
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return as_str(value[()])
    return str(value)


def decoded_attrs(attrs) -> dict:
    """{name: value} of an HDF5 attribute set, string values (str, bytes, np.bytes_) as str."""
    return {k: (as_str(v) if isinstance(v, (bytes, str, np.bytes_)) else v)
            for k, v in attrs.items()}


def file_sampling(f: h5py.File) -> tuple[str, int | None]:
    """("step", None) or ("bin", steps per bin) of an open ensemble file (absent = per step)."""
    sampling = as_str(f.attrs.get("sampling")) or "step"
    if sampling == "bin":
        return sampling, int(f.attrs["steps_per_bin"])
    return "step", None


def canonical_config(text) -> str:
    """The canonical JSON of a stored config: parsed and re-serialised through
    :class:`granchaos.config.Config`, so that a file written before a config field existed
    (absent there: its default, which reproduces the results without the field) compares equal
    to one written after.  Text that is not a valid config is returned unchanged (and then
    differs)."""
    from ..config import Config

    text = as_str(text)
    try:
        return Config.from_json(text).to_json()
    except Exception:  # noqa: BLE001 - an invalid stored config simply does not match
        return text
