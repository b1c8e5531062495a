"""Typed, validated parameters in SI units with Table 1 of the paper as defaults.

A TOML file may override any field, grouped in the tables ``[model]``, ``[settle]``,
``[protocol]``, ``[lyapunov]`` and ``[geometry]`` (and ``[cluster]`` for Slurm runs).  Every field is in SI units; its unit is given in
the field's comment below and in :data:`FIELD_UNITS`.  The resolved configuration is serialised in
canonical JSON (sorted keys) and stored with every result.

Validation raises :class:`~granchaos.errors.ConfigError` with a one-line message that names the
field, e.g. ``model.dt = 5e-05 s exceeds tau/40 = 8.456e-05 s ...``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .units import (STANDARD_GRAVITY, angular_velocity, circumradius,  # noqa: F401 (re-exported)
                    contact_frequency, effective_mass, fill_fraction, mass_of_disk,
                    small_pair_contact_time)


@dataclass(frozen=True)
class ModelParams:
    """Physical model of Section II.1 and Table 1 (all SI)."""

    n_mobile: int = 736  # N, number of non-wall disks (1:1 small:large)
    n_wall: int = 150  # n, number of wall disks on the regular n-gon
    d_small: float = 1.2000e-2  # m, small disk diameter d_s
    d_large: float = 1.4000e-2  # m, large disk diameter d_l
    d_wall: float = 1.6615e-2  # m, wall disk diameter d_w (= polygon side)
    height: float = 6.3500e-3  # m, disk height h
    density: float = 1060.0  # kg/m^3, mass density rho
    k_n: float = 352.1  # N/m, normal elastic coefficient
    gamma_n: float = 0.19  # kg/s, normal viscous coefficient
    gamma_t: float = 0.15  # kg/s, tangential viscous coefficient
    mu: float = 0.44  # 1, coefficient of friction
    period: float = 900.0  # s, drum rotation period T
    sense: str = "clockwise"  # rotation sense: "clockwise" (Fig. 2) or "counterclockwise"
    dt: float = 4.0e-5  # s, time step
    g: float = STANDARD_GRAVITY  # m/s^2, gravitational acceleration (along -y)
    skin: float = 2.4e-3  # m, Verlet-list skin (0.2 d_s)
    drum_diameter: float = 0.0  # m, circumscribed diameter; 0 = derived from n and d_w (Table 1)
    overlap_limit: float = 0.25  # 1, blow-up: overlap beyond this fraction of the smaller diameter
    settle_overlap_limit: float = 0.5  # 1, the same while the random fill falls (see docs/model.md)
    friction: str = "viscous"  # tangential law: "viscous" (Eq. (1)) or "spring" (Cundall-Strack)
    k_t: float = 100.6  # N/m, tangential spring constant ("spring"): 2/7 k_n (Silbert et al. 2001)
    rotation: bool = False  # disks rotate (torque, angular velocity; I = m d^2/8)
    coulomb_cap: str = "total"  # Eq. (1)'s Coulomb limit: "total" = mu |f_n| (elastic + viscous
    #   normal force, the default) or "elastic" = mu k_n |delta| (the spring force alone)


@dataclass(frozen=True)
class SettleParams:
    """When a freshly filled drum counts as settled: V below `speed` for `hold` seconds."""

    speed: float = 1.0e-3  # m/s, threshold on the global speed V = sqrt(sum_i |v_i|^2)
    hold: float = 0.5  # s, time V must stay below the threshold
    max_time: float = 40.0  # s, give up (error) if not settled by then
    fill_fraction_max: float = 0.45  # 1, largest area fraction the random fill accepts


PROTOCOL_STARTS = ("settled", "drop_rotating")
"""Values of ``protocol.start``: how a run begins (see :mod:`granchaos.protocols`)."""

PERTURB_AT = ("rotation_start", "record_start")
"""Values of ``protocol.perturb_at``: when the perturbation vector is drawn."""

GROWTH_RATES = {"paper": "lam", "all_disks": "lam_all", "si_metric": "lam_si"}
"""Values of ``lyapunov.growth_rate`` and the kernel output each makes the record ``lambda``:
the paper's (non-rattlers, reduced metric), all mobile disks (no rattler exclusion), or the
non-rattlers with the metric in SI units (docs/model.md, variants f and g)."""

GROWTH_METRICS = ("reduced", "si", "positions", "velocities")
"""Values of ``lyapunov.metric``: the squared norm of du is sum_i w_r |dr_i|^2 + w_v |dv_i|^2
with (w_r, w_v) = (1, 1) in reduced units, (d_s^2, g d_s) in SI, (1, 0) or (0, 1)."""

GROWTH_EXCLUSIONS = ("non_rattlers", "none", "no_wall_contacts")
"""Values of ``lyapunov.exclusion``: which mobile disks' norms count at step t (docs/model.md)."""

