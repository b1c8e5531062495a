"""The window rule of a sweep: the paper's analysis windows and record durations (stated at
T = 900 s) carried to every rotation period T (docs/sweep.md, "Definitions that hold at every
speed")."""
from __future__ import annotations

from dataclasses import dataclass

from .config import Config

PAPER_PERIOD_S = 900.0
"""Rotation period [s] at which the paper states its windows and record durations (Table 1)."""


@dataclass(frozen=True)
class WindowRule:
    """The analysis windows and record durations at every rotation period T, from the paper's at
    the reference period T_ref (900 s).

    With s = T / T_ref and S = max(1, s):

    * while the drum turns, time is drum angle: the onset lambda fit window W_on * s, the V
      parabola window W_V * s (the paper's 10-20 s and 1-4 s at T_ref are 4-8 deg and
      0.4-1.6 deg of rotation after t = 0); the equilibration is a fixed angle
      (protocol.equilibration_angle, 1 deg), not changed here;
    * records are fixed seconds, and only stretched with the angle for T > T_ref: onset record
      D_on * S, rotating part of the decay record D_rot * S, then the part after the drum stop
      D_tot - D_rot unchanged; a lag that does not shrink with T must remain visible in the data,
      so the records never presuppose the answer;
    * after the drum stop the drum is at rest and the pile relaxes on its own clock: the decay
      lambda fit window is the paper's offset from the stop, stop + (W_dec - D_rot), in seconds.

    At T = T_ref every factor is 1: the paper's windows (10-20 s, 1-4 s, 7-9 s) and records
    (25 s, 5 s + 10 s) exactly.  Times in s; windows as (t0, t1).
    """

    reference_period_s: float = PAPER_PERIOD_S
    onset_fit: tuple[float, float] = (10.0, 20.0)
    onset_V_fit: tuple[float, float] = (1.0, 4.0)
    decay_fit: tuple[float, float] = (7.0, 9.0)
    window_s: float = 0.5
    narrow_window_s: float = 0.1

    def angle_factor(self, period_s: float) -> float:
        """s = T / T_ref [1]."""
        return float(period_s) / self.reference_period_s

    def record_factor(self, period_s: float) -> float:
        """S = max(1, T / T_ref) [1]."""
        return max(1.0, self.angle_factor(period_s))

    def records(self, base: Config, period_s: float) -> dict[str, float]:
        """protocol.onset_duration, decay_rotating, decay_total [s] at period T from the base
        config's durations (at T_ref)."""
        p, S = base.protocol, self.record_factor(period_s)
        rotating = p.decay_rotating * S
        return {"onset_duration": p.onset_duration * S, "decay_rotating": rotating,
                "decay_total": rotating + (p.decay_total - p.decay_rotating)}

    def windows(self, base: Config, period_s: float) -> dict[str, tuple[float, float]]:
        """The analysis windows (t0, t1) [s] at period T: onset_fit, onset_V_fit, decay_fit."""
        s = self.angle_factor(period_s)
        stop = self.records(base, period_s)["decay_rotating"]
        shift = stop - base.protocol.decay_rotating  # how much later than at T_ref the drum stops
        return {"onset_fit": (self.onset_fit[0] * s, self.onset_fit[1] * s),
                "onset_V_fit": (self.onset_V_fit[0] * s, self.onset_V_fit[1] * s),
                "decay_fit": (shift + self.decay_fit[0], shift + self.decay_fit[1])}
