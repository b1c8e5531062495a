"""Protocols: what happens to the drum when, and what is recorded; a registry of them by name.

A protocol is one :class:`Protocol` object: its records (:class:`RecordSpec`: name, role, the
analysis windows that apply to it), its wall schedule (a tuple of :class:`Segment` -- so many
seconds rotating or at rest, recorded into a named record or not -- and :class:`Snapshot`
marks), from which follow each record's duration, time origin (t = 0 at the start of its first
segment) and drum stop.  ``register_protocol`` adds one to the registry; the ensemble engine,
the ensemble file, the analysis and the CLI take every protocol and record name from it
(``get_protocol``, ``protocol_names``).  A protocol defined outside the package (a test file, a
study) needs nothing but ``register_protocol(Protocol(...))``.

The drum's avalanche protocols of Section II.2 are registered here:

Onset:  random fill -> settle (drum at rest) -> start the rotation and the perturbation vector
        -> rotate ``protocol.equilibration_angle`` (1 deg = 2.5 s at T = 900 s) unrecorded
        -> t = 0: record ``protocol.onset_duration`` (25 s) while rotating.
Decay:  rotate until the avalanche is continuous, record ``protocol.decay_rotating`` (5 s) while
        rotating, stop the drum abruptly (walls at rest from that step on) and record until
        ``protocol.decay_total`` (15 s).
Pair:   one trajectory giving both: the decay record starts where the onset record ends, so the
        settle and rotation work is shared.  A decay-only run uses the same pre-rotation
        (equilibration + onset duration, unless ``protocol.decay_spinup`` >= 0 sets it).

Each run draws everything from its own ``SeedSequence`` (child 0: fill, child 1: perturbation).

Two options of the protocol are choices the paper leaves open (docs/model.md, "Unstated
choices"); their defaults are the protocol above, bit for bit:

* ``protocol.start = "drop_rotating"``: no settling; the random fill is dropped into the drum
  already turning (Section II.2 read literally), the rotation and the perturbation start at the
  drop, and t = 0 after ``equilibration_angle`` of rotation counted from the drop.  Until t = 0
  (decay-only: until the end of the spin-up) the blow-up check uses the fill's
  ``model.settle_overlap_limit``, as settling does.
* ``protocol.perturb_at = "record_start"``: delta-u is drawn (child 1, the same draw) at t = 0
  of the first record (onset: after the equilibration; decay-only: after the spin-up) instead of
  at the start of the rotation.  The trajectory does not depend on the tangent, so runs of the
  same seeds are bitwise the same trajectories: a paired comparison.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

from .config import Config
from .errors import GranchaosError

if TYPE_CHECKING:  # the registry is light: the CLI builds its choices from it without numba
    from .simulation import Recording, Simulation

ROLES = ("onset", "decay")
"""Roles a record can declare for the paper-specific analysis (Figs. 3-5, the lags): "onset" (the
avalanche starts inside the record: parabola of V, onset lag) and "decay" (the drum stops inside
it: decay lag from its stop time).  A record without a role gets the generic analysis only."""

RESERVED_NAMES = ("merge", "bin", "verify", "info", "checksum")
"""Names a protocol may not take: they are the other ``granchaos ensemble`` subcommands."""


class UnknownProtocolError(GranchaosError, KeyError):
    """A protocol name that is not registered; the message lists the registered ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ProtocolDefinitionError(GranchaosError, ValueError):
    """A protocol that cannot be registered (a taken or reserved name, an inconsistent schedule)."""


Seconds = Callable[[Config], float]
"""A duration [s] read from a Config (e.g. ``lambda c: c.protocol.onset_duration``)."""


@dataclass(frozen=True)
class Segment:
    """One stretch of a wall schedule: ``seconds(config)`` [s] with the walls turning at the
    drum's speed (rotating) or at rest (the switch is abrupt, at the segment's first step),
    recorded into the record named `record`, or unrecorded (None).  `label` names its progress
    bar; `source` names the config field(s) the duration comes from (for messages)."""

    label: str
    seconds: Seconds
    rotating: bool = True
    record: str | None = None
    source: str = ""


@dataclass(frozen=True)
class Snapshot:
    """Take the snapshot `name` (:meth:`Simulation.snapshot`) at this point of the schedule."""

    name: str


