"""The couette cell's protocols (docs/shear-cell.md), registered with ``register_protocol``.

``shear``: the cell of ``[geometry] kind = "couette"`` is filled at ``geometry.fill_phi`` and
compressed to ``geometry.phi`` at gravity 0 (its :meth:`granchaos.simulation.Simulation.settle`,
:func:`granchaos.rings.compress`; snapshot "prepared"), the perturbation is drawn, the rings
turn on their schedules (``geometry.inner_omega`` ... from t = 0: by default the inner ring at a
constant speed, the outer ring fixed) unrecorded for ``geometry.shear_lead_in`` [s] until the
shear is steady, then the record "shear" of ``geometry.shear_duration`` [s] holds V, the torques
on the two rings (``T_ring0`` inner, ``T_ring1`` outer [N m]) and lambda(t), as every record does.
The record has no role: the generic analysis applies (no avalanche onset, no drum stop).

The protocol needs a couette config: its durations raise a one-line ConfigError for any other
geometry (they are read when a run or an ensemble file is set up).
"""
from __future__ import annotations

from .config import Config
from .errors import ConfigError
from .protocols import Protocol, RecordSpec, Segment, Snapshot, register_protocol


def _cell_field(config: Config, name: str) -> float:
    """geometry.<name> [s] of a couette config (ConfigError, one line, for another geometry)."""
    if config.geometry.kind != "couette":
        raise ConfigError(f"the shear protocol needs geometry.kind = 'couette' (got "
                          f"{config.geometry.kind!r}): its durations are geometry.{name}")
    return float(getattr(config.geometry, name))


def shear_lead_in(config: Config) -> float:
    """Seconds [s] of shear before the record: ``geometry.shear_lead_in``."""
    return _cell_field(config, "shear_lead_in")


def shear_duration(config: Config) -> float:
    """Seconds [s] of the shear record: ``geometry.shear_duration``."""
    return _cell_field(config, "shear_duration")


SHEAR_RECORD = RecordSpec("shear", source="geometry.shear_duration")
"""The shear record: steady shear at the rings' schedules (V, T_ring0, T_ring1, lambda)."""

SHEAR = register_protocol(Protocol(
    "shear", "compress the couette cell to phi, shear for the lead-in, then record the shear",
    (SHEAR_RECORD,),
    (Snapshot("prepared"),
     Segment("lead-in", shear_lead_in, source="geometry.shear_lead_in"),
     Segment("shear", shear_duration, record="shear", source="geometry.shear_duration"))))
"""Shear: prepared cell, lead-in unrecorded, shear record (rings on their schedules)."""