GROWTH_ALIASES = {"paper": ("reduced", "non_rattlers"), "all_disks": ("reduced", "none"),
                  "si_metric": ("si", "non_rattlers")}
"""``lyapunov.growth_rate`` values as the (metric, exclusion) they name."""

FRICTIONAL_GROWTH_RATES = ("paper", "all_disks")
"""The growth rates the spring/rotation loop computes (kernels/frictional.py): the paper's and
the one over all mobile disks, both in that model's norm (with the rim-speed term
(d/2)^2 |domega|^2 when disks rotate)."""


def growth_choice(ly: "LyapunovParams") -> tuple[str, str]:
    """(metric, exclusion) of the record lambda: ``lyapunov.metric`` and ``lyapunov.exclusion``,
    or those ``lyapunov.growth_rate`` names when it is not "paper" (validation forbids both)."""
    if ly.growth_rate != "paper":
        return GROWTH_ALIASES[ly.growth_rate]
    return ly.metric, ly.exclusion


def growth_source(ly: "LyapunovParams") -> str:
    """The kernel output (StepRecord attribute) that is the record lambda: the three channels
    the loop always computes for the three aliases (so that they stay bit for bit), else the
    selected growth rate lam_sel (:func:`granchaos.stepping.growth_selection`)."""
    channel = {v: GROWTH_RATES[k] for k, v in GROWTH_ALIASES.items()}
    return channel.get(growth_choice(ly), "lam_sel")


@dataclass(frozen=True)
class ProtocolParams:
    """Durations of the onset and decay protocols (Section II.2), all in seconds or degrees."""

    equilibration_angle: float = 1.0  # deg, rotation before recording onset (t = 0)
    onset_duration: float = 25.0  # s, length of the onset record
    decay_rotating: float = 5.0  # s, decay record while the drum still turns
    decay_total: float = 15.0  # s, total length of the decay record (stop at decay_rotating)
    decay_spinup: float = -1.0  # s, rotation before a decay-only record; <0 = as in a pair run
    block: float = 0.1  # s, width of the per-run block averages stored for bootstraps
    perturbation_fraction: float = 0.1  # 1, probability that a tangent component is non-zero
    start: str = "settled"  # "settled": fill, settle at rest, then rotate; "drop_rotating": the
    #   fill falls into the already turning drum (no settling; docs/model.md, "Unstated choices")
    perturb_at: str = "rotation_start"  # when delta-u is drawn: "rotation_start" (the default;
    #   the drop for start = "drop_rotating") or "record_start" (t = 0 of the first record)


@dataclass(frozen=True)
class LyapunovParams:
    """Tangent vectors beyond the paper's one (docs/lyapunov.md)."""

    vectors: int = 1  # 1, number k of tangent vectors (1 = the paper's lambda(t) alone)
    qr_every: int = 1  # 1, steps between QR re-orthonormalisations of k > 1 vectors
    growth_rate: str = "paper"  # which growth rate [1/s] of the (same) first vector is the
    #   record lambda: "paper" (non-rattlers, reduced metric), "all_disks" (no rattler
    #   exclusion) or "si_metric" (metric in m and m/s); the trajectory does not depend on it.
    #   An alias of (metric, exclusion) below; give one or the other
    metric: str = "reduced"  # norm of du in the growth rate: "reduced", "si" (m, m/s),
    #   "positions" (dr only) or "velocities" (dv only)
    exclusion: str = "non_rattlers"  # disks whose components count at step t: "non_rattlers"
    #   (> 1 contact, walls included), "none", "no_wall_contacts" (> 1 contact with mobile disks)
    project_rattlers: bool = False  # set the rattlers' components of du to zero every step
    #   (changes the vector, not the trajectory)


