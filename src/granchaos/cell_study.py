"""The sheared couette cell against the packing fraction: global exponents, slips, the contrast.

The analysis of a sweep of kind ``"shear"`` over ``geometry.phi`` (studies/shear-cell/
phi-sweep.toml; written to docs/shear-cell.md by :mod:`granchaos.cell_study_page`), from the
per-run block averages every shear ensemble stores (``protocol.block`` [s]):

1. **Global exponents** (:func:`global_exponents`).  Per run, lambda_1 is the time average of
   ``lambda_all`` over the shear record: the growth rate of the whole tangent vector, which is
   renormalised as a whole every step, so its average over the record is exactly
   ln(|du(t1)| / |du(t0)|) / (t1 - t0), the Benettin estimate of the largest exponent [1/s].  Per
   value: mean and standard error over runs, likewise the paper's lambda (rattlers excluded),
   the inner-ring torque and V, and the fraction of runs that are sheared
   (:data:`SHEARED_TORQUE`).  The crossing phi* of lambda_1(phi) through zero
   (:func:`zero_crossing`): linear interpolation between the two values that bracket the first
   sign change, its error a bootstrap over runs (each value's runs redrawn independently).
2. **The first k exponents** (:func:`spectrum_exponents`): from a second sweep with
   ``lyapunov.vectors = k`` binned at the whole record (one bin a run), whose stored mean and
   variance over runs of that bin are those of each run's time-averaged local exponents.
3. **Slips** (:func:`cell_events`): in every sheared run, drops of the inner-ring stress
   |T_ring0| (:func:`granchaos.events.drops`) by at least ``drop_fraction`` of the run's median
   |T_ring0|, after a moving average over one bump period of the inner ring (its n wall disks
   pass a point every 2 pi / (n omega) seconds and modulate the torque at that period: the
   average removes that deterministic loading, :func:`bump_period`), and bursts of V (:func:`granchaos.events.bursts`, the drum's options); then
   lambda, V and |T_ring0| averaged over events and runs against t - t_event, with the drum's
   statistics (:func:`granchaos.drum_events._kind_stats`: lambda-bar before and after, the lag
   of its rise through zero, V's half rise, the lead).  The drum's result of the same method
   (docs/events/events.h5, ``granchaos events drum``) is read for the comparison.
"""
from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import GranchaosError
from .study_blocks import mean_se as _mean_se
from .sweep import Spec, SweepError

RECORD = "shear"
"""The record of the shear protocol (cell_protocols.py) that every statistic is read from."""

SHEARED_TORQUE = 1e-6
"""A run is sheared when the median of |T_ring0| over its record is at least this [N m]: the
inner ring then drags a packing that presses on it.  In the runs measured the medians fall in
two groups four orders of magnitude apart (below 1e-7 N m: the disks have left the ring and the
packing relaxes at rest; above 1e-4 N m: it is sheared); the report states the largest and the
smallest median of each group."""


@dataclass(frozen=True)
class CellEventParams:
    """The choices of the cell's event analysis (docs/shear-cell.md justifies each).

    drop_fraction: a slip is a drop of |T_ring0| by at least this fraction of the run's median
    |T_ring0| [1]; burst_k, burst_baseline [s], burst_refractory [s]: the V bursts, as the drum's
    (:class:`granchaos.drum_events.DrumEventParams`); half_width: T [s] of the triggered
    averages; before_after: T_w [s] of the before/after means and of V's rise; smooth [s]: the
    Eq. (2) width of the reported averages; skip [s]: events closer than this to the record's
    start are not used (their window would start before it); n_boot replicates over runs,
    bootstrap_seed; profile_windows: lag windows per side of the lambda-bar profile."""

    drop_fraction: float = 0.1
    burst_k: float = 4.0
    burst_baseline: float = 2.0
    burst_refractory: float = 1.0
    half_width: float = 2.0
    before_after: float = 0.5
    smooth: float = 0.5
    skip: float = 0.0
    n_boot: int = 1000
    bootstrap_seed: int = 0
    profile_windows: int = 8