@dataclass(frozen=True)
class Window:
    """An analysis window: the analysis option `option` that sets it and its default (t0, t1) [s]
    in record time."""

    option: str
    default: tuple[float, float]


@dataclass(frozen=True)
class RecordSpec:
    """A record a protocol produces (an HDF5 group of the ensemble file).

    name: the record's (and group's) name; role: None, "onset" or "decay" (see ``ROLES``);
    fit: the window of the linear fit of the run-averaged lambda(t) whose root is the record's
    sign change; parabola: the window of the parabola fit of V(t) whose vertex is the avalanche
    onset (role "onset"), or None; source: the config field that sets its duration (for
    messages; default: those of its segments)."""

    name: str
    role: str | None = None
    fit: Window | None = None
    parabola: Window | None = None
    source: str = ""


@dataclass(frozen=True)
class Protocol:
    """One protocol: name, one-line description, records, wall schedule, snapshots.

    The schedule runs after the fill (and, with ``protocol.start = "settled"``, the settling):
    Segments and Snapshots in order.  Each record is the concatenation of the segments recorded
    into it; its time origin t = 0 is the start of its first segment.  Before the first recorded
    segment the blow-up check is the fill's when the fill was dropped into the turning drum, and
    with ``protocol.perturb_at = "record_start"`` the perturbation is drawn there."""

    name: str
    description: str
    records: tuple[RecordSpec, ...]
    schedule: tuple[Segment | Snapshot, ...]

    @property
    def record_names(self) -> tuple[str, ...]:
        """The records' names, in the order of ``records``."""
        return tuple(r.name for r in self.records)

    @property
    def snapshot_names(self) -> tuple[str, ...]:
        """The snapshots the schedule takes, in order."""
        return tuple(s.name for s in self.schedule if isinstance(s, Snapshot))

    def record(self, name: str) -> RecordSpec:
        """The RecordSpec named `name` (UnknownProtocolError if this protocol has no such record)."""
        for r in self.records:
            if r.name == name:
                return r
        raise UnknownProtocolError(f"protocol {self.name!r} has no record {name!r} "
                                   f"(its records: {', '.join(self.record_names)})")

    def segments_of(self, name: str) -> tuple[Segment, ...]:
        """The segments recorded into record `name`, in order."""
        return tuple(s for s in self.schedule if isinstance(s, Segment) and s.record == name)

    def record_seconds(self, config: Config) -> dict[str, float]:
        """{record: duration [s]} under `config` (the sum of its segments)."""
        return {r.name: sum(s.seconds(config) for s in self.segments_of(r.name)) for r in self.records}

    def record_source(self, name: str) -> str:
        """The config field(s) that set record `name`'s duration (for messages)."""
        if self.record(name).source:
            return self.record(name).source
        return " + ".join(s.source for s in self.segments_of(name) if s.source)

    def record_origins(self, config: Config) -> dict[str, float]:
        """{record: its time origin t = 0 [s] after the start of the schedule} under `config`
        (the start of its first segment)."""
        out, elapsed = {}, 0.0
        for s in self.schedule:
            if isinstance(s, Segment):
                if s.record is not None:
                    out.setdefault(s.record, elapsed)
                elapsed += s.seconds(config)
        return out

    def stops(self, name: str) -> bool:
        """Whether the walls stop inside record `name` (a rotating segment followed by a stopped one)."""
        segs = self.segments_of(name)
        return any(a.rotating and not b.rotating for a, b in zip(segs, segs[1:]))

    def window_defaults(self) -> dict[str, tuple[float, float]]:
        """{analysis option: default (t0, t1) [s]} of every window its records declare."""
        out = {}
        for r in self.records:
            for w in (r.fit, r.parabola):
                if w is not None:
                    out[w.option] = w.default
        return out


_REGISTRY: dict[str, Protocol] = {}

PLUGINS_VARIABLE = "GRANCHAOS_PROTOCOLS"
"""Environment variable: comma-separated modules imported at the first look-up of the registry,
so that protocols they register are known to the CLI and to every process (e.g. an
``examples.spin`` whose import calls :func:`register_protocol`)."""

_plugins_loaded = False