GEOMETRY_KINDS = ("drum", "couette")
"""Values of ``geometry.kind``: the rotating drum of the paper (the default; its walls and fill
are set in ``[model]``) or the annular Couette cell (docs/shear-cell.md)."""

NEVER = -1.0
"""``geometry.inner_stop`` / ``outer_stop`` value [s] meaning the ring never stops."""


@dataclass(frozen=True)
class GeometryParams:
    """The ``[geometry]`` table (SI).  kind = "drum" takes no other field (the drum is set in
    ``[model]``); kind = "couette" is the annular cell of docs/shear-cell.md, whose mobile disks
    have ``model.d_small`` and ``model.d_large`` (and the masses these give) and whose contact law,
    time step and Verlet skin are those of ``[model]``; ``model.n_mobile``, ``n_wall``,
    ``d_wall``, ``drum_diameter``, ``period``, ``sense`` and ``g`` (but as the unit of
    acceleration) are the drum's and unused by the cell."""

    kind: str = "drum"  # "drum" or "couette"
    r_inner: float = 0.10  # m, radius of the inner ring's wall-disk centres
    r_outer: float = 0.25  # m, radius of the outer ring's wall-disk centres
    d_wall: float = 1.6615e-2  # m, wall-disk diameter (both rings)
    phi: float = 0.80  # 1, packing fraction: mobile-disk area / area between the rings'
    #   inner surfaces (radii r_inner + d_wall/2 and r_outer - d_wall/2)
    small_fraction: float = 0.5  # 1, fraction of the mobile disks (by number) that are small
    fill_phi: float = 0.40  # 1, packing fraction of the random fill (shrunken disks) before
    #   the preparation compresses it to phi (no compression when phi <= fill_phi)
    gravity: float = 0.0  # m/s^2, gravity along -y in the cell (model.g stays the unit)
    inner_omega: float = 0.05  # rad/s, inner ring angular velocity (> 0 counterclockwise)
    inner_start: float = 0.0  # s, time the inner ring starts turning
    inner_stop: float = NEVER  # s, time it stops; -1 = never
    outer_omega: float = 0.0  # rad/s, outer ring angular velocity
    outer_start: float = 0.0  # s, time the outer ring starts turning
    outer_stop: float = NEVER  # s, time it stops; -1 = never
    compress_stages: int = 20  # 1, growth stages of the preparation (rings.compress)
    compress_overlap: float = 1e-3  # 1, largest overlap / smaller diameter at the end of the
    #   preparation (and of each stage); a packing above jamming needs more
    compress_kinetic: float = 1e-10  # J, kinetic energy per mobile disk at the end of the
    #   preparation (1.1e-6 m_s g d_s with Table 1's disks)
    compress_max_time: float = 20.0  # s, simulated quench time allowed per stage
    shear_lead_in: float = 20.0  # s, shear protocol: constant shear before the record (steady)
    shear_duration: float = 20.0  # s, shear protocol: the record's duration


