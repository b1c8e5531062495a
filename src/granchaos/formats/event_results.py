"""The result file of the drum's event analysis (``DIR/events.h5``, format
``granchaos-event-averages/1``): event-triggered averages, their statistics and the events.

Written atomically by :func:`write_result` from :func:`granchaos.drum_events.analyse_records`'
result and its :class:`granchaos.drum_events.DrumEventParams` (any dataclass: stored as JSON).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import h5py

from .onset_records import OnsetRecords, labelled_dataset
from .run_file import atomic_path, provenance

RESULT_FORMAT = "granchaos-event-averages/1"
"""Format tag of ``events.h5``."""

def _stat_unit(name: str) -> str:
    """The unit of an event statistic: fractions 1, lambda-bar 1/s, times s."""
    if name.endswith("_defined"):
        return "1"
    return "1/s" if name in ("lambda_before", "lambda_after") else "s"


def write_result(path, rec: OnsetRecords, result: dict, params,
                 command: str = "") -> None:
    """Write the triggered averages and events to `path` (HDF5, atomically).

    Root attrs: format, config, ensemble_seed, runs, bin_width [s], params (JSON), command,
    provenance.  One group per event kind ("onset", "bursts") with datasets lag [s], count [1],
    {q}_mean, {q}_err, {q}_low, {q}_high for q in lambda [1/s] and V [m/s] (unit in attrs),
    events/run_index, events/time [s], events/size [m/s]; attrs runs, events, half_width [s],
    n_boot and each statistic as NAME, NAME_err, NAME_unit."""
    path = Path(path)
    tmp = atomic_path(path)
    with h5py.File(tmp, "w") as f:
        f.attrs.update(format=RESULT_FORMAT, config=rec.config, ensemble_seed=rec.ensemble_seed,
                       runs=rec.runs, bin_width=rec.bin_s, bin_width_unit="s",
                       params=json.dumps(asdict(params)), command=command,
                       skipped=json.dumps(result.get("skipped", {})), **provenance())
        for kind in ("onset", "bursts"):
            if kind not in result:
                continue
            res = result[kind]
            avg = res.average
            g = f.create_group(kind)
            g.attrs.update(runs=avg.runs, events=avg.events, n_boot=avg.n_boot,
                           half_width=float(avg.lag[-1]), half_width_unit="s")
            for name, (value, err) in res.stats.items():
                g.attrs[name] = value
                if not name.endswith("_defined"):  # a fraction of replicates has no error
                    g.attrs[f"{name}_err"] = err
                g.attrs[f"{name}_unit"] = _stat_unit(name)
            labelled_dataset(g, "lag", avg.lag, "s", "t - t_event")
            labelled_dataset(g, "count", avg.count, "1", "events with a sample at this lag")
            for q, unit in avg.units.items():
                for part, doc in (("mean", "average over events and runs"),
                                  ("err", "bootstrap standard error over runs"),
                                  ("low", "16th percentile of the bootstrap replicates"),
                                  ("high", "84th percentile of the bootstrap replicates")):
                    labelled_dataset(g, f"{q}_{part}", getattr(avg, part)[q], unit, f"{q}: {doc}")
                for part, doc in (("mean", "Eq. (2) moving average of the mean"),
                                  ("err", "bootstrap standard error of the moving average"),
                                  ("low", "16th percentile of the smoothed replicates"),
                                  ("high", "84th percentile of the smoothed replicates")):
                    d = labelled_dataset(g, f"{q}_smooth_{part}", res.smoothed[q][part], unit,
                                 f"{q}: {doc}")
                    d.attrs["width"], d.attrs["width_unit"] = params.smooth, "s"
            p = g.create_group("profile")
            labelled_dataset(p, "edges", res.profile["edges"], "s", "lag window edges")
            labelled_dataset(p, "lambda", res.profile["lambda"], "1/s", "lambda-bar over each lag window")
            labelled_dataset(p, "lambda_err", res.profile["lambda_err"], "1/s",
                     "bootstrap standard error over runs")
            e = g.create_group("events")
            labelled_dataset(e, "run_index", res.events["run_index"], "1", "run of each event")
            labelled_dataset(e, "time", res.events["time"], "s", "event time in the onset record")
            labelled_dataset(e, "size", res.events["size"], "m/s", "amplitude in V")
    os.replace(tmp, path)
