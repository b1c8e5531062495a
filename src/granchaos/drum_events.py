"""The drum's event analysis (`granchaos events drum`): per-run onset records, events, averages.

Pipeline, one function each:

1. :func:`compute_records` -- runs 0..N-1 of the onset ensemble of seed S recomputed one by one
   (run i is child i of ``SeedSequence(S)``, bit for bit the onset record of run i of the
   ensemble, e.g. of the shipped pair ensemble of seed 0), each reduced to its bin averages of
   V [m/s] and lambda [1/s] over ``bin_s`` (0.01 s) bins, on Dask workers (one task per run).
   The records are kept per run in ``DIR/records.h5`` (:func:`write_records`), so an
   interrupted command continues where it stopped.
2. :func:`analyse_records` -- per run, the avalanche onset and the bursts of V inside the
   continuous avalanche (:mod:`granchaos.events`), then the event-triggered averages of lambda
   and V over events and runs with bootstrap errors over runs.
3. :func:`write_result` / :func:`plot_result` -- ``DIR/events.h5`` (units in attributes) and
   ``DIR/events.png``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import Config
from .errors import GranchaosError
# The per-run records (drum_events_records), the figure (drum_events_figure) and the files
# (formats.onset_records, formats.event_results) live in their own modules; their names stay
# importable from here.
from .drum_events_figure import plot_result
from .drum_events_records import (DEFAULT_BIN_S, RECORD_QUANTITIES, RECORDS_FORMAT,  # noqa: F401
                                  OnsetRecords, _add_run, _empty_records,
                                  _records_on_dask, _resumable, compute_records, onset_record,
                                  read_records, write_records)
from .formats.event_results import RESULT_FORMAT, write_result  # noqa: F401


# ------------------------------------------------------------------------------ analysis

@dataclass(frozen=True)
class DrumEventParams:
    """The choices of the drum's event analysis (docs/events.md justifies each).

    Onset (:func:`granchaos.events.avalanche_onset` on each run's V): onset_rest [s] the window
    of the resting level, onset_rise the relative rise above it, onset_smooth [s] the Eq. (2)
    width of V for the crossing; smooth [s] the Eq. (2) width of the reported averages.
    Bursts (:func:`granchaos.events.bursts` on V inside the continuous avalanche, from
    burst_after [s] after the run's onset to the record end):
    burst_k spreads, burst_baseline [s] running-median width, burst_refractory [s].
    Averages: onset_half_width and burst_half_width are T [s] of each triggered average;
    n_boot bootstrap replicates, bootstrap_seed; profile_windows: lag windows per side of
    the lambda-bar profile; onset_before_after and burst_before_after are
    T_w [s], the windows of the before/after means and of V's rise (see EventKindResult).
    """

    onset_rest: float = 1.0
    onset_rise: float = 0.25
    onset_smooth: float = 0.2
    smooth: float = 0.5
    burst_after: float = 3.0
    burst_k: float = 4.0
    burst_baseline: float = 2.0
    burst_refractory: float = 1.0
    onset_half_width: float = 20.0
    burst_half_width: float = 2.0
    onset_before_after: float = 2.0
    burst_before_after: float = 0.5
    profile_windows: int = 8
    n_boot: int = 1000
    bootstrap_seed: int = 0

    def check(self, bin_s: float, record_s: float) -> None:
        """GranchaosError naming the field unless these choices can be applied to records of
        `record_s` seconds in bins of `bin_s` [s] (checked before any run is computed)."""
        for name, value in vars(self).items():
            if name in ("n_boot", "bootstrap_seed", "burst_after", "burst_refractory"):
                ok = value >= (2 if name == "n_boot" else 0)
            elif name == "profile_windows":
                ok = value >= 1
            else:
                ok = value > 0
            if not (ok and np.isfinite(value)):
                raise GranchaosError(f"events parameter {name} = {value} is out of range")
        if self.burst_baseline < 3 * bin_s:
            raise GranchaosError(f"burst baseline {self.burst_baseline:g} s must span at least "
                                 f"3 bins of {bin_s:g} s")
        if self.onset_rest >= record_s:
            raise GranchaosError(f"onset rest window {self.onset_rest:g} s must be shorter than "
                                 f"the onset record ({record_s:g} s)")


@dataclass
class EventKindResult:
    """One kind of event of the drum: the events, their triggered average and its statistics.

    events: {"run_index" (n,), "time" [s], "size" [m/s]}; average: TriggeredAverage of
    "lambda" [1/s] and "V" [m/s]; stats: {name: (value, bootstrap error)}: "lambda_before",
    "lambda_after" [1/s] (lambda-bar over [-T_w, 0) and (0, T_w]); lags [s]: "lambda_up" (the
    smoothed lambda-bar last rises through 0 before its peak within the lags of [-T, T] that
    at least half the events reach), "lambda_peak" (over the same lags),
    "V_half_rise" (the smoothed V-bar rises halfway from its value at -T_w to its peak in
    [-T_w, T_w]), "V_peak", "lead" = V_half_rise - lambda_up (> 0: lambda-bar turns positive
    before V rises), for the onset "lambda_zero_fit" (root of a line through lambda-bar over
    (0, T], the paper's Fig. 3 method); NAME_defined is the fraction of replicates in which
    NAME is defined (NaN values are undefined); smoothed: {q: {"mean", "err", "low",
    "high"}} the Eq. (2) moving averages (width params.smooth) with their bootstrap;
    profile: {"edges" (w+1,) [s], "lambda" (w,) [1/s], "lambda_err" (w,) [1/s]} lambda-bar
    over consecutive lag windows (params.profile_windows per side) with bootstrap errors."""

    events: dict[str, np.ndarray]
    average: object
    stats: dict[str, tuple[float, float]]
    smoothed: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    profile: dict[str, np.ndarray] = field(default_factory=dict)


def detect_drum_events(rec: OnsetRecords, params: DrumEventParams) -> dict[str, list]:
    """Per run, the avalanche onset and the V bursts of its continuous avalanche.

    Returns {"onset": [times (0 or 1,) [s] per run], "bursts": [...], "onset_size": [...],
    "burst_size": [...]} in the row order of rec."""
    from . import events as ev

    out = {"onset": [], "bursts": [], "onset_size": [], "burst_size": []}
    for r in range(rec.runs):
        V = rec.series["V"][r]
        onset = ev.avalanche_onset(rec.t, V, rest=params.onset_rest, rise=params.onset_rise,
                                   smooth=params.onset_smooth)
        out["onset"].append(onset.times)
        out["onset_size"].append(onset.size)
        span_start = (onset.times[0] if onset.count else rec.t[-1]) + params.burst_after
        if span_start < rec.t[-1] - params.burst_baseline:
            b = ev.bursts(rec.t, V, k=params.burst_k, baseline=params.burst_baseline,
                          refractory=params.burst_refractory, span=(span_start, rec.t[-1]))
            out["bursts"].append(b.times)
            out["burst_size"].append(b.size)
        else:
            out["bursts"].append(np.zeros(0))
            out["burst_size"].append(np.zeros(0))
    return out


def _kind_stats(avg, half_width: float, before_after: float, params, fit: bool) -> dict:
    """{name: (value, bootstrap error)} of one triggered average (see EventKindResult)."""
    from . import analysis
    from . import events as ev

    near = (-before_after, before_after)
    # lags that at least half the events reach: at the edges a few events make a noisy mean
    well = avg.lag[avg.count >= 0.5 * avg.events]
    whole = (float(well.min()), float(well.max()))
    w = params.smooth
    statistics = {
        "lambda_before": (["lambda"], lambda lag, y: ev.window_mean(lag, y, (-before_after, -1e-9))),
        "lambda_after": (["lambda"], lambda lag, y: ev.window_mean(lag, y, (1e-9, before_after))),
        "lambda_up": (["lambda"], lambda lag, y: ev.crossing_before_peak(lag, y, whole, level=0.0,
                                                                          smooth=w)),
        "lambda_peak": (["lambda"], lambda lag, y: ev.peak_lag(lag, y, whole, smooth=w)),
        "V_half_rise": (["V"], lambda lag, v: ev.crossing_before_peak(lag, v, near, smooth=w)),
        "V_peak": (["V"], lambda lag, v: ev.peak_lag(lag, v, near, smooth=w)),
        "lead": (["lambda", "V"],
                 lambda lag, y, v: ev.crossing_before_peak(lag, v, near, smooth=w)
                 - ev.crossing_before_peak(lag, y, whole, level=0.0, smooth=w)),
    }
    if fit:  # the paper's way for the onset: a line through lambda-bar after the event
        def zero_fit(lag, y):
            try:
                return analysis.linear_zero_crossing(lag, y, (1e-9, half_width)).t_star
            except analysis.AnalysisError:
                return float("nan")

        statistics["lambda_zero_fit"] = (["lambda"], zero_fit)
    out = {}
    for key, (names, fn) in statistics.items():
        value, err, boot = ev.bootstrap_statistic(avg, names, fn, seed=params.bootstrap_seed)
        out[key] = (value, err)
        out[f"{key}_defined"] = (float(np.mean(np.isfinite(boot))), float("nan"))
    return out


def _kind_result(rec, times, sizes, half_width, before_after, params, fit) -> EventKindResult:
    from . import events as ev

    avg = ev.triggered_average(rec.t, {"lambda": rec.series["lambda"], "V": rec.series["V"]},
                               times, half_width, n_boot=params.n_boot,
                               seed=params.bootstrap_seed, units={"lambda": "1/s", "V": "m/s"})
    stats = _kind_stats(avg, half_width, before_after, params, fit)
    run_index = np.concatenate([np.full(np.size(tm), i) for i, tm in zip(rec.run_index, times)]
                               or [np.zeros(0)]).astype(np.int64)
    events = {"run_index": run_index, "time": np.concatenate(times or [np.zeros(0)]),
              "size": np.concatenate(sizes or [np.zeros(0)])}
    smoothed = {q: ev.smoothed_average(avg, q, params.smooth, seed=params.bootstrap_seed)
                for q in avg.units}
    edges = np.linspace(-half_width, half_width, 2 * params.profile_windows + 1)
    means, errs = ev.window_profile(avg, "lambda", edges, seed=params.bootstrap_seed)
    profile = {"edges": edges, "lambda": means, "lambda_err": errs}
    return EventKindResult(events, avg, stats, smoothed, profile)


def analyse_records(rec: OnsetRecords, params: DrumEventParams = DrumEventParams()) -> dict:
    """Events of every run and their triggered averages: {"onset": EventKindResult,
    "bursts": EventKindResult}.  GranchaosError if fewer than 3 runs have an event of a kind
    (that kind is then missing, and the reason is under "skipped")."""
    from .events import EventError

    found = detect_drum_events(rec, params)
    out, skipped = {}, {}
    for kind, sizes, half, ba in (("onset", "onset_size", params.onset_half_width,
                                   params.onset_before_after),
                                  ("bursts", "burst_size", params.burst_half_width,
                                   params.burst_before_after)):
        try:
            out[kind] = _kind_result(rec, found[kind], found[sizes], half, ba, params,
                                     fit=kind == "onset")
        except EventError as exc:
            skipped[kind] = str(exc)
    out["skipped"] = skipped
    out["params"] = params
    return out


# ------------------------------------------------------------------------- file and figure

# --------------------------------------------------------------------------- the command

def run_drum_events(config: Config, runs: int, out_dir, *, ensemble_seed: int = 0,
                    bin_s: float = DEFAULT_BIN_S, params: DrumEventParams = DrumEventParams(),
                    scheduler: str | None = None, n_workers: int | None = 1,
                    progress: bool = True, command: str = "") -> dict:
    """`granchaos events drum`: records (resumed) -> events -> DIR/events.h5 and DIR/events.png.

    Returns {"records": OnsetRecords, "result": analyse_records(...), "failed": {index: reason},
    "paths": {name: Path}}."""
    from .ensemble_file import steps_per_bin

    if runs < 3:
        raise GranchaosError(f"--runs {runs}: the bootstrap over runs needs at least 3")
    steps_per_bin(bin_s, config.model.dt)
    params.check(bin_s, config.protocol.onset_duration)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records_path = out_dir / "records.h5"
    rec = compute_records(config, ensemble_seed, runs, records_path, bin_s=bin_s,
                          scheduler=scheduler, n_workers=n_workers, progress=progress)
    rec, failed = read_records(records_path)
    wanted = rec.run_index < runs
    rec = _subset(rec, wanted)
    if rec.runs < 3:
        raise GranchaosError(f"only {rec.runs} runs finished ({len(failed)} failed); the "
                             "event analysis needs at least 3")
    result = analyse_records(rec, params)
    if "onset" not in result and "bursts" not in result:
        raise GranchaosError("no event kind has events in 3 runs: "
                             + "; ".join(f"{k}: {v}" for k, v in result["skipped"].items()))
    paths = {"records": records_path, "result": out_dir / "events.h5",
             "figure": out_dir / "events.png"}
    write_result(paths["result"], rec, result, params, command=command)
    plot_result(result, paths["figure"])
    return {"records": rec, "result": result, "failed": failed, "paths": paths}


def _subset(rec: OnsetRecords, mask) -> OnsetRecords:
    return OnsetRecords(rec.t, {q: s[mask] for q, s in rec.series.items()}, rec.run_index[mask],
                        rec.config, rec.ensemble_seed, rec.bin_s, rec.settle_time[mask],
                        rec.seconds[mask])


def summary_lines(result: dict) -> list[str]:
    """One line per event kind: events, runs, lambda-bar before/after, the lags of its rise."""
    lines = []
    for kind in ("onset", "bursts"):
        if kind not in result:
            lines.append(f"{kind}: skipped ({result['skipped'].get(kind, '')})")
            continue
        r = result[kind]
        s = r.stats
        def fmt(name, unit):
            value, err = s[name]
            return f"{value:+.3f} ± {err:.3f} {unit}" if np.isfinite(value) else "undefined"

        line = (f"{kind}: {r.average.events} events in {r.average.runs} runs; lambda-bar before "
                f"{fmt('lambda_before', '1/s')}, after {fmt('lambda_after', '1/s')}; lambda-bar "
                f"rises through 0 at {fmt('lambda_up', 's')}, V-bar half rise at "
                f"{fmt('V_half_rise', 's')}, lead {fmt('lead', 's')}")
        if "lambda_zero_fit" in s:
            line += f"; line through lambda-bar after the event crosses 0 at {fmt('lambda_zero_fit', 's')}"
        lines.append(line)
    return lines
