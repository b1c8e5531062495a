"""The contact law of Eq. (1) as a public API: its coefficients and its forces with their JVP.

Owns :class:`ContactParams` (k_n, gamma_n, gamma_t, mu in reduced units; Table 1 by default),
:func:`contact_forces` and :func:`contact_force_jvp` (their directional derivative).  Both
functions work in reduced units on any configuration of disks (walls as given; pairs of two
walls are skipped) and validate their input before calling the compiled law
(kernels/contact.py).  The package exports all three (``granchaos.contact_forces``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config
from .kernels.contact import accumulate_forces, accumulate_forces_jvp
from .kernels.neighbors import build_pairs
from .units import reduce_model


@dataclass(frozen=True)
class ContactParams:
    """Coefficients of Eq. (1) in reduced units: k_n [m_s g/d_s], gamma_n, gamma_t
    [m_s/sqrt(d_s/g)], mu [1]."""

    kn: float
    gamma_n: float
    gamma_t: float
    mu: float

    @classmethod
    def table1(cls) -> "ContactParams":
        """Table 1 of the paper in reduced units (k_n = 565.97, gamma_n = 8.7308, gamma_t = 6.8927,
        mu = 0.44)."""
        return cls(*reduce_model(Config().model).contact_params)

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.kn, self.gamma_n, self.gamma_t, self.mu)


def _as_params(params) -> tuple[float, float, float, float]:
    if params is None:
        return ContactParams.table1().as_tuple()
    if isinstance(params, ContactParams):
        return params.as_tuple()
    if isinstance(params, dict):
        try:
            return ContactParams(**params).as_tuple()
        except TypeError as exc:
            raise ValueError(f"params: {exc}") from None
    raise TypeError("params must be None, a ContactParams or a dict with kn, gamma_n, gamma_t, mu")


def _as_vectors(name: str, a, m: int | None = None) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    if m is not None and arr.shape[0] != m:
        raise ValueError(f"{name} has {arr.shape[0]} rows, expected {m}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _prepare(positions, velocities, diameters, is_wall):
    pos = _as_vectors("positions", positions)
    m = pos.shape[0]
    vel = _as_vectors("velocities", velocities, m)
    diam = np.ascontiguousarray(diameters, dtype=np.float64)
    if diam.shape != (m,):
        raise ValueError(f"diameters must have shape ({m},), got {diam.shape}")
    if not np.all(diam > 0):
        raise ValueError("diameters must be positive")
    wall = np.zeros(m, np.uint8) if is_wall is None else np.asarray(is_wall, bool).astype(np.uint8)
    if wall.shape != (m,):
        raise ValueError(f"is_wall must have shape ({m},), got {wall.shape}")
    # A tiny skin keeps touching pairs (delta = 0 exactly) in the list; the kernel tests delta <= 0.
    skin = 1e-9 * float(diam.max())
    pairs, npairs = build_pairs(pos, diam, wall, skin, np.zeros((4 * m + 16, 2), np.int64))
    return pos, vel, diam, pairs, npairs


def contact_forces(positions, velocities, diameters, *, is_wall=None, params=None,
                   coulomb_cap: str = "total") -> np.ndarray:
    """Contact forces of Eq. (1) on every disk, reduced units [m_s g], shape (N, 2).

    positions (N, 2) [d_s], velocities (N, 2) [sqrt(g d_s)], diameters (N,) [d_s]; is_wall (N,)
    bool marks disks whose mutual pairs are skipped; params: ContactParams, dict or None (Table 1).
    No gravity is included.  Disks do not rotate, so only translational velocities enter.
    coulomb_cap: "total" (mu |f_n|, the default) or "elastic" (mu k_n |delta|), as the config
    field model.coulomb_cap.
    """
    pos, vel, diam, pairs, npairs = _prepare(positions, velocities, diameters, is_wall)
    force = np.zeros_like(pos)
    kn, gn, gt, mu = _as_params(params)
    accumulate_forces(pos, vel, diam, pairs, npairs, kn, gn, gt, mu, force,
                      np.zeros(pos.shape[0], np.int64), _elastic(coulomb_cap))
    return force


def contact_force_jvp(positions, velocities, diameters, dpositions, dvelocities, *,
                      is_wall=None, params=None, coulomb_cap: str = "total") -> np.ndarray:
    """Directional derivative dF = dF/dr . dr + dF/dv . dv of :func:`contact_forces`, shape (N, 2).

    Reduced units [m_s g per unit of the direction].  dpositions, dvelocities (N, 2) perturb every
    disk, walls included (the integrator passes zero for walls).  Exact wherever Eq. (1) is
    differentiable, i.e. away from delta = 0, v_t = 0 and gamma_t |v_t| = mu |f_n|.
    """
    pos, vel, diam, pairs, npairs = _prepare(positions, velocities, diameters, is_wall)
    m = pos.shape[0]
    dpos = _as_vectors("dpositions", dpositions, m)
    dvel = _as_vectors("dvelocities", dvelocities, m)
    force = np.zeros_like(pos)
    dforce = np.zeros_like(pos)
    kn, gn, gt, mu = _as_params(params)
    accumulate_forces_jvp(pos, vel, dpos, dvel, diam, pairs, npairs, kn, gn, gt, mu, force, dforce,
                          np.zeros(m, np.int64), np.zeros(3, np.int64), _elastic(coulomb_cap))
    return dforce


def _elastic(coulomb_cap: str) -> bool:
    if coulomb_cap not in ("total", "elastic"):
        raise ValueError(f"coulomb_cap = {coulomb_cap!r} must be 'total' or 'elastic'")
    return coulomb_cap == "elastic"
