"""The finite-perturbation records file (format ``granchaos-finite/1``) and its in-memory type
:class:`FiniteRecord` (computed by :mod:`granchaos.finite_lyapunov`).

Layout: attrs format, config (canonical JSON, SI), seed, provenance; one group ``every_<n>`` per
renormalisation interval length n, attrs every [1], dt [s], datasets epsilons, t, lam_eps,
lam_eps_nr, lam_tangent_all, lam_tangent, V, each with attrs units (FINITE_UNITS) and a checksum.
Written atomically (a temporary sibling, then os.replace).
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ..integrity import create_checked, read_dataset
from .run_file import atomic_path, provenance


@dataclass
class FiniteRecord:
    """Per renormalisation interval k (K intervals of `every` steps; SI units).

    t (K,) [s]: end of interval k since the record started; epsilons (E,) [1, reduced metric];
    lam_eps (E, K) [1/s]: ln(D_k/eps)/(n dt) over all mobile disks; lam_eps_nr (E, K) [1/s]: the
    same over the reference's non-rattlers at t_k; lam_tangent_all (K,) [1/s]: the tangent
    vector's growth over the interval over all mobile disks (mean of lam_all); lam_tangent (K,)
    [1/s]: mean over the interval's steps of the record lambda (the configured growth rate);
    V (K,) [m/s]: mean global speed over the interval."""

    every: int
    dt: float  # s, time step
    epsilons: np.ndarray
    t: np.ndarray
    lam_eps: np.ndarray
    lam_eps_nr: np.ndarray
    lam_tangent_all: np.ndarray
    lam_tangent: np.ndarray
    V: np.ndarray
    units: dict = field(default_factory=lambda: dict(FINITE_UNITS))

    def window_mean(self, name: str, start: float, stop: float) -> np.ndarray:
        """Mean of a series over the intervals ending in [start, stop) s, NaNs skipped (an (E,)
        array for lam_eps/lam_eps_nr, a scalar array otherwise)."""
        keep = (self.t >= start) & (self.t < stop)
        x = getattr(self, name)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a window of NaNs only: NaN
            return np.nanmean(x[..., keep], axis=-1)

    def binned(self, width: float) -> "FiniteRecord":
        """The record in bins of `width` seconds, each the mean (NaNs skipped) of the B whole
        intervals it holds, t the bin centres [s]; the intervals past the last whole bin are
        dropped.  ValueError unless width is a whole number B >= 1 of intervals (every dt)."""
        span = self.every * self.dt
        per = intervals_per_bin(width, self.every, self.dt)
        nbins = self.t.size // per

        def mean(x):
            x = np.asarray(x)[..., : nbins * per]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a bin of NaNs only: NaN
                return np.nanmean(x.reshape(*x.shape[:-1], nbins, per), axis=-1)

        t = (np.arange(nbins) + 0.5) * per * span
        return FiniteRecord(self.every, self.dt, self.epsilons, t, mean(self.lam_eps),
                            mean(self.lam_eps_nr), mean(self.lam_tangent_all),
                            mean(self.lam_tangent), mean(self.V))


def intervals_per_bin(width: float, every: int, dt: float) -> int:
    """The whole number B >= 1 of renormalisation intervals of `every` steps of dt [s] in a bin
    of `width` [s] (to 1e-9 relative); ValueError naming both otherwise."""
    span = every * dt
    per = round(width / span) if span > 0 else 0
    if not (per >= 1 and math.isclose(per * span, width, rel_tol=1e-9)):
        raise ValueError(f"bin {width:g} s is not a whole number of intervals of "
                         f"{every} steps ({span:g} s)")
    return per


FINITE_UNITS = {"t": "s", "epsilons": "1", "lam_eps": "1/s", "lam_eps_nr": "1/s",
                "lam_tangent_all": "1/s", "lam_tangent": "1/s", "V": "m/s", "dt": "s",
                "every": "1"}
"""Units of the FiniteRecord fields (stored as dataset attributes)."""


def write_finite(path, config, seed, records: list[FiniteRecord]) -> None:
    """An HDF5 file of finite-perturbation records (one group per renormalisation interval
    length, ``every_<n>``): each dataset with its unit; config, seed and provenance as file
    attributes."""
    path = Path(path)
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = "granchaos-finite/1"
        f.attrs["config"] = config.to_json()
        f.attrs["seed"] = str(seed)
        f.attrs.update(provenance())
        for rec in records:
            g = f.create_group(f"every_{rec.every}")
            g.attrs["every"] = rec.every
            g.attrs["dt"] = rec.dt
            g.attrs["dt_units"] = "s"
            for name in ("epsilons", "t", "lam_eps", "lam_eps_nr", "lam_tangent_all",
                         "lam_tangent", "V"):
                d = create_checked(g, name, data=getattr(rec, name))
                d.attrs["units"] = FINITE_UNITS[name]
    os.replace(tmp, path)


def read_finite(path) -> tuple[dict, list[FiniteRecord]]:
    """(attrs, records) of a file written by :func:`write_finite`."""
    out = []
    with h5py.File(path, "r") as f:
        attrs = dict(f.attrs)
        for name in sorted(f):
            g = f[name]
            out.append(FiniteRecord(int(g.attrs["every"]), float(g.attrs["dt"]),
                                    *(read_dataset(g[k]) for k in ("epsilons", "t", "lam_eps",
                                                         "lam_eps_nr", "lam_tangent_all",
                                                         "lam_tangent", "V"))))
    return attrs, out
