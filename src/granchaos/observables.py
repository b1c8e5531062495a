"""The one declared list of per-step observables of a run (the owner of their names and units).

Every per-step observable flows from the compiled loop's record (:class:`granchaos.stepping.
StepRecord`, reduced units) to a :class:`granchaos.simulation.Recording` (SI), to the datasets of
a run file (:mod:`granchaos.formats.run_file`, :mod:`granchaos.formats.run_stream`) and to the statistics of an ensemble
file (:mod:`granchaos.ensemble_file`) through the :class:`Observable` entries below -- name,
unit, dtype, the unit kind that converts it, where it comes from -- instead of one special case
per observable.  Bin averages are the mean of a bin's finite samples for every observable
(:func:`granchaos.stats.block_means`).

The spectrum observables ``lambda_1 .. lambda_k`` (local exponents from QR, only for
``lyapunov.vectors = k > 1``) and their running time averages ``lambda_q_running`` are declared
per k by :func:`spectrum_observables`.  One more observable derived from these (e.g. a kinetic
energy from V) is declared at run time with :func:`register` (or :func:`registered`, for a
block), without editing the package.
"""
from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observable:
    """One per-step observable.

    name: dataset name in run and ensemble files; attr: the Recording attribute (and column,
    for the (K, k) spectrum arrays); kernel: the StepRecord attribute it is converted from (None
    for derived ones); kind: the :meth:`granchaos.units.UnitSystem.to_si` kind (None: a count or
    a pure number); unit, var_unit: SI units of the values and of their variance over runs;
    dtype: per-step storage type; missing: samples may be non-finite (NaN = no value at this
    step); doc: one line for docs and dataset attributes.

    Where ensemble files keep it (:mod:`granchaos.ensemble_file.schema` reads these flags):
    step_file: also in per-step ensemble files (binned files keep every observable); blocks: the
    per-run block averages are stored (``blocks/<name>``, what bootstraps over runs use); added:
    declared after the first ensemble files were written (the shipped reference's first chunks),
    so files without it must still merge: it has a count of its own (``<name>_count``, as the
    observables that may be missing) and its blocks read as NaN rows where absent.

    derive: for an observable computed in Python (kernel None), ``derive(values, sim) -> (K,)``
    in its SI unit, vectorised over the K steps of one compiled call (no per-step loop):
    values maps the name of every observable declared before it to its SI series of those
    steps (e.g. ``values["V"]`` [m/s]), sim is the :class:`granchaos.simulation.Simulation`
    (config, model, state at the end of the call).  Declared with :func:`register`."""

    name: str
    attr: str
    unit: str
    var_unit: str
    dtype: str
    kernel: str | None
    kind: str | None
    missing: bool
    doc: str
    column: int | None = None
    step_file: bool = False
    blocks: bool = False
    added: bool = False
    derive: Callable | None = None

    def values(self, rec) -> np.ndarray:
        """This observable's per-step series in a Recording (or any object with its attr)."""
        x = getattr(rec, self.attr)
        return x if self.column is None else x[:, self.column]


RUN_OBSERVABLES: tuple[Observable, ...] = (
    Observable("V", "V", "m/s", "m^2/s^2", "f8", "speed", "velocity", False,
               "global speed sqrt(sum_i |v_i|^2) over the mobile disks",
               step_file=True, blocks=True),
    Observable("lambda", "lam", "1/s", "1/s^2", "f8", "lam", "rate", True,
               "local Lyapunov exponent of Section II.3 (non-rattlers, reduced metric)",
               step_file=True, blocks=True),
    Observable("rattlers", "rattlers", "1", "1", "i8", "rattlers", None, False,
               "mobile disks with 0 or 1 contacts", step_file=True),
    Observable("contacts", "contacts", "1", "1", "i8", "contacts", None, False,
               "touching pairs"),
    Observable("max_overlap", "max_overlap", "1", "1", "f8", "max_overlap", None, False,
               "largest overlap -delta/min(d_i, d_j) of any pair"),
    Observable("PR", "pr", "1", "1", "f8", "pr", None, True,
               "participation ratio (sum w_i)^2/(N sum w_i^2) of the first tangent vector",
               added=True),
    Observable("lambda_all", "lam_all", "1/s", "1/s^2", "f8", "lam_all", "rate", True,
               "growth rate of the first tangent vector over all mobile disks (no rattler "
               "exclusion; its time average is the largest global exponent)", blocks=True,
               added=True),
    Observable("lambda_si", "lam_si", "1/s", "1/s^2", "f8", "lam_si", "rate", True,
               "growth rate over the non-rattlers with the metric in SI units (m, m/s)",
               added=True),
    Observable("V_drum", "V_drum", "m/s", "m^2/s^2", "f8", "speed_drum", "velocity", False,
               "global speed sqrt(sum_i |v_i - omega z x (r_i - c)|^2) over the mobile disks in "
               "the frame turning with the drum (= V with the drum at rest)",
               blocks=True, added=True),
    Observable("T_ring0", "T_ring0", "N*m", "N^2*m^2", "f8", "torque_0", "torque", True,
               "z-torque about the centre exerted by the mobile disks on wall ring 0 (the "
               "drum's wall; a couette cell's inner ring), Eq. (1)'s forces at the wall-disk "
               "centres, with friction or rotation at the contact points (NaN with k > 1 "
               "vectors)",
               blocks=True, added=True),
    Observable("T_ring1", "T_ring1", "N*m", "N^2*m^2", "f8", "torque_1", "torque", True,
               "z-torque about the centre exerted by the mobile disks on wall ring 1 (a couette "
               "cell's outer ring; NaN with one ring)", blocks=True, added=True),
)
"""The per-step observables of every run, in storage order (after the time axis t [s])."""

