"""The one declared list of per-step observables of a run (the owner of their names and units).

Every per-step observable flows from the compiled loop's record (:class:`granchaos.stepping.
StepRecord`, reduced units) to a :class:`granchaos.simulation.Recording` (SI), to the datasets of
a run file (:mod:`granchaos.io`, :mod:`granchaos.runstream`) and to the statistics of an ensemble
file (:mod:`granchaos.ensemble_file`) through the :class:`Observable` entries below -- name,
unit, dtype, the unit kind that converts it, where it comes from -- instead of one special case
per observable.  Bin averages are the mean of a bin's finite samples for every observable
(:func:`granchaos.stats.block_means`).

The spectrum observables ``lambda_1 .. lambda_k`` (local exponents from QR, only for
``lyapunov.vectors = k > 1``) and their running time averages ``lambda_q_running`` are declared
per k by :func:`spectrum_observables`.
"""
from __future__ import annotations

import re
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
    observables that may be missing) and its blocks read as NaN rows where absent."""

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
               "exclusion)", added=True),
    Observable("lambda_si", "lam_si", "1/s", "1/s^2", "f8", "lam_si", "rate", True,
               "growth rate over the non-rattlers with the metric in SI units (m, m/s)",
               added=True),
    Observable("V_drum", "V_drum", "m/s", "m^2/s^2", "f8", "speed_drum", "velocity", False,
               "global speed sqrt(sum_i |v_i - omega z x (r_i - c)|^2) over the mobile disks in "
               "the frame turning with the drum (= V with the drum at rest)",
               blocks=True, added=True),
)
"""The per-step observables of every run, in storage order (after the time axis t [s])."""

BY_NAME: dict[str, Observable] = {ob.name: ob for ob in RUN_OBSERVABLES}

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
    """Every per-step observable of a run with k tangent vectors."""
    return RUN_OBSERVABLES + spectrum_observables(k)


def spectrum_width(names) -> int:
    """k of a record whose dataset names include lambda_1 .. lambda_k (0 if none)."""
    k = 0
    while f"lambda_{k + 1}" in names:
        k += 1
    return k
