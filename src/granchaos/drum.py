"""Drum geometry: the wall polygon, its rigid rotation and the random initial fill (Section II.2).

The drum is n wall disks of diameter d_w on the vertices of a regular n-gon of side d_w, centred at
the origin, so the circumradius is R = d_w / (2 sin(pi/n)).  The walls move as one rigid body: wall k
sits at R (cos(2 pi k/n + theta), sin(2 pi k/n + theta)) for drum angle theta.  N mobile disks, half
small and half large (the extra one small when N is odd), are placed at random without overlap in
the free interior (radius R - d_w/2).  All lengths here are reduced (unit d_s).
"""
from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .kernels.fill import place_disks
from .units import ReducedModel


def wall_phases(n_wall: int) -> np.ndarray:
    """Angles 2 pi k / n [rad] of the n wall disks at drum angle 0, shape (n,)."""
    return 2.0 * np.pi * np.arange(n_wall) / n_wall


def wall_positions(model: ReducedModel, theta: float) -> np.ndarray:
    """Wall-disk centres (n, 2) [d_s] at drum angle theta [rad]."""
    ang = wall_phases(model.n_wall) + theta
    return model.radius * np.column_stack([np.cos(ang), np.sin(ang)])


def wall_velocities(model: ReducedModel, theta: float, omega: float) -> np.ndarray:
    """Wall-disk velocities (n, 2) [sqrt(g d_s)] for angle theta and angular velocity omega."""
    ang = wall_phases(model.n_wall) + theta
    return omega * model.radius * np.column_stack([-np.sin(ang), np.cos(ang)])


def mobile_diameters(model: ReducedModel, rng: np.random.Generator) -> np.ndarray:
    """Diameters (N,) [d_s] of the mobile disks, 1:1 small:large in a random order."""
    n_large = model.n_mobile // 2
    diam = np.full(model.n_mobile, model.d_small)
    diam[:n_large] = model.d_large
    return rng.permutation(diam)


def random_fill(model: ReducedModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random non-overlapping positions (N, 2) [d_s] and diameters (N,) [d_s] inside the drum.

    Disks are placed one by one at uniform random points of the free interior, rejecting any
    candidate that overlaps a placed disk or the wall ring.
    """
    diam = mobile_diameters(model, rng)
    budget = 400 * model.n_mobile + 10_000
    r = np.sqrt(rng.random(budget))
    phi = 2.0 * np.pi * rng.random(budget)
    candidates = np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    free_radius = model.radius - 0.5 * model.d_wall
    pos, placed = place_disks(diam, candidates, free_radius)
    if placed < model.n_mobile:
        raise ConfigError(
            f"model.n_mobile = {model.n_mobile}: disks cannot fit; the random fill placed only "
            f"{placed} after {budget} tries")
    return pos, diam