def _load_plugins() -> None:
    """Import the modules named in ``$GRANCHAOS_PROTOCOLS`` once (GranchaosError, one line, for
    one that cannot be imported)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    import importlib
    import os

    for name in filter(None, (m.strip() for m in os.environ.get(PLUGINS_VARIABLE, "").split(","))):
        try:
            importlib.import_module(name)
        except Exception as exc:  # noqa: BLE001 - whatever the module raised, say it in one line
            raise GranchaosError(f"{PLUGINS_VARIABLE}: cannot import {name!r} "
                                 f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None


def register_protocol(protocol: Protocol, replace: bool = False) -> Protocol:
    """Add `protocol` to the registry under its name (and return it).  A name already taken is
    refused unless `replace`; so are reserved names, records without segments, segments into
    undeclared records, unknown roles and duplicate record or snapshot names
    (ProtocolDefinitionError, one line)."""
    _check_definition(protocol)
    if protocol.name in _REGISTRY and not replace:
        raise ProtocolDefinitionError(f"protocol {protocol.name!r} is already registered")
    _REGISTRY[protocol.name] = protocol
    return protocol


def unregister_protocol(name: str) -> None:
    """Remove protocol `name` from the registry (UnknownProtocolError if it is not there)."""
    get_protocol(name)
    del _REGISTRY[name]


def get_protocol(name: str) -> Protocol:
    """The registered protocol `name`; UnknownProtocolError (one line, listing the registered
    names) otherwise."""
    _load_plugins()
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise UnknownProtocolError(f"unknown protocol {name!r}: registered protocols are "
                                   f"{', '.join(protocol_names())}") from None


def protocol_names() -> tuple[str, ...]:
    """The registered protocols' names, in the order they were registered."""
    _load_plugins()
    return tuple(_REGISTRY)


def record_names() -> tuple[str, ...]:
    """Every record name of the registered protocols, each once, in registration order."""
    _load_plugins()
    return tuple(dict.fromkeys(n for p in _REGISTRY.values() for n in p.record_names))


def records_of(kind: str) -> tuple[str, ...]:
    """The records (HDF5 groups) protocol `kind` produces (UnknownProtocolError if unknown)."""
    return get_protocol(kind).record_names


def record_with_role(kind: str, role: str) -> str | None:
    """The name of protocol `kind`'s record with role `role`, or None."""
    return next((r.name for r in get_protocol(kind).records if r.role == role), None)


def _check_definition(p: Protocol) -> None:
    def fail(why):
        raise ProtocolDefinitionError(f"protocol {p.name!r}: {why}")

    if not isinstance(p.name, str) or not p.name.isidentifier():
        fail("its name must be a word (letters, digits, underscores)")
    if p.name in RESERVED_NAMES:
        fail(f"the name is reserved (granchaos ensemble {p.name})")
    names = p.record_names
    if not names or len(set(names)) != len(names):
        fail("it needs at least one record and distinct record names")
    if len(set(p.snapshot_names)) != len(p.snapshot_names):
        fail("two snapshots share a name")
    for r in p.records:
        if r.role is not None and r.role not in ROLES:
            fail(f"record {r.name!r} has role {r.role!r}, expected one of {', '.join(ROLES)} or None")
        if not p.segments_of(r.name):
            fail(f"record {r.name!r} has no segment in the schedule")
    for s in p.schedule:
        if isinstance(s, Segment) and s.record is not None and s.record not in names:
            fail(f"segment {s.label!r} records into {s.record!r}, which is not one of its records")
    finished: list[str] = []  # records left for another one: none may be recorded into again
    for s in p.schedule:
        if not isinstance(s, Segment) or s.record is None or finished[-1:] == [s.record]:
            continue
        if s.record in finished:
            fail(f"the segments of record {s.record!r} must follow each other")
        finished.append(s.record)





@dataclass
class RunResult:
    """What one protocol run produced: its records (SI), snapshots and the times that place them.

    records: {record name: Recording} (those the protocol makes); snapshots: {name: dict} (see
    :meth:`Simulation.snapshot`); snapshot_times: {name: time [s] in record time} (a snapshot
    inside a record: its time there; before the first record: minus the time to its start);
    settle_time [s]; stop_times: {record: drum stop [s] in record time} of the records in which
    the walls stop.
    """

    records: dict[str, Recording] = field(default_factory=dict)
    snapshots: dict[str, dict] = field(default_factory=dict)
    snapshot_times: dict[str, float] = field(default_factory=dict)
    settle_time: float = 0.0
    stop_times: dict[str, float] = field(default_factory=dict)

    @property
    def stop_time(self) -> float | None:
        """The first drum stop [s] in its record's time (a decay record's), or None."""
        return next(iter(self.stop_times.values()), None)