@dataclass
class CellRecords:
    """Per-run block averages of one value's shear record (SI).

    t: (B,) block centres [s]; series: {"lambda" [1/s], "lambda_all" [1/s], "V" [m/s],
    "stress" = |T_ring0| [N m], "T_ring1" [N m]}, each (runs, B); run_index (runs,);
    bump_period [s]: :func:`bump_period` of the cell (0: no smoothing before the drops);
    n_mobile: the cell's number of mobile disks at this phi (0 if unknown); seconds_per_run:
    the mean compute time of one run on its worker [s] (None if not recorded)."""

    t: np.ndarray
    series: dict[str, np.ndarray]
    run_index: np.ndarray
    bump_period: float = 0.0
    n_mobile: int = 0
    seconds_per_run: float | None = None

    @property
    def runs(self) -> int:
        return int(self.run_index.size)

    def bump_averaged_stress(self) -> np.ndarray:
        """(runs, B) |T_ring0| [N m] averaged over one bump period (:func:`period_average`;
        unchanged when bump_period is 0), computed once and kept."""
        if getattr(self, "_smooth", None) is None:
            dt = float(self.t[1] - self.t[0]) if self.t.size > 1 else 1.0
            self._smooth = period_average(self.series["stress"], self.bump_period / dt)
        return self._smooth


def bump_period(config) -> float:
    """2 pi / (n |omega_in|) [s]: the time in which the inner ring's n wall disks
    (:func:`granchaos.couette.ring_count`) move on by one; 0 for a ring at rest."""
    from .couette import ring_count

    geo = config.geometry
    n = ring_count(geo.r_inner, geo.d_wall)
    return 2 * np.pi / (n * abs(geo.inner_omega)) if geo.inner_omega else 0.0


def period_average(x, period: float) -> np.ndarray:
    """The centred moving average of x (..., B) over `period` samples (a real number >= 1): the
    floor(period) central taps (odd count) weigh 1, the two outer ones share the rest, so that a
    component of exactly that period averages to zero; at the edges the window is cut and the
    weights renormalised.  period < 1 returns x unchanged."""
    x = np.asarray(x, float)
    if period < 1:
        return x
    m = int(np.floor(period))
    m -= 1 - m % 2  # odd
    edge = (period - m) / 2
    w = np.concatenate(([edge], np.ones(m), [edge]))
    pad = (w.size - 1) // 2
    out = np.empty_like(x)
    flat = x.reshape(-1, x.shape[-1])
    res = out.reshape(-1, x.shape[-1])
    norm = np.convolve(np.ones(x.shape[-1]), w, mode="full")[pad:pad + x.shape[-1]]
    for r in range(flat.shape[0]):
        res[r] = np.convolve(flat[r], w, mode="full")[pad:pad + x.shape[-1]] / norm
    return out


def value_records(spec: Spec, label: str) -> CellRecords | None:
    """The block averages of every finished run of one value (its chunk files merged, exactly),
    None without any; SweepError unless they hold the torque and lambda_all blocks."""
    from .ensemble_file import read_ensemble
    from .sweep_report import run_cost, value_ensemble

    with tempfile.TemporaryDirectory() as tmp:
        path, files = value_ensemble(spec, label, Path(tmp))
        if path is None:
            return None
        rec = read_ensemble(path).records[RECORD]
    cost = run_cost(files)
    b = rec.blocks
    for q in ("lambda_all", "T_ring0"):
        if q not in b or np.isnan(b[q]).all():
            raise SweepError(f"{spec.parameter} = {label}: the files hold no blocks of {q} "
                             "(computed before they were stored)")
    series = {"lambda": b["lambda"], "lambda_all": b["lambda_all"], "V": b["V"],
              "stress": np.abs(b["T_ring0"]), "T_ring1": b["T_ring1"]}
    from .couette import CouetteCell

    cfg = spec.configs[label]
    return CellRecords(np.asarray(rec.block_t, float), series, np.asarray(rec.block_run_index),
                       bump_period(cfg), CouetteCell.from_config(cfg).n_mobile,
                       cost["compute_s"] / cost["runs_timed"] if cost["runs_timed"] else None)