@dataclass(frozen=True)
class Config:
    """A complete, validated run configuration (SI units)."""

    model: ModelParams = field(default_factory=ModelParams)
    settle: SettleParams = field(default_factory=SettleParams)
    protocol: ProtocolParams = field(default_factory=ProtocolParams)
    lyapunov: LyapunovParams = field(default_factory=LyapunovParams)
    geometry: GeometryParams = field(default_factory=GeometryParams)

    def __post_init__(self):
        validate(self)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The configuration as nested plain dicts (SI units).  The ``geometry`` table is left
        out when it is the default drum, so that the dict (and :meth:`to_json`, the identity of
        every stored result) of a drum config has no ``geometry`` key, as in files written without
        the table."""
        out = dataclasses.asdict(self)
        if self.geometry == GeometryParams():
            del out["geometry"]
        for key in OMITTED_AT_DEFAULT:  # fields added later: a default config keeps its identity
            section, name = key.split(".")
            if out[section][name] == getattr(type(getattr(self, section))(), name):
                del out[section][name]
        return out

    def to_json(self) -> str:
        """Canonical JSON (sorted keys) of the resolved configuration, as stored in outputs."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Config":
        """Build from nested dicts such as a parsed TOML file; unknown keys are errors."""
        sections = {"model": ModelParams, "settle": SettleParams, "protocol": ProtocolParams,
                    "lyapunov": LyapunovParams, "geometry": GeometryParams}
        kwargs = {}
        for name, values in data.items():
            if name == "cluster":
                continue  # read by the Slurm launcher, not part of the physics
            if name not in sections:
                raise ConfigError(f"unknown config table [{name}]; expected one of {sorted(sections)}")
            if not isinstance(values, dict):
                raise ConfigError(f"[{name}] must be a table of key = value pairs")
            kwargs[name] = _build_section(name, sections[name], values)
        return cls(**kwargs)

    @classmethod
    def from_json(cls, text: str) -> "Config":
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))

    def replace(self, **sections) -> "Config":
        """A copy with whole sections replaced, e.g. ``cfg.replace(model=...)``."""
        return dataclasses.replace(self, **sections)


OMITTED_AT_DEFAULT = ("model.coulomb_cap",)
"""Fields that :meth:`Config.to_dict` leaves out while they hold their default, so that the
dict and JSON (the identity of every stored result) of a config that does not use them are those
written before they existed (as the default ``geometry`` table)."""

COULOMB_CAPS = ("total", "elastic")
"""Values of ``model.coulomb_cap``: Eq. (1)'s Coulomb limit mu |f_n| with the whole normal force
(the default) or mu k_n |delta| with its elastic part alone (docs/model.md)."""


def resolved_dict(data: dict) -> dict:
    """A stored configuration (nested dicts, SI) with the current defaults for the fields it lacks,
    as the ensemble files compare configs; returned unchanged if it is not a valid config."""
    try:
        return Config.from_dict(data).to_dict()
    except Exception:  # noqa: BLE001 - an invalid stored config is shown as it is
        return data


def config_changes(base: dict, data: dict) -> list[str]:
    """The fields in which the stored config `data` differs from `base` (both nested dicts in SI,
    resolved with :func:`resolved_dict`), as ``"section.key = value"`` strings, sorted."""
    base, data = resolved_dict(base), resolved_dict(data)
    changes = []
    for section in sorted(set(base) | set(data)):
        a, b = base.get(section, {}), data.get(section, {})
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                changes.append(f"{section}.{k} = {b.get(k)!r}")
    return changes


FIELD_UNITS = {
    "model": {"n_mobile": "1", "n_wall": "1", "d_small": "m", "d_large": "m", "d_wall": "m",
              "height": "m", "density": "kg/m^3", "k_n": "N/m", "gamma_n": "kg/s",
              "gamma_t": "kg/s", "mu": "1", "period": "s", "sense": "", "dt": "s",
              "g": "m/s^2", "skin": "m", "drum_diameter": "m", "overlap_limit": "1",
              "settle_overlap_limit": "1", "friction": "", "k_t": "N/m", "rotation": "",
              "coulomb_cap": ""},
    "settle": {"speed": "m/s", "hold": "s", "max_time": "s", "fill_fraction_max": "1"},
    "protocol": {"equilibration_angle": "deg", "onset_duration": "s", "decay_rotating": "s",
                 "decay_total": "s", "decay_spinup": "s", "block": "s",
                 "perturbation_fraction": "1", "start": "", "perturb_at": ""},
    "lyapunov": {"vectors": "1", "qr_every": "1", "growth_rate": "", "metric": "",
                 "exclusion": "", "project_rattlers": ""},
    "geometry": {"kind": "", "r_inner": "m", "r_outer": "m", "d_wall": "m", "phi": "1",
                 "small_fraction": "1", "fill_phi": "1", "gravity": "m/s^2",
                 "inner_omega": "rad/s", "inner_start": "s", "inner_stop": "s",
                 "outer_omega": "rad/s", "outer_start": "s", "outer_stop": "s",
                 "compress_stages": "1", "compress_overlap": "1", "compress_kinetic": "J",
                 "compress_max_time": "s", "shear_lead_in": "s", "shear_duration": "s"},
}