def equilibration_time(config: Config) -> float:
    """Seconds of rotation before the onset record starts: angle / (360 deg) * T."""
    return config.protocol.equilibration_angle / 360.0 * config.model.period


def decay_spinup_time(config: Config) -> float:
    """Seconds of rotation before a decay-only record starts (default: as in a pair run)."""
    p = config.protocol
    if p.decay_spinup >= 0:
        return p.decay_spinup
    return equilibration_time(config) + p.onset_duration


def prepare(config: Config, seed, progress: bool = False) -> tuple[Simulation, float]:
    """Fill and (``protocol.start = "settled"``) settle a drum, then initialise the perturbation
    unless ``protocol.perturb_at = "record_start"``; the rotation starts next.  Returns the
    simulation and the settling time [s] (0 for a drop into the turning drum)."""
    from .simulation import Simulation

    sim = Simulation.from_seed(config, seed)
    settle_time = 0.0
    if config.protocol.start == "settled":
        settle_time = sim.settle(progress=progress).time
    if config.protocol.perturb_at == "rotation_start":
        sim.init_perturbation()
    return sim, settle_time


def _lead_in_limit(config: Config) -> float | None:
    """Blow-up threshold [1] before t = 0: the fill's limit when it was dropped into the turning
    drum, else None (``model.overlap_limit``)."""
    return config.model.settle_overlap_limit if config.protocol.start == "drop_rotating" else None


def _start_record(sim: Simulation) -> None:
    """Draw delta-u now when ``protocol.perturb_at = "record_start"`` (once per run)."""
    if sim.tangent is None and sim.config.protocol.perturb_at == "record_start":
        sim.init_perturbation()


def record_onset(sim: Simulation, progress: bool = False) -> Recording:
    """Rotate through the equilibration angle unrecorded, then record the onset (rotating)."""
    sim.run(equilibration_time(sim.config), rotating=True, progress=progress, desc="equilibrate",
            overlap_limit=_lead_in_limit(sim.config))
    _start_record(sim)
    return sim.run(sim.config.protocol.onset_duration, rotating=True, progress=progress,
                   desc="onset")


def record_decay(sim: Simulation, progress: bool = False) -> tuple[Recording, dict]:
    """Record while rotating, stop the drum abruptly, record the decay; also the avalanche
    snapshot taken at the stop."""
    from .simulation import Recording

    p = sim.config.protocol
    _start_record(sim)
    rotating = sim.run(p.decay_rotating, rotating=True, progress=progress, desc="decay/rotate")
    avalanche = sim.snapshot()
    stopped = sim.run(p.decay_total - p.decay_rotating, rotating=False, progress=progress,
                      desc="decay/stop")
    return Recording.concatenate([rotating, stopped]), avalanche


def run_protocol(kind: "str | Protocol", config: Config, seed, progress: bool = False) -> RunResult:
    """Run a protocol (a registered name, or a Protocol) from a seed (int or SeedSequence): fill
    and prepare the drum (:func:`prepare`), then its schedule (:func:`run_schedule`).
    UnknownProtocolError (one line) for a name that is not registered."""
    protocol = kind if isinstance(kind, Protocol) else get_protocol(kind)
    sim, settle_time = prepare(config, seed, progress)
    return run_schedule(protocol, sim, RunResult(settle_time=settle_time), progress)


