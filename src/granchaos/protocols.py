"""The avalanche protocols of Section II.2: what happens to the drum when, and what is recorded.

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

from .config import Config
from .simulation import Recording, Simulation

KINDS = ("onset", "decay", "pair")


@dataclass
class RunResult:
    """What one protocol run produced: its records (SI) and Fig. 2 snapshots.

    records: {"onset": Recording, "decay": Recording} (only those the protocol makes); snapshots:
    {"settled": dict, "avalanche": dict} (see :meth:`Simulation.snapshot`); settle_time [s];
    stop_time [s] of the decay record (the abrupt stop, in record time).
    """

    records: dict[str, Recording] = field(default_factory=dict)
    snapshots: dict[str, dict] = field(default_factory=dict)
    settle_time: float = 0.0
    stop_time: float | None = None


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
    p = sim.config.protocol
    _start_record(sim)
    rotating = sim.run(p.decay_rotating, rotating=True, progress=progress, desc="decay/rotate")
    avalanche = sim.snapshot()
    stopped = sim.run(p.decay_total - p.decay_rotating, rotating=False, progress=progress,
                      desc="decay/stop")
    return Recording.concatenate([rotating, stopped]), avalanche


def run_protocol(kind: str, config: Config, seed, progress: bool = False) -> RunResult:
    """Run one onset, decay or pair protocol from a seed (int or SeedSequence)."""
    if kind not in KINDS:
        raise ValueError(f"protocol kind {kind!r} must be one of {', '.join(KINDS)}")
    sim, settle_time = prepare(config, seed, progress)
    out = RunResult(settle_time=settle_time)
    out.snapshots["settled"] = sim.snapshot()
    if kind in ("onset", "pair"):
        out.records["onset"] = record_onset(sim, progress)
    else:
        sim.run(decay_spinup_time(config), rotating=True, progress=progress, desc="spin-up",
                overlap_limit=_lead_in_limit(config))
    if kind in ("decay", "pair"):
        out.records["decay"], out.snapshots["avalanche"] = record_decay(sim, progress)
        out.stop_time = config.protocol.decay_rotating
    return out