_REGISTERED: list[Observable] = []


def run_observables() -> tuple[Observable, ...]:
    """The per-step observables of every run now: the built-in :data:`RUN_OBSERVABLES`, then
    those declared with :func:`register`, in storage order.  Every consumer (Recording, run
    files, run streams, ensemble records, merge, readers) iterates this, never a name."""
    return RUN_OBSERVABLES + tuple(_REGISTERED)


def register(ob: Observable) -> Observable:
    """Declare one more per-step observable without editing the package: a derived one
    (``kernel=None``, ``derive`` set: see :class:`Observable`), float64, stored as an ``added``
    observable (files without it still read and merge; its count is its own).  Runs started
    after this call record it, and ensemble files bin, merge and read it (in this process: a
    process pool must register it in its workers too, e.g. from an imported module).  Returns
    `ob`; ValueError for a name or attribute already declared or without ``derive``."""
    if ob.kernel is not None or ob.derive is None:
        raise ValueError(f"observable {ob.name!r}: register() takes a derived observable "
                         "(kernel=None, derive set); a kernel reduction is declared in "
                         "RUN_OBSERVABLES (docs/architecture.md)")
    taken = {o.name for o in run_observables()} | {o.attr for o in run_observables()}
    if ob.name in taken or ob.attr in taken or is_spectrum(ob.name) or ob.attr in _RESERVED:
        raise ValueError(f"observable {ob.name!r} (attr {ob.attr!r}) is already declared")
    if not ob.added:
        raise ValueError(f"observable {ob.name!r}: a registered observable must be added=True "
                         "(files written without it must still read and merge)")
    _REGISTERED.append(ob)
    return ob


def unregister(name: str) -> None:
    """Remove the observable `name` declared with :func:`register` (KeyError if none)."""
    for i, ob in enumerate(_REGISTERED):
        if ob.name == name:
            del _REGISTERED[i]
            return
    raise KeyError(name)


@contextmanager
def registered(ob: Observable) -> Iterator[Observable]:
    """``with registered(Observable(...)) as ob:`` -- :func:`register` for the block only."""
    register(ob)
    try:
        yield ob
    finally:
        unregister(ob.name)


_RESERVED = frozenset({"t", "local", "running", "snapshots", "series", "k"})
"""Recording attributes that are not per-step observables."""


class _ByName(Mapping):
    """{name: Observable} of :func:`run_observables` (a live view: registered ones included)."""

    def __getitem__(self, name):
        for ob in run_observables():
            if ob.name == name:
                return ob
        raise KeyError(name)

    def __iter__(self):
        return iter([ob.name for ob in run_observables()])

    def __len__(self):
        return len(run_observables())


BY_NAME: Mapping[str, Observable] = _ByName()

LEGACY_NAMES = tuple(ob.name for ob in RUN_OBSERVABLES if not ob.added)
"""The observables of files written before PR, lambda_all and lambda_si existed (the shipped
reference chunks): V, lambda, rattlers, contacts, max_overlap; readers treat the others (the
``added`` ones) as absent there, never as an error."""


def spectrum_observables(k: int) -> tuple[Observable, ...]:
    """lambda_1 .. lambda_k [1/s] (local exponents ln R_qq / (m dt) on the steps that end with a
    QR, NaN on the others) and lambda_q_running [1/s] (their running time averages since the
    tangent vectors were initialised), for k > 1 vectors; () for k = 1."""
    if k <= 1:
        return ()
    out = []
    for q in range(k):
        out.append(Observable(f"lambda_{q + 1}", "local", "1/s", "1/s^2", "f8", None, "rate",
                              True, f"local exponent {q + 1} from the diagonal of R (QR)", q))
    for q in range(k):
        out.append(Observable(f"lambda_{q + 1}_running", "running", "1/s", "1/s^2", "f8", None,
                              "rate", True, f"running time average of lambda_{q + 1}", q))
    return tuple(out)


_SPECTRUM_NAME = re.compile(r"lambda_([1-9][0-9]*)(_running)?$")


def spectrum_observable(name: str) -> Observable | None:
    """The declared spectrum observable called `name` (lambda_q or lambda_q_running), else None."""
    m = _SPECTRUM_NAME.match(name)
    if m is None:
        return None
    q = int(m.group(1))
    return spectrum_observables(max(q, 2))[(q - 1) + (max(q, 2) if m.group(2) else 0)]


def is_spectrum(name: str) -> bool:
    """True for lambda_1, lambda_2, ... (and their _running averages)."""
    return _SPECTRUM_NAME.match(name) is not None


def observables_for(k: int = 1) -> tuple[Observable, ...]:
    """Every per-step observable of a run with k tangent vectors (registered ones included)."""
    return run_observables() + spectrum_observables(k)


def spectrum_width(names) -> int:
    """k of a record whose dataset names include lambda_1 .. lambda_k (0 if none)."""
    k = 0
    while f"lambda_{k + 1}" in names:
        k += 1
    return k