def run_schedule(protocol: Protocol, sim: Simulation, out: RunResult,
                 progress: bool = False, run_recorded=None) -> RunResult:
    """Run `protocol`'s schedule on a prepared simulation, filling `out` (records, snapshots,
    snapshot_times, stop_times) and returning it.

    run_recorded: how a recorded segment is run, ``run_recorded(sim, segment, seconds,
    progress)``, returning its Recording or None (the record is then left out of
    ``out.records``); default ``sim.run`` (e.g. :mod:`granchaos.finite_lyapunov` rides its
    copies on the records instead)."""
    from .simulation import Recording

    config = sim.config
    parts: dict[str, list[Recording]] = {}
    clock: dict[str, float] = {}  # seconds recorded so far into each record
    current: str | None = None  # the record of the last recorded segment
    lead = 0.0  # unrecorded seconds before the first record
    before_first: dict[str, float] = {}  # snapshots taken before the first record: lead then
    previous: Segment | None = None
    for item in protocol.schedule:
        if isinstance(item, Snapshot):
            out.snapshots[item.name] = sim.snapshot()
            if current is None:
                before_first[item.name] = lead
            else:
                out.snapshot_times[item.name] = clock[current]
            continue
        seconds = item.seconds(config)
        if item.record is None:
            sim.run(seconds, rotating=item.rotating, progress=progress, desc=item.label,
                    overlap_limit=_lead_in_limit(config) if current is None else None)
            if current is None:
                lead += seconds
        else:
            if current is None:
                _start_record(sim)
                for name, at in before_first.items():
                    out.snapshot_times[name] = -float(lead - at)
            name = item.record
            if (previous is not None and previous.record == name and previous.rotating
                    and not item.rotating and name not in out.stop_times):
                out.stop_times[name] = clock[name]
            rec = (run_recorded or _run_recorded)(sim, item, seconds, progress)
            if rec is not None:
                parts.setdefault(name, []).append(rec)
            clock[name] = clock.get(name, 0.0) + seconds
            current = name
        previous = item
    for name in protocol.record_names:
        if name not in parts:
            continue
        recs = parts[name]
        out.records[name] = recs[0] if len(recs) == 1 else Recording.concatenate(recs)
    return out


def _run_recorded(sim: Simulation, segment: Segment, seconds: float, progress: bool) -> Recording:
    """A recorded segment run as it is by default: :meth:`Simulation.run`."""
    return sim.run(seconds, rotating=segment.rotating, progress=progress, desc=segment.label)


# ------------------------------------------------------------------ the drum's protocols

def _onset_duration(config: Config) -> float:
    return config.protocol.onset_duration


def _decay_rotating(config: Config) -> float:
    return config.protocol.decay_rotating


def _decay_stopped(config: Config) -> float:
    return config.protocol.decay_total - config.protocol.decay_rotating


ONSET_RECORD = RecordSpec("onset", role="onset", fit=Window("onset_fit", (10.0, 20.0)),
                          parabola=Window("onset_V_fit", (1.0, 4.0)),
                          source="protocol.onset_duration")
"""The onset record: lambda fit over onset_fit (sign change t*_onset), V parabola over onset_V_fit."""

DECAY_RECORD = RecordSpec("decay", role="decay", fit=Window("decay_fit", (7.0, 9.0)),
                          source="protocol.decay_total")
"""The decay record: lambda fit over decay_fit; the drum stops inside it."""

_EQUILIBRATE = Segment("equilibrate", equilibration_time, source="protocol.equilibration_angle")
_ONSET = Segment("onset", _onset_duration, record="onset", source="protocol.onset_duration")
_DECAY = (Segment("decay/rotate", _decay_rotating, record="decay", source="protocol.decay_rotating"),
          Snapshot("avalanche"),
          Segment("decay/stop", _decay_stopped, rotating=False, record="decay",
                  source="protocol.decay_total - protocol.decay_rotating"))

ONSET = register_protocol(Protocol(
    "onset", "rotate the equilibration angle, then record the onset while rotating",
    (ONSET_RECORD,), (Snapshot("settled"), _EQUILIBRATE, _ONSET)))
"""Onset: settled pile, equilibration angle unrecorded, onset record (rotating)."""
DECAY = register_protocol(Protocol(
    "decay", "spin up, record while rotating, stop the drum abruptly and record the decay",
    (DECAY_RECORD,),
    (Snapshot("settled"), Segment("spin-up", decay_spinup_time, source="protocol.decay_spinup"))
    + _DECAY))
"""Decay: settled pile, spin-up unrecorded, decay record (rotating, avalanche snapshot, stopped)."""
PAIR = register_protocol(Protocol(
    "pair", "the onset record, then the decay record on the same trajectory",
    (ONSET_RECORD, DECAY_RECORD), (Snapshot("settled"), _EQUILIBRATE, _ONSET) + _DECAY))
"""Pair: the onset protocol, then the decay record on the same trajectory."""

KINDS = tuple(_REGISTRY)
"""The drum's protocols (registered at import); the registry (:func:`protocol_names`) also holds
those registered later."""