def _build_section(name: str, cls, values: dict[str, Any]):
    known = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"unknown field {name}.{key}; known: {', '.join(known)}")
        default = known[key].default
        out[key] = _coerce(f"{name}.{key}", value, type(default))
    return cls(**out)


def _coerce(label: str, value: Any, kind: type):
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label} = {value!r} must be true or false")
        return value
    if isinstance(value, bool):
        raise ConfigError(f"{label} = {value!r} is not a valid value")
    if kind is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int):
            raise ConfigError(f"{label} = {value!r} must be an integer")
        return value
    if kind is float:
        if not isinstance(value, (int, float)):
            raise ConfigError(f"{label} = {value!r} must be a number")
        return float(value)
    if not isinstance(value, str):
        raise ConfigError(f"{label} = {value!r} must be a string")
    return value


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML config file; a missing or malformed file is a one-line ConfigError."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} is not UTF-8 text (byte {exc.start}); "
                          "a TOML file is expected") from None
    except OSError as exc:  # a directory, no permission, an I/O error
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror or exc}") from None


def load_config(path: str | Path | None) -> Config:
    """Read a TOML file of SI overrides on top of the Table 1 defaults (None: defaults)."""
    if path is None:
        return Config()
    return Config.from_dict(read_toml(path))


def validate(cfg: Config) -> None:
    """Check every field; raise ConfigError naming the first bad one."""
    _validate_model_fields(cfg.model)
    _validate_drum_and_step(cfg)
    _validate_settle(cfg)
    _validate_protocol(cfg.protocol, cfg.model)
    _validate_geometry(cfg.geometry, cfg.model)
    _validate_lyapunov(cfg.lyapunov, cfg.model)
    _validate_cell_run(cfg)


def _validate_model_fields(m: ModelParams) -> None:
    """model.*: positive sizes and coefficients, limits in (0, 1), counts, the named choices."""
    positive = ["d_small", "d_large", "d_wall", "height", "density", "k_n", "gamma_n", "gamma_t",
                "mu", "period", "dt", "g", "skin"]
    for key in positive:
        value = getattr(m, key)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"model.{key} = {value!r} {FIELD_UNITS['model'][key]} must be positive")
    for key in ("overlap_limit", "settle_overlap_limit"):
        value = getattr(m, key)
        if not (math.isfinite(value) and 0 < value < 1):
            raise ConfigError(f"model.{key} = {value!r} must lie in (0, 1)")
    if m.n_mobile < 1:
        raise ConfigError(f"model.n_mobile = {m.n_mobile} must be at least 1")
    if m.n_wall < 3:
        raise ConfigError(f"model.n_wall = {m.n_wall}: a wall polygon needs at least 3 disks")
    if m.friction not in ("viscous", "spring"):
        raise ConfigError(f"model.friction = {m.friction!r} must be 'viscous' or 'spring'")
    if not (isinstance(m.k_t, (int, float)) and math.isfinite(m.k_t) and m.k_t > 0):
        raise ConfigError(f"model.k_t = {m.k_t!r} N/m must be positive")
    if not isinstance(m.rotation, bool):
        raise ConfigError(f"model.rotation = {m.rotation!r} must be true or false")
    if m.coulomb_cap not in COULOMB_CAPS:
        raise ConfigError(f"model.coulomb_cap = {m.coulomb_cap!r} must be 'total' or 'elastic'")
    if m.coulomb_cap != "total" and (m.friction != "viscous" or m.rotation):
        raise ConfigError(f"model.coulomb_cap = {m.coulomb_cap!r} is available for Eq. (1) only "
                          "(model.friction = 'viscous', model.rotation = false)")
    if m.sense not in ("clockwise", "counterclockwise"):
        raise ConfigError(f"model.sense = {m.sense!r} must be 'clockwise' or 'counterclockwise'")
    if m.drum_diameter < 0 or not math.isfinite(m.drum_diameter):
        raise ConfigError(f"model.drum_diameter = {m.drum_diameter!r} m must be positive (or 0 = derived)")