def run_averages(rec: CellRecords) -> dict[str, np.ndarray]:
    """Per run (runs,): lambda_1 and the paper's lambda [1/s] (record means of lambda_all and
    lambda), the median stress |T_ring0| [N m], the mean V [m/s], whether it is sheared, and the
    stress's standard deviation over its median, raw ("stress_cv") and after the average over
    one bump period ("stress_cv_smooth") [1]."""
    raw = rec.series["stress"]
    stress = np.nanmedian(raw, axis=1)
    smooth = rec.bump_averaged_stress()
    with np.errstate(invalid="ignore", divide="ignore"):
        cv, cv_smooth = np.nanstd(raw, axis=1) / stress, np.nanstd(smooth, axis=1) / stress
    return {"lambda_1": np.nanmean(rec.series["lambda_all"], axis=1),
            "lambda": np.nanmean(rec.series["lambda"], axis=1),
            "stress": stress, "V": np.nanmean(rec.series["V"], axis=1),
            "sheared": stress >= SHEARED_TORQUE, "stress_cv": cv, "stress_cv_smooth": cv_smooth}


def global_exponents(records: dict[str, CellRecords], values: dict[str, float]) -> list[dict]:
    """One row per value with runs: {"label", "phi", "runs", "n_mobile", "sheared" (runs sheared),
    "lambda_1", "lambda_1_sheared", "lambda" (mean ± SE over runs, [1/s]), "stress" [N m],
    "V" [m/s] (mean ± SE), "stress_cv", "stress_cv_smooth" (sheared runs, [1], see
    :func:`run_averages`), "stress_split" (largest median of the runs at rest, smallest of the
    sheared runs, [N m])}."""
    rows = []
    for label, rec in records.items():
        a = run_averages(rec)
        s = a["sheared"]
        rows.append({"label": label, "phi": float(values[label]), "runs": rec.runs,
                     "n_mobile": rec.n_mobile, "seconds_per_run": rec.seconds_per_run,
                     "sheared": int(s.sum()), "lambda_1": _mean_se(a["lambda_1"]),
                     "lambda_1_sheared": _mean_se(a["lambda_1"][s]),
                     "lambda": _mean_se(a["lambda"]), "stress": _mean_se(a["stress"]),
                     "V": _mean_se(a["V"]), "stress_cv": _mean_se(a["stress_cv"][s]),
                     "stress_cv_smooth": _mean_se(a["stress_cv_smooth"][s]),
                     "stress_split": [float(a["stress"][~s].max()) if (~s).any() else None,
                                      float(a["stress"][s].min()) if s.any() else None]})
    return rows


def _crossing(phi: np.ndarray, y: np.ndarray) -> float:
    """phi where the piecewise-linear y(phi) first changes sign (NaN if it never does)."""
    for j in range(phi.size - 1):
        if y[j] == 0.0:
            return float(phi[j])
        if np.sign(y[j]) != np.sign(y[j + 1]) and np.isfinite(y[j]) and np.isfinite(y[j + 1]):
            return float(phi[j] + (phi[j + 1] - phi[j]) * y[j] / (y[j] - y[j + 1]))
    return float("nan")


def zero_crossing(phi, per_run: list[np.ndarray], *, n_boot: int = 1000, seed: int = 0) -> dict:
    """The crossing phi* of the mean over runs of a per-run quantity (e.g. lambda_1) through 0.

    phi: (P,) ascending values; per_run: P arrays of per-run values.  Linear interpolation
    between the two values bracketing the first sign change of the means; error: half the
    width of the central 68 % of n_boot replicates, each value's runs redrawn with replacement
    independently (replicates without a sign change are left out and counted).  Returns
    {"value", "err", "defined" (fraction of replicates with a crossing), "bracket": [phi_lo,
    phi_hi] or None}."""
    phi = np.asarray(phi, float)
    runs = [np.asarray(x, float)[np.isfinite(x)] for x in per_run]
    means = np.array([x.mean() if x.size else np.nan for x in runs])
    value = _crossing(phi, means)
    rng = np.random.default_rng(seed)
    boot = np.empty(n_boot)
    for b in range(n_boot):
        m = np.array([rng.choice(x, x.size).mean() if x.size else np.nan for x in runs])
        boot[b] = _crossing(phi, m)
    ok = boot[np.isfinite(boot)]
    err = float(np.diff(np.percentile(ok, [16, 84]))[0] / 2) if ok.size > 1 else None
    bracket = None
    if np.isfinite(value):
        j = int(np.searchsorted(phi, value, side="right")) - 1
        bracket = [float(phi[max(j, 0)]), float(phi[min(j + 1, phi.size - 1)])]
    return {"value": value if np.isfinite(value) else None, "err": err,
            "defined": float(ok.size / n_boot), "bracket": bracket}


