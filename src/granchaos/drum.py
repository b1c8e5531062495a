"""Drum geometry: the wall polygon, its rigid rotation and the random initial fill (Section II.2).

The drum is n wall disks of diameter d_w on the vertices of a regular n-gon of side d_w, centred at
the origin, so the circumradius is R = d_w / (2 sin(pi/n)).  The walls move as one rigid body: wall k
sits at R (cos(2 pi k/n + theta), sin(2 pi k/n + theta)) for drum angle theta.  N mobile disks, half
small and half large (the extra one small when N is odd), are placed at random without overlap in
the free interior (radius R - d_w/2).  All lengths here are reduced (unit d_s).

:class:`DrumGeometry` is the drum seen through the geometry contract (:mod:`granchaos.geometry`):
one ring (group 0) of the paper's polygon, returning exactly the arrays of :func:`wall_phases`,
:func:`random_fill` and :func:`granchaos.stepping.new_state`.
"""
from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .geometry import Fill, Geometry, Schedule, Walls, register
from .kernels.fill import place_disks
from .units import ReducedModel, reduce_model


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



@register("drum")
class DrumGeometry(Geometry):
    """The rotating drum (``[geometry] kind = "drum"``, the default): one ring of ``n_wall`` wall
    disks on the circle of radius R (reduced units), turning with the drum's constant angular
    velocity ``model.omega`` from t = 0 (the protocols start and stop the rotation between calls
    of :func:`granchaos.stepping.advance`, not through this schedule)."""

    def __init__(self, model: ReducedModel):
        self.model = model

    @classmethod
    def from_config(cls, config) -> "DrumGeometry":
        """The drum of a :class:`granchaos.config.Config` (its ``[model]`` table)."""
        return cls(reduce_model(config.model))

    @property
    def n_mobile(self) -> int:
        return self.model.n_mobile

    @property
    def gravity(self) -> float:
        return self.model.gravity

    def walls(self) -> Walls:
        """n_wall disks of diameter d_w at radius R, phases 2 pi k/n, all in group 0."""
        n = self.model.n_wall
        return Walls(radius=np.full(n, self.model.radius), phase=wall_phases(n),
                     group=np.zeros(n, np.int64), diameter=np.full(n, self.model.d_wall),
                     center=np.zeros(2))

    def schedules(self) -> tuple[Schedule, ...]:
        """The drum turning at model.omega [rad per sqrt(d_s/g)] from t = 0."""
        return (Schedule.constant(self.model.omega),)

    def fill(self, rng: np.random.Generator) -> Fill:
        """:func:`random_fill` (no compression: fill diameters are the target diameters)."""
        pos, diam = random_fill(self.model, rng)
        return Fill(positions=pos, diameters=diam, fill_diameters=diam, fill_scale=1.0)

    def contains(self, positions, diameters) -> np.ndarray:
        """|r| + d/2 <= R - d_w/2: the disk lies inside the free interior."""
        r = np.hypot(*np.asarray(positions, float).reshape(-1, 2).T)
        return r + 0.5 * np.asarray(diameters, float) <= self.free_radius

    @property
    def free_radius(self) -> float:
        """Radius R - d_w/2 [d_s] of the free interior."""
        return self.model.radius - 0.5 * self.model.d_wall

    @property
    def free_area(self) -> float:
        """pi (R - d_w/2)^2 [d_s^2], the area of :func:`granchaos.config.fill_fraction`."""
        return float(np.pi * self.free_radius ** 2)