def _validate_drum_and_step(cfg: Config) -> None:
    """The drum closes and holds the disks (drum geometry only); dt resolves the contact time."""
    m = cfg.model
    drum = cfg.geometry.kind == "drum"
    side = 2.0 * circumradius(m) * math.sin(math.pi / m.n_wall)
    if drum and side - m.d_wall >= m.d_small:
        raise ConfigError(
            f"model.drum_diameter = {2 * circumradius(m):.6g} m: the wall polygon does not close "
            f"(gap {side - m.d_wall:.4g} m between wall disks >= d_small = {m.d_small:.4g} m)")
    tau = small_pair_contact_time(m)
    if not math.isfinite(tau):
        raise ConfigError(
            f"model.gamma_n = {m.gamma_n} kg/s overdamps a small-small contact (no contact time)")
    if m.dt > tau / 40.0:
        raise ConfigError(
            f"model.dt = {m.dt:.6g} s exceeds tau/40 = {tau / 40:.6g} s "
            f"(tau = {tau:.6g} s, the small-small contact time)")
    inner_diameter = 2.0 * circumradius(m) - m.d_wall
    if drum and max(m.d_small, m.d_large) >= inner_diameter:
        raise ConfigError(f"model.d_large = {m.d_large} m: disks cannot fit inside the drum "
                          f"(free interior diameter {inner_diameter:.4g} m)")


def _validate_settle(cfg: Config) -> None:
    """settle.*: positive; the random fill fits into the drum."""
    m = cfg.model
    s = cfg.settle
    for key in ("speed", "hold", "max_time", "fill_fraction_max"):
        value = getattr(s, key)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"settle.{key} = {value!r} {FIELD_UNITS['settle'][key]} must be positive")
    phi = fill_fraction(m)
    if cfg.geometry.kind == "drum" and phi > s.fill_fraction_max:
        raise ConfigError(
            f"model.n_mobile = {m.n_mobile}: disks cannot fit for a random fill (area fraction "
            f"{phi:.3f} of the drum interior > settle.fill_fraction_max = {s.fill_fraction_max})")


def _validate_protocol(p: ProtocolParams, m: ModelParams) -> None:
    """protocol.*: durations >= 0 and consistent, the named choices."""
    for key in ("equilibration_angle", "onset_duration", "decay_rotating", "decay_total", "block"):
        value = getattr(p, key)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"protocol.{key} = {value!r} {FIELD_UNITS['protocol'][key]} must be >= 0")
    if p.decay_total < p.decay_rotating:
        raise ConfigError(f"protocol.decay_total = {p.decay_total} s is shorter than "
                          f"protocol.decay_rotating = {p.decay_rotating} s")
    if not (p.block >= m.dt):
        raise ConfigError(f"protocol.block = {p.block} s must be at least model.dt = {m.dt} s")
    if p.start not in PROTOCOL_STARTS:
        raise ConfigError(f"protocol.start = {p.start!r} must be one of "
                          f"{', '.join(repr(x) for x in PROTOCOL_STARTS)}")
    if p.perturb_at not in PERTURB_AT:
        raise ConfigError(f"protocol.perturb_at = {p.perturb_at!r} must be one of "
                          f"{', '.join(repr(x) for x in PERTURB_AT)}")
    if not (0 < p.perturbation_fraction <= 1):
        raise ConfigError(f"protocol.perturbation_fraction = {p.perturbation_fraction} must lie in (0, 1]")


def _validate_lyapunov(ly: LyapunovParams, m: ModelParams) -> None:
    """lyapunov.*: vector counts, the growth-rate choice and the models it applies to."""
    for key in ("vectors", "qr_every"):
        value = getattr(ly, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"lyapunov.{key} = {value!r} must be an integer >= 1")
    if ly.vectors > 4 * m.n_mobile:
        raise ConfigError(f"lyapunov.vectors = {ly.vectors} exceeds the 4N = {4 * m.n_mobile} "
                          "dimensions of the mobile disks' (dr, dv)")
    if ly.growth_rate not in GROWTH_RATES:
        raise ConfigError(f"lyapunov.growth_rate = {ly.growth_rate!r} must be one of "
                          f"{', '.join(repr(x) for x in GROWTH_RATES)}")
    if ly.growth_rate not in FRICTIONAL_GROWTH_RATES and (m.friction != "viscous" or m.rotation):
        raise ConfigError(f"lyapunov.growth_rate = {ly.growth_rate!r} is available for Eq. (1) "
                          "only (model.friction = 'viscous', model.rotation = false)")
    _validate_growth_choice(ly, m)
    if ly.vectors > 1 and (m.friction != "viscous" or m.rotation):
        raise ConfigError(f"lyapunov.vectors = {ly.vectors}: the spectrum supports Eq. (1) only "
                          "(model.friction = 'viscous', model.rotation = false)")



