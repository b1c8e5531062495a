"""The paper's reduced unit system and every SI <-> reduced conversion.

Table 1 of Maghsoodi & Luijten (2016): the unit of length is the small-disk diameter d_s, the unit
of mass is the small-disk mass m_s = rho * pi * (d_s/2)^2 * h, and the unit of energy is m_s * g * d_s
(the potential energy gained by lifting a small disk by one diameter).  Hence g = 1 in reduced
units, the unit of time is sqrt(d_s / g) and the unit of velocity is sqrt(g * d_s).

With Table 1 (d_s = 1.2e-2 m, rho = 1060 kg/m^3, h = 6.35e-3 m) and standard gravity
g = 9.80665 m/s^2 this gives the reduced values printed in Table 1 (k_n = 565.97, gamma_n = 8.7308,
gamma_t = 6.8927); g = 9.81 m/s^2 would not (k_n = 565.78).

No other module converts units: kernels work in reduced units only, the public API speaks SI.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

STANDARD_GRAVITY = 9.80665
"""Standard gravity [m/s^2]; reproduces the reduced values of Table 1."""

# SI unit of each physical kind, as stored in output attributes.
SI_UNITS = {
    "length": "m",
    "mass": "kg",
    "time": "s",
    "velocity": "m/s",
    "acceleration": "m/s^2",
    "force": "N",
    "energy": "J",
    "torque": "N*m",
    "stiffness": "N/m",
    "damping": "kg/s",
    "rate": "1/s",
    "density": "kg/m^3",
    "angular_velocity": "rad/s",
    "dimensionless": "1",
}


@dataclass(frozen=True)
class UnitSystem:
    """Reduced units built from the small-disk diameter, the small-disk mass and gravity.

    Attributes:
        length: unit of length d_s [m].
        mass: unit of mass m_s [kg].
        g: gravitational acceleration [m/s^2] (equal to 1 in reduced units).
    """

    length: float
    mass: float
    g: float

    @classmethod
    def from_small_disk(cls, diameter: float, height: float, density: float, g: float) -> "UnitSystem":
        """Unit system of a small disk of `diameter` [m], `height` [m] and `density` [kg/m^3]."""
        mass = density * math.pi * (0.5 * diameter) ** 2 * height
        return cls(length=diameter, mass=mass, g=g)

    @property
    def time(self) -> float:
        """Unit of time sqrt(d_s/g) [s]."""
        return math.sqrt(self.length / self.g)

    def scale(self, kind: str) -> float:
        """SI value [SI_UNITS[kind]] of one reduced unit of the given physical kind."""
        try:
            return self._scales[kind]
        except KeyError:
            raise ValueError(f"unknown physical kind {kind!r}; known: "
                             f"{', '.join(self._scales)}") from None

    @functools.cached_property
    def _scales(self) -> dict[str, float]:
        """{kind: SI value of one reduced unit}, computed once (the fields are frozen)."""
        L, M, T = self.length, self.mass, self.time
        return {
            "length": L,
            "mass": M,
            "time": T,
            "velocity": L / T,
            "acceleration": L / T**2,
            "force": M * L / T**2,
            "energy": M * L**2 / T**2,
            "torque": M * L**2 / T**2,
            "stiffness": M / T**2,
            "damping": M / T,
            "rate": 1.0 / T,
            "density": M / L**3,
            "angular_velocity": 1.0 / T,
            "dimensionless": 1.0,
        }

    def to_reduced(self, value, kind: str):
        """Convert an SI value (scalar or array) of the given kind to reduced units."""
        return value / self.scale(kind)

    def to_si(self, value, kind: str):
        """Convert a reduced value (scalar or array) of the given kind to SI units."""
        return value * self.scale(kind)


@dataclass(frozen=True)
class ReducedModel:
    """The model of :class:`granchaos.config.ModelParams` in reduced units (what kernels see).

    Lengths in d_s, masses in m_s, times in sqrt(d_s/g), g = 1 along -y.
    """

    units: UnitSystem
    n_mobile: int
    n_wall: int
    d_small: float
    d_large: float
    d_wall: float
    m_small: float
    m_large: float
    kn: float
    gamma_n: float
    gamma_t: float
    mu: float
    dt: float
    gravity: float
    skin: float
    radius: float  # circumradius of the wall polygon
    omega: float  # signed angular velocity of the drum (negative = clockwise)
    friction: str = "viscous"  # tangential law: "viscous" (Eq. (1)) or "spring" (with history)
    kt: float = 0.0  # tangential spring constant k_t [m_s g / d_s] (used by "spring")
    rotation: bool = False  # disks rotate (angular velocity and torque per disk)
    coulomb_cap: str = "total"  # Eq. (1)'s Coulomb limit: mu |f_n| ("total") or mu k_n |delta|

    @property
    def elastic_cap(self) -> bool:
        """True when Eq. (1)'s Coulomb limit uses the elastic normal force alone, mu k_n |delta|
        (config model.coulomb_cap = "elastic")."""
        return self.coulomb_cap == "elastic"

    @property
    def frictional(self) -> bool:
        """True when the model needs the spring/rotation engine (anything but plain Eq. (1))."""
        return self.friction != "viscous" or self.rotation

    def steps(self, seconds: float) -> int:
        """Number of time steps [1] closest to a duration given in seconds."""
        return int(round(self.units.to_reduced(seconds, "time") / self.dt))

    @property
    def contact_params(self) -> tuple[float, float, float, float]:
        """(k_n, gamma_n, gamma_t, mu) of Eq. (1) in reduced units."""
        return (self.kn, self.gamma_n, self.gamma_t, self.mu)


def circumradius(model) -> float:
    """Radius [m] of the circle through the wall-disk centres of a
    :class:`granchaos.config.ModelParams` (SI).

    The regular n-gon of side d_w has circumradius d_w / (2 sin(pi/n)) (Section II.2); an explicit
    ``drum_diameter`` overrides it.
    """
    if model.drum_diameter > 0:
        return 0.5 * model.drum_diameter
    return model.d_wall / (2.0 * math.sin(math.pi / model.n_wall))


def mass_of_disk(diameter: float, model) -> float:
    """Mass [kg] of a disk of `diameter` [m]: rho * pi * (d/2)^2 * h."""
    return model.density * math.pi * (0.5 * diameter) ** 2 * model.height


def effective_mass(m_i: float, m_j: float) -> float:
    """Reduced mass m_ij = m_i m_j / (m_i + m_j) of a contact (any mass unit)."""
    return m_i * m_j / (m_i + m_j)


def contact_frequency(k_n: float, gamma_n: float, m_ij: float) -> float:
    """Damped normal-contact angular frequency omega = sqrt(k_n/m_ij - gamma_n^2/(4 m_ij^2)).

    Section II.2.  Units follow the inputs (SI: rad/s).  Returns NaN for an overdamped contact.
    """
    arg = k_n / m_ij - gamma_n**2 / (4.0 * m_ij**2)
    return math.sqrt(arg) if arg > 0 else math.nan


def small_pair_contact_time(model) -> float:
    """Contact time tau = pi/omega [s] of two small disks, the shortest of all pairs (Section II.2)."""
    m_s = mass_of_disk(model.d_small, model)
    return math.pi / contact_frequency(model.k_n, model.gamma_n, effective_mass(m_s, m_s))


def fill_fraction(model) -> float:
    """Area fraction of the mobile disks in the free interior of the drum (radius R - d_w/2)."""
    n_small = model.n_mobile - model.n_mobile // 2
    n_large = model.n_mobile // 2
    area = math.pi / 4 * (n_small * model.d_small**2 + n_large * model.d_large**2)
    inner = circumradius(model) - 0.5 * model.d_wall
    return area / (math.pi * inner**2)


def angular_velocity(model) -> float:
    """Signed drum angular velocity [rad/s] of a :class:`granchaos.config.ModelParams`: 2 pi / T,
    negative for clockwise rotation."""
    sign = -1.0 if model.sense == "clockwise" else 1.0
    return sign * 2.0 * math.pi / model.period


def reduce_model(model) -> ReducedModel:
    """Convert a :class:`granchaos.config.ModelParams` (SI) to reduced units."""
    u = UnitSystem.from_small_disk(model.d_small, model.height, model.density, model.g)
    L = u.length
    return ReducedModel(
        units=u,
        n_mobile=model.n_mobile,
        n_wall=model.n_wall,
        d_small=1.0,
        d_large=model.d_large / L,
        d_wall=model.d_wall / L,
        m_small=1.0,
        m_large=(model.d_large / L) ** 2,
        kn=u.to_reduced(model.k_n, "stiffness"),
        gamma_n=u.to_reduced(model.gamma_n, "damping"),
        gamma_t=u.to_reduced(model.gamma_t, "damping"),
        mu=model.mu,
        dt=u.to_reduced(model.dt, "time"),
        gravity=1.0,
        skin=model.skin / L,
        radius=circumradius(model) / L,
        omega=u.to_reduced(angular_velocity(model), "angular_velocity"),
        friction=model.friction,
        kt=u.to_reduced(model.k_t, "stiffness"),
        rotation=bool(model.rotation),
        coulomb_cap=model.coulomb_cap,
    )


@dataclass(frozen=True)
class ReducedCell:
    """The ``[geometry]`` table of a couette cell (:class:`granchaos.config.GeometryParams`, SI)
    in the reduced units of the model's small disk (what :mod:`granchaos.couette` and kernels see).

    Lengths in d_s, times in sqrt(d_s/g), angular velocities in rad per sqrt(d_s/g), gravity in
    units of the model's g (0 for a horizontal cell).  Each ring's schedule is (times, omegas):
    omega from each time on, 0 before the first (:class:`granchaos.geometry.Schedule`).
    """

    r_inner: float
    r_outer: float
    d_wall: float
    phi: float
    small_fraction: float
    fill_phi: float
    gravity: float
    inner_schedule: tuple[tuple[float, ...], tuple[float, ...]]
    outer_schedule: tuple[tuple[float, ...], tuple[float, ...]]


def _ring_schedule(u: UnitSystem, omega: float, start: float, stop: float):
    """(times, omegas) reduced of a ring turning at omega [rad/s] from start [s] to stop [s]
    (stop < 0: never stops)."""
    w = u.to_reduced(omega, "angular_velocity")
    t0 = u.to_reduced(start, "time")
    if stop < 0:
        return (t0,), (w,)
    return (t0, u.to_reduced(stop, "time")), (w, 0.0)


def reduce_cell(geometry, model) -> ReducedCell:
    """Convert a couette :class:`granchaos.config.GeometryParams` (SI) to the reduced units of
    the :class:`granchaos.config.ModelParams` (SI) it goes with."""
    u = UnitSystem.from_small_disk(model.d_small, model.height, model.density, model.g)
    L = u.length
    return ReducedCell(
        r_inner=geometry.r_inner / L,
        r_outer=geometry.r_outer / L,
        d_wall=geometry.d_wall / L,
        phi=geometry.phi,
        small_fraction=geometry.small_fraction,
        fill_phi=geometry.fill_phi,
        gravity=u.to_reduced(geometry.gravity, "acceleration"),
        inner_schedule=_ring_schedule(u, geometry.inner_omega, geometry.inner_start,
                                      geometry.inner_stop),
        outer_schedule=_ring_schedule(u, geometry.outer_omega, geometry.outer_start,
                                      geometry.outer_stop),
    )


NM_PER_M = 1e9
"""Nanometres in a metre (exact in float64): H5MD trajectories store lengths in nm, a length
unit MDAnalysis reads (it knows no metre)."""


def metres_to_nm(x):
    """Lengths [m] -> [nm], one correctly rounded product per value."""
    return x * NM_PER_M


def nm_to_metres(x):
    """Lengths [nm] -> [m], one correctly rounded quotient per value (within 1 ulp of the
    metres that were converted)."""
    return x / NM_PER_M