def spectrum_exponents(spec: Spec) -> list[dict]:
    """Per value of a k-vector sweep binned at the whole record: {"label", "phi", "runs",
    "exponents": [{"value", "err"}] for lambda_1..k [1/s] (mean and standard error over runs of
    each run's time-averaged local exponent)}; values without runs are left out."""
    from .ensemble_file import read_ensemble
    from .sweep_report import value_ensemble

    k = spec.base.lyapunov.vectors
    if k < 2:
        raise SweepError(f"{spec.path}: the spectrum sweep needs lyapunov.vectors >= 2 (got {k})")
    rows = []
    for label, value in zip(spec.labels, spec.values):
        with tempfile.TemporaryDirectory() as tmp:
            path, _ = value_ensemble(spec, label, Path(tmp))
            if path is None:
                continue
            rec = read_ensemble(path).records[RECORD]
        if rec.t.size != 1:
            raise SweepError(f"{spec.path}: sweep.bin must be the whole shear record (one bin a "
                             f"run); the files hold {rec.t.size} bins")
        exps = []
        for q in range(1, k + 1):
            s = rec.extra[f"lambda_{q}"]
            n = int(s["count"][0])
            err = float(np.sqrt(s["var"][0] * n / (n - 1) / n)) if n > 1 else None
            exps.append({"value": float(s["mean"][0]), "err": err})
        rows.append({"label": label, "phi": float(value), "runs": int(rec.count[0]),
                     "exponents": exps})
    return rows


def detect_cell_events(rec: CellRecords, params: CellEventParams) -> dict[str, list]:
    """Per run: {"slips": times [s] of the drops of |T_ring0| (sheared runs only),
    "slip_size" [N m], "bursts": times of the V bursts, "burst_size" [m/s]}, row order of rec."""
    from . import events as ev

    a = run_averages(rec)
    span = (rec.t[0] + params.skip, rec.t[-1])
    stress = rec.bump_averaged_stress()
    out = {"slips": [], "slip_size": [], "bursts": [], "burst_size": []}
    none = np.zeros(0)
    for r in range(rec.runs):
        if not a["sheared"][r]:
            for key in out:
                out[key].append(none)
            continue
        d = ev.drops(rec.t, stress[r],
                     threshold=params.drop_fraction * a["stress"][r], span=span)
        b = ev.bursts(rec.t, rec.series["V"][r], k=params.burst_k,
                      baseline=params.burst_baseline, refractory=params.burst_refractory,
                      span=span)
        out["slips"].append(d.times)
        out["slip_size"].append(d.size)
        out["bursts"].append(b.times)
        out["burst_size"].append(b.size)
    return out


def _drum_params(params: CellEventParams):
    from .drum_events import DrumEventParams

    return DrumEventParams(smooth=params.smooth, n_boot=params.n_boot,
                           bootstrap_seed=params.bootstrap_seed,
                           profile_windows=params.profile_windows)