def _validate_growth_choice(ly: LyapunovParams, m: ModelParams) -> None:
    """lyapunov.metric, .exclusion, .project_rattlers: known values, not mixed with a
    growth_rate alias, Eq. (1) only, and with k > 1 vectors only what the spectrum loop
    computes (the three aliases, no projection)."""
    if ly.metric not in GROWTH_METRICS:
        raise ConfigError(f"lyapunov.metric = {ly.metric!r} must be one of "
                          f"{', '.join(repr(x) for x in GROWTH_METRICS)}")
    if ly.exclusion not in GROWTH_EXCLUSIONS:
        raise ConfigError(f"lyapunov.exclusion = {ly.exclusion!r} must be one of "
                          f"{', '.join(repr(x) for x in GROWTH_EXCLUSIONS)}")
    custom = (ly.metric, ly.exclusion) != GROWTH_ALIASES["paper"]
    if custom and ly.growth_rate != "paper":
        raise ConfigError(f"lyapunov.growth_rate = {ly.growth_rate!r} is an alias of "
                          "lyapunov.metric and lyapunov.exclusion: give one or the other")
    eq1 = m.friction == "viscous" and not m.rotation
    choice = f"lyapunov.metric = {ly.metric!r}, lyapunov.exclusion = {ly.exclusion!r}"
    frictional_choice = (ly.metric, ly.exclusion) in (GROWTH_ALIASES[k]
                                                      for k in FRICTIONAL_GROWTH_RATES)
    for label, on in ((choice, custom and not frictional_choice),
                      ("lyapunov.project_rattlers = true", ly.project_rattlers)):
        if on and not eq1:
            raise ConfigError(f"{label} is available for Eq. (1) only (model.friction = "
                              "'viscous', model.rotation = false)")
    if ly.vectors > 1 and ly.project_rattlers:
        raise ConfigError("lyapunov.project_rattlers = true needs lyapunov.vectors = 1")
    if ly.vectors > 1 and growth_source(ly) == "lam_sel":
        raise ConfigError(f"lyapunov.metric = {ly.metric!r}, lyapunov.exclusion = "
                          f"{ly.exclusion!r} needs lyapunov.vectors = 1 (the spectrum computes "
                          "only the growth_rate aliases)")


def _validate_cell_run(cfg: Config) -> None:
    """What a couette cell's run loop can do: every model moves its rings (the k-vector
    spectrum, Eq. (1) only, is checked with the lyapunov section as for the drum), and its
    preparation (rings.compress) replaces the settling; its preparation and shear fields are
    positive."""
    geo = cfg.geometry
    if geo.kind != "couette":
        return
    if cfg.protocol.start != "settled":
        raise ConfigError(f"protocol.start = {cfg.protocol.start!r}: a couette cell is prepared "
                          "by compression (geometry.compress_*), use protocol.start = 'settled'")
    stages = geo.compress_stages
    if isinstance(stages, bool) or not isinstance(stages, int) or stages < 1:
        raise ConfigError(f"geometry.compress_stages = {stages!r} must be an integer >= 1")
    for key in ("compress_overlap", "compress_kinetic", "compress_max_time", "shear_lead_in",
                "shear_duration"):
        value = getattr(geo, key)
        ok = value >= 0 if key == "shear_lead_in" else value > 0
        if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
            raise ConfigError(f"geometry.{key} = {value!r} {FIELD_UNITS['geometry'][key]} must "
                              f"be {'>= 0' if key == 'shear_lead_in' else 'positive'}")


def annulus_bounds(geo: GeometryParams) -> tuple[float, float]:
    """Radii [m] of the couette cell's inner surfaces: r_inner + d_wall/2 (the inner ring's
    outer side) and r_outer - d_wall/2 (the outer ring's inner side); phi refers to the area
    between them."""
    return geo.r_inner + 0.5 * geo.d_wall, geo.r_outer - 0.5 * geo.d_wall


def _validate_geometry(geo: GeometryParams, m: ModelParams) -> None:
    """geometry.*: a known kind; the drum with no other field; for the couette cell, rings that
    leave room for a large disk, phi in (0, 0.9], schedules whose times increase."""
    if not isinstance(geo.kind, str) or geo.kind not in GEOMETRY_KINDS:
        raise ConfigError(f"geometry.kind = {geo.kind!r} must be one of "
                          f"{', '.join(repr(x) for x in GEOMETRY_KINDS)}")
    if geo.kind == "drum":
        for f in dataclasses.fields(GeometryParams):
            if f.name != "kind" and getattr(geo, f.name) != f.default:
                raise ConfigError(f"geometry.{f.name} is a couette field; geometry.kind = 'drum' "
                                  "takes no other geometry field (the drum is set in [model])")
        return
    for key in ("r_inner", "r_outer", "d_wall", "phi", "small_fraction", "fill_phi", "gravity",
                "inner_omega", "inner_start", "inner_stop", "outer_omega", "outer_start",
                "outer_stop"):
        if not math.isfinite(getattr(geo, key)):
            raise ConfigError(f"geometry.{key} = {getattr(geo, key)!r} "
                              f"{FIELD_UNITS['geometry'][key]} must be finite")
    if not geo.d_wall > 0:
        raise ConfigError(f"geometry.d_wall = {geo.d_wall!r} m must be positive")
    if not geo.r_inner > geo.d_wall:
        raise ConfigError(f"geometry.r_inner = {geo.r_inner!r} m must exceed geometry.d_wall = "
                          f"{geo.d_wall!r} m (a ring of wall disks around the centre)")
    if not geo.r_outer > geo.r_inner:
        raise ConfigError(f"geometry.r_outer = {geo.r_outer!r} m must exceed geometry.r_inner = "
                          f"{geo.r_inner!r} m")
    a, b = annulus_bounds(geo)
    if not b - a > max(m.d_small, m.d_large):
        raise ConfigError(f"geometry.r_outer = {geo.r_outer!r} m: the gap between the rings' "
                          f"surfaces ({b - a:.4g} m) is too narrow for a large disk "
                          f"(d_large = {m.d_large:.4g} m)")
    if not 0 < geo.phi <= 0.9:
        raise ConfigError(f"geometry.phi = {geo.phi!r} must lie in (0, 0.9]")
    if not 0 < geo.fill_phi <= 0.5:
        raise ConfigError(f"geometry.fill_phi = {geo.fill_phi!r} must lie in (0, 0.5] "
                          "(a random sequential fill cannot go denser)")
    if not 0 <= geo.small_fraction <= 1:
        raise ConfigError(f"geometry.small_fraction = {geo.small_fraction!r} must lie in [0, 1]")
    if geo.gravity < 0:
        raise ConfigError(f"geometry.gravity = {geo.gravity!r} m/s^2 must be >= 0 "
                          "(it points along -y)")
    mean_area = math.pi / 4 * (geo.small_fraction * m.d_small ** 2
                               + (1 - geo.small_fraction) * m.d_large ** 2)
    if geo.phi * math.pi * (b * b - a * a) / mean_area < 0.5:
        raise ConfigError(f"geometry.phi = {geo.phi!r}: the cell holds no disk at that packing "
                          "fraction")
    for ring in ("inner", "outer"):
        start, stop = getattr(geo, f"{ring}_start"), getattr(geo, f"{ring}_stop")
        if start < 0:
            raise ConfigError(f"geometry.{ring}_start = {start!r} s must be >= 0")
        if stop != NEVER and not stop > start:
            raise ConfigError(f"geometry.{ring}_stop = {stop!r} s must exceed "
                              f"geometry.{ring}_start = {start!r} s (times must increase; "
                              "-1 = never stops)")