def cell_events(rec: CellRecords, params: CellEventParams = CellEventParams()) -> dict:
    """Slips and V bursts of every sheared run, their triggered averages of lambda [1/s], V [m/s]
    and the stress |T_ring0| [N m], and the drum's statistics of each: {"slips":
    EventKindResult, "bursts": EventKindResult, "stress": {"lag", "mean", "err"} the triggered
    average around slips of the stress averaged over one bump period (what the drops are found
    in), "lambda_all": the same of lambda_all with its before/after means
    (:func:`_lambda_all_around`), "skipped": {kind: reason}}."""
    from . import events as ev
    from .drum_events import _kind_result

    found = detect_cell_events(rec, params)
    out, skipped = {}, {}
    for kind, sizes in (("slips", "slip_size"), ("bursts", "burst_size")):
        try:
            out[kind] = _kind_result(rec, found[kind], found[sizes], params.half_width,
                                     params.before_after, _drum_params(params), fit=False)
        except ev.EventError as exc:
            skipped[kind] = str(exc)
    if "slips" in out:
        smooth = rec.bump_averaged_stress()
        avg = ev.triggered_average(rec.t, {"stress": smooth, "lambda_all": rec.series["lambda_all"]},
                                   found["slips"], params.half_width, n_boot=params.n_boot,
                                   seed=params.bootstrap_seed,
                                   units={"stress": "N*m", "lambda_all": "1/s"})
        out["stress"] = {"lag": avg.lag, "mean": avg.mean["stress"], "err": avg.err["stress"]}
        out["lambda_all"] = _lambda_all_around(avg, params)
    out["skipped"] = skipped
    return out


def _lambda_all_around(avg, params: CellEventParams) -> dict:
    """lambda_1's reading of the slips: the triggered average of lambda_all [1/s], its means
    over [-T_w, 0) and (0, T_w] and over the profile's lag windows, with bootstrap errors over
    runs (as the paper's lambda)."""
    from . import events as ev

    w = params.before_after
    out = {"lag": avg.lag, "mean": avg.mean["lambda_all"], "err": avg.err["lambda_all"]}
    for key, window in (("before", (-w, -1e-9)), ("after", (1e-9, w))):
        value, err, _ = ev.bootstrap_statistic(
            avg, ["lambda_all"], lambda lag, y, win=window: ev.window_mean(lag, y, win),
            seed=params.bootstrap_seed)
        out[key] = {"value": float(value), "err": float(err)}
    edges = np.linspace(-params.half_width, params.half_width, 2 * params.profile_windows + 1)
    means, errs = ev.window_profile(avg, "lambda_all", edges, seed=params.bootstrap_seed)
    out["profile"] = {"edges": edges, "lambda_all": means, "lambda_all_err": errs}
    return out


def pooled(records: dict[str, CellRecords], labels) -> CellRecords:
    """The runs of several values as one set (the same block times), for averages over all
    sheared runs; run indices offset by 10^6 per value so that they stay distinct."""
    recs = [records[x] for x in labels if x in records]
    if not recs:
        raise GranchaosError("no value with runs to pool")
    n = min(r.t.size for r in recs)
    series = {q: np.concatenate([r.series[q][:, :n] for r in recs]) for q in recs[0].series}
    index = np.concatenate([r.run_index + 10**6 * j for j, r in enumerate(recs)])
    return CellRecords(recs[0].t[:n], series, index, recs[0].bump_period)


def drum_result(path) -> dict:
    """The drum's event result (``granchaos events drum``, docs/events/events.h5): per kind
    ("onset", "bursts") its statistics {name: (value, err)}, events, runs, the smoothed
    lambda-bar and V-bar ("lag" [s], "lambda" [1/s], "V" [m/s]) and the lambda-bar profile
    over lag windows ("profile": {"edges" [s], "lambda", "lambda_err" [1/s]});
    GranchaosError if the file cannot be read."""
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            out = {}
            for kind in ("onset", "bursts"):
                if kind not in f:
                    continue
                g = f[kind]
                stats = {k: (float(g.attrs[k]), float(g.attrs.get(f"{k}_err", np.nan)))
                         for k in ("lambda_before", "lambda_after", "lambda_up", "V_half_rise",
                                   "lead") if k in g.attrs}
                out[kind] = {"stats": stats, "events": int(g.attrs["events"]),
                             "lag": g["lag"][()], "lambda": g["lambda_smooth_mean"][()],
                             "V": g["V_smooth_mean"][()],
                             "profile": {k: g["profile"][k][()]
                                         for k in ("edges", "lambda", "lambda_err")}}
            out["runs"] = int(f.attrs["runs"])
            return out
    except (OSError, KeyError) as exc:
        raise GranchaosError(f"{path}: cannot read the drum's event result ({exc})") from None


def with_params(params: CellEventParams, **changes) -> CellEventParams:
    """A copy of params with some fields changed (the sensitivity rows)."""
    return dataclasses.replace(params, **changes)
