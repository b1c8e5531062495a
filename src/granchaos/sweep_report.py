"""The report of a parameter sweep (docs/sweep.md): every value's chunk files merged and
analysed at that value's windows, the paper's estimates against the parameter with errors, the
lag trends and verdicts, figures, sweep.json and the markdown page (``granchaos sweep report``).

Every number of the page comes from the report dict that is also written to sweep.json.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .sweep import HOLD_POSITIVE_S, SWEEP_FORMAT, Spec, SweepError, sweep_status
from .text_format import difference_cell, estimate_cell, root_cell, spearman_cell, value_err


def first_robust_upcrossing(t, lam_bar, t_from: float, hold_s: float = HOLD_POSITIVE_S) -> float | None:
    """The first time t >= t_from [s] at which lambda-bar [1/s] turns from negative to >= 0 and
    then stays >= 0 for hold_s [s] (within the record; NaN samples end a stretch); None if none."""
    from .avalanche_onset import robust_upcrossing

    t, y = np.asarray(t, float), np.asarray(lam_bar, float)
    after = t >= t_from
    return robust_upcrossing(t[after], y[after], 0.0, hold_s)


def value_ensemble(spec: Spec, label: str, tmp: Path) -> tuple[Path | None, list[Path]]:
    """One file holding every run of the value so far: the reused file, the single chunk file,
    or the chunk files merged into tmp (exact); (None, []) without any."""
    from .ensemble_file import merge_files
    from .formats.run_file import provenance

    files = spec.files_of(label)
    files = [f for f in files if _runs_done(f) > 0]
    if not files:
        return None, []
    if len(files) == 1:
        return files[0], files
    merged = tmp / f"{spec.field_name}-{label}.h5"
    merge_files(files, merged, prov=provenance(), command="granchaos sweep report (merge)")
    return merged, files


def _runs_done(path: Path) -> int:
    from .ensemble_file import describe_file

    return describe_file(path)["runs_done"]


def run_cost(files: list[Path]) -> dict:
    """{"runs_timed", "compute_s" [s], "runs_per_core_hour"} over the sessions of `files`."""
    from .ensemble_file import session_cost

    runs, sec = 0, 0.0
    for f in files:
        c = session_cost(f)
        runs += c["runs"]
        sec += c["compute_s"]
    return {"runs_timed": runs, "compute_s": sec,
            "runs_per_core_hour": (3600.0 * runs / sec) if sec > 0 else None}


def _failed_runs(files: list[Path]) -> dict[str, str]:
    """{run index: reason} of the runs that failed in the value's files (a failed run is kept
    out of the statistics and named in the file, never silently dropped)."""
    from .ensemble_file import describe_file

    out = {}
    for f in files:
        out.update({str(k): str(v) for k, v in describe_file(f)["runs_failed"].items()})
    return out


RECORD_START_S = 0.5
"""Seconds at the start of the onset record over which V-bar is averaged for the speed scale."""


def rigid_rotation_speed(snapshot, omega: float) -> float | None:
    """The global speed V [m/s] the mobile disks of `snapshot` would have turning rigidly with
    the drum: |omega| sqrt(sum_i |r_i - c|^2), c the centre of the wall disks (the drum axis).
    None without a snapshot."""
    if snapshot is None:
        return None
    wall = np.asarray(snapshot.is_wall, bool)
    centre = snapshot.positions[wall].mean(axis=0)
    r = snapshot.positions[~wall] - centre
    return abs(omega) * math.sqrt(float(np.sum(r * r)))


def speed_scale(ens, omega: float) -> dict:
    """How much of the paper's V (lab frame) is the drum's rigid rotation: V_rigid of the settled
    pile (:func:`rigid_rotation_speed`), V-bar over the first RECORD_START_S of the onset record
    and over its last 5 s [m/s], V_rigid / V-bar(start) and the avalanche's rise
    V-bar(end) / V-bar(start) - 1; and the same two averages of V_drum, the speed in the frame
    turning with the drum [m/s], over the runs that recorded it (V_drum_runs; None if none)."""
    rec = ens.records["onset"]
    t = rec.t - rec.t[0]

    def start_and_end(mean):  # its averages over the first RECORD_START_S and the last 5 s
        return float(np.nanmean(mean[t < RECORD_START_S])), float(np.nanmean(mean[t > t[-1] - 5.0]))

    v_start, v_end = start_and_end(rec.V_mean)
    rigid = rigid_rotation_speed(ens.snapshots.get("settled"), omega)
    out = {"rigid_m_per_s": rigid, "V_start_m_per_s": v_start, "V_end_m_per_s": v_end,
           "rigid_share": None if rigid is None else rigid / v_start,
           "rise": v_end / v_start - 1.0, "V_drum_runs": 0, "V_drum_start_m_per_s": None,
           "V_drum_end_m_per_s": None}
    drum = rec.extra.get("V_drum")
    if drum is not None and np.max(drum["count"], initial=0) > 0:
        d_start, d_end = start_and_end(np.where(drum["count"] > 0, drum["mean"], np.nan))
        out.update(V_drum_runs=int(np.max(drum["count"])), V_drum_start_m_per_s=d_start,
                   V_drum_end_m_per_s=d_end)
    return out


def _value_row(spec: Spec, label: str, value, path: Path, files: list[Path], out_dir: Path,
               seed) -> tuple[dict, dict]:
    from .compare import EXPECTED_SLOPE, _curves, lag_verdict
    from .report import analyze_ensemble, read_ensemble
    from .study import block_spearman, root_in_window
    from .units import circumradius

    cfg, w = spec.configs[label], spec.windows_of(label)
    with tempfile.TemporaryDirectory() as tmp:
        summ = analyze_ensemble(path, tmp, window_s=spec.rule.window_s,
                                narrow_window_s=spec.rule.narrow_window_s, onset_fit=w["onset_fit"],
                                decay_fit=w["decay_fit"], onset_V_fit=w["onset_V_fit"],
                                n_boot=spec.n_boot, seed=spec.bootstrap_seed)
        keep = out_dir / "values" / f"{spec.field_name}-{label}"
        keep.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(tmp) / "summary.md", keep / "summary.md")
        kept = json.loads((Path(tmp) / "summary.json").read_text())
        kept["figures"] = {}  # drawn in the temporary folder, not kept: the sweep draws its own
        (keep / "summary.json").write_text(json.dumps(kept, indent=2) + "\n")
    ens = read_ensemble(path)
    omega = 2.0 * math.pi / cfg.model.period
    row = {"label": label, "value": value, "runs": int(ens.runs_done.size),
           "failed": _failed_runs(files), "files": [str(f) for f in files],
           "reused": label in spec.reuse,
           "period_s": cfg.model.period, "omega_rad_per_s": omega,
           "froude": omega ** 2 * circumradius(cfg.model) / cfg.model.g,
           "solid_body_speed_m_per_s": omega * circumradius(cfg.model) * math.sqrt(cfg.model.n_mobile),
           "windows_s": {k: list(v) for k, v in w.items()},
           "records_s": {"onset": cfg.protocol.onset_duration, "decay_rotating": cfg.protocol.decay_rotating,
                         "decay_total": cfg.protocol.decay_total},
           "equilibration_deg": cfg.protocol.equilibration_angle,
           "speed_scale": speed_scale(ens, omega),
           "summary": str(keep / "summary.json"), **run_cost(files)}
    seeds = seed.spawn(3)
    row["drum_frame"], drum_curve = drum_frame_row(ens.records["onset"], omega, spec, seeds[2])
    curves = {"drum_frame": drum_curve}
    for i, name in enumerate(("onset", "decay")):
        br = summ[name]
        rec = ens.records[name]
        start = br["avalanche_onset"] if name == "onset" else br["decay_start"]
        t_from = start["t_s"] if start and start["t_s"] is not None else float(rec.t[0])
        sc, lag = br["sign_change"], br["lag"]
        window = w["onset_fit"] if name == "onset" else w["decay_fit"]
        in_window = root_in_window(sc["t_s"], sc["err_s"], window)
        lag_v = {"value": lag["value_s"], "err": lag["err_s"]}
        c = _curves(rec, spec.rule.window_s)
        row[name] = {
            "start": {"value": start["t_s"], "err": start["err_s"]} if start else None,
            "sign_change": {"value": sc["t_s"], "err": sc["err_s"]},
            "slope_per_s2": sc.get("slope_per_s2"), "root_in_fit_window": in_window,
            "lag": lag_v,
            "lag_verdict": (lag_verdict(lag_v, sc.get("slope_per_s2"), EXPECTED_SLOPE[name])
                            if in_window or sc["t_s"] is None else "no sign change in the fit window"),
            "spearman": block_spearman(rec, t_from, spec.n_boot, seeds[i], spec.rule.window_s),
            "robust_upcrossing_s": (first_robust_upcrossing(c["t"], c["lambda_bar"], t_from)
                                    if name == "onset" else None)}
        branch = c["t"] >= t_from
        curves[name] = {"t": c["t"], "lambda_bar": c["lambda_bar"], "V_bar": c["V_bar"],
                        "branch": branch}
    return row, curves


def drum_frame_row(rec, omega: float, spec: Spec, seed) -> tuple[dict | None, dict | None]:
    """The drum-frame onset estimates of a value's onset record `rec` (an ensemble Record) at
    every level of :data:`granchaos.avalanche_onset.SENSITIVITY_LEVELS` ({"levels": {R*: estimates},
    "level": R*}), and its curve for the figure ({"t" [s], "ratio" [1], "lambda_bar" [1/s]});
    (None, None) when no run recorded V_drum."""
    from .avalanche_onset import (RATIO_LEVEL, SENSITIVITY_LEVELS, drum_frame_onset,
                                  flowing_state, smooth, smoothing_samples)

    v_drum = rec.blocks["V_drum"]  # NaN rows for runs (and files) from before V_drum
    if not np.isfinite(v_drum).all(axis=1).any():
        return None, None
    rows = np.isfinite(v_drum).all(axis=1)
    args = (rec.block_t, v_drum, rec.block_V, rec.block_lambda, omega)
    levels = {f"{lev:g}": drum_frame_onset(*args, level=lev, window_s=spec.rule.window_s,
                                           n_boot=spec.n_boot, seed=child)
              for lev, child in zip(SENSITIVITY_LEVELS, seed.spawn(len(SENSITIVITY_LEVELS)))}
    curve = {"t": rec.block_t, "ratio": v_drum[rows].mean(axis=0) / rec.block_V[rows].mean(axis=0),
             "V_drum": v_drum[rows].mean(axis=0),
             "lambda_bar": smooth(rec.block_lambda[rows].mean(axis=0),
                                  smoothing_samples(spec.rule.window_s, rec.block_t)),
             "blocks": {"omega": omega, "t": rec.block_t, "V": rec.block_V[rows],
                        "V_drum": v_drum[rows], "lambda": rec.block_lambda[rows]}}
    flowing = flowing_state(rec.block_t, v_drum[rows], rec.block_V[rows], rec.block_lambda[rows])
    return {"level": f"{RATIO_LEVEL:g}", "levels": levels, "flowing": flowing}, curve


def speed_collapse(rows: list[dict], curves: dict, spec: Spec) -> dict | None:
    """Does lambda-bar against V, and against V_drum, collapse over the values of a period sweep
    (:func:`granchaos.collapse.collapse`, on the same runs: those with V_drum)?  {"V", "V_drum"},
    or None for another sweep or fewer than 2 values with V_drum."""
    from .collapse import collapse

    drum = [r for r in rows if r.get("drum_frame")]
    if spec.parameter != "model.period" or len(drum) < 2:
        return None
    blocks = [(r["label"], curves[r["label"]]["drum_frame"]["blocks"]) for r in drum]
    seeds = np.random.SeedSequence(spec.bootstrap_seed).spawn(2)
    return {speed: collapse([(label, b["omega"], b["t"], b[speed], b["lambda"]) for label, b in blocks],
                            n_boot=spec.n_boot, seed=child)
            for speed, child in zip(("V", "V_drum"), seeds)}


def drum_frame_trend(rows: list[dict], angle: bool = False) -> dict:
    """The trend of the drum-frame lag t_l - t_a at R* against omega (:func:`lag_trend`), in
    seconds, or as a drum angle [deg] (angle=True), over the values whose lag has a bootstrap
    error."""
    use = []
    for r in rows:
        d = r.get("drum_frame")
        lag = None if d is None else d["levels"][d["level"]]["lag"]
        if lag is not None and lag["value"] is not None and lag["err"]:
            lag = {"value": lag["deg"], "err": lag["err_deg"]} if angle else lag
            use.append({"label": r["label"], "omega_rad_per_s": r["omega_rad_per_s"],
                        "drum": {"root_in_fit_window": True, "lag": lag}})
    return lag_trend(use, "drum")


def _weighted_slope(x, y, err) -> dict:
    """Weighted least-squares line y = a + b x with 1-sigma errors err: slope b and its error."""
    x, y, err = (np.asarray(v, float) for v in (x, y, err))
    if x.size < 2 or np.ptp(x) == 0:
        return {"slope": None, "err": None, "n": int(x.size), "reason": "fewer than 2 resolved values"}
    w = 1.0 / err ** 2
    A_ = np.vstack([np.ones_like(x), x]).T
    cov = np.linalg.inv(A_.T @ (A_ * w[:, None]))
    coef = cov @ (A_.T @ (w * y))
    return {"slope": float(coef[1]), "err": float(math.sqrt(cov[1, 1])), "n": int(x.size), "reason": None}


def lag_trend(rows: list[dict], branch: str = "onset", sigmas: float | None = None,
              against: str = "omega", name: str = "speed") -> dict:
    """Does the lag of `branch` fall as the swept quantity rises?  Weighted line of the lag [s]
    against the rotation speed omega [rad/s] (against = "omega", a period sweep) or against the
    swept value itself (against = "value", in its own unit) over the values (at least 2) whose
    lag is resolved (root in its fit window, finite error); the slope's error is propagated from
    the lags' errors; verdict 'lag decreases with NAME' / 'lag increases with NAME' at
    |slope| >= sigmas errors (default study.LAG_SIGMAS), else 'not resolved at this N'."""
    from .study import LAG_SIGMAS

    sigmas = LAG_SIGMAS if sigmas is None else sigmas
    use = [r for r in rows if r[branch]["root_in_fit_window"] and r[branch]["lag"]["value"] is not None
           and r[branch]["lag"]["err"] is not None and r[branch]["lag"]["err"] > 0]
    x = [r["omega_rad_per_s"] if against == "omega" else float(r["value"]) for r in use]
    fit = _weighted_slope(x, [r[branch]["lag"]["value"] for r in use],
                          [r[branch]["lag"]["err"] for r in use])
    fit["values"] = [r["label"] for r in use]
    fit["against"] = against
    if fit["slope"] is None:
        fit["verdict"] = "not resolved at this N"
    elif fit["slope"] <= -sigmas * fit["err"]:
        fit["verdict"] = f"lag decreases with {name}"
    elif fit["slope"] >= sigmas * fit["err"]:
        fit["verdict"] = f"lag increases with {name}"
    else:
        fit["verdict"] = "not resolved at this N"
    return fit


def _trend_of(rows: list[dict], spec) -> dict:
    """The onset and decay lag trends of a sweep: against omega for model.period, else against
    the swept value."""
    if spec.parameter == "model.period":
        return {**{b: lag_trend(rows, b) for b in ("onset", "decay")},
                "drum_frame": drum_frame_trend(rows),
                "drum_frame_angle": drum_frame_trend(rows, angle=True)}
    return {b: lag_trend(rows, b, against="value", name=spec.field_name) for b in ("onset", "decay")}


def lag_differences(rows: list[dict]) -> list[dict]:
    """Each value's onset and decay lags [s] minus the first value's, errors in quadrature
    (independent ensembles) and z; None where either lag is not resolved (root outside its
    window or no error)."""
    from .compare import _difference

    out = []
    base = rows[0] if rows else None
    for r in rows[1:]:
        d = {"label": r["label"]}
        for branch in ("onset", "decay"):
            ok = all(x[branch]["root_in_fit_window"] and x[branch]["lag"]["err"] is not None
                     for x in (r, base))
            d[branch] = (_difference(r[branch]["lag"], base[branch]["lag"]) if ok
                         else {"value": None, "err": None, "z": None})
        out.append(d)
    return out


def sweep_report(spec: Spec, out_dir, *, markdown=None, command: str = "") -> dict:
    """Analyse every value with runs (merging its chunk files) at its windows and write
    out_dir/sweep.json, out_dir/summary.md (the table), the figures out_dir/estimates.png (every
    estimate against the parameter) and out_dir/fig5.png (lambda-bar against V-bar, all values),
    out_dir/curves.png, each value's summary in out_dir/values/, and the markdown document
    (default OUT.md).  Returns the report dict.  SweepError if no value has runs yet."""
    from . import __version__
    from . import plots as P
    from .report import _jsonable

    out_dir = Path(out_dir)
    md_path = Path(markdown) if markdown else out_dir.parent / (out_dir.name + ".md")
    status = {s["label"]: s for s in sweep_status(spec)}
    if not any(s["runs_done"] for s in status.values()):
        raise SweepError(f"no runs yet in any value of {spec.path}; run `granchaos sweep run` first")
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, curves = [], {}
    seeds = dict(zip(spec.labels, np.random.SeedSequence(spec.bootstrap_seed).spawn(len(spec.labels))))
    with tempfile.TemporaryDirectory() as tmp:
        for label, value in zip(spec.labels, spec.values):
            path, files = value_ensemble(spec, label, Path(tmp))
            if path is None:
                continue
            row, curves[label] = _value_row(spec, label, value, path, files, out_dir, seeds[label])
            rows.append(row)
    figures = {"estimates": P.plot_sweep_estimates(rows, spec.parameter, _unit(spec.parameter)),
               "fig5": P.plot_sweep_fig5([(r["label"], r["runs"], curves[r["label"]],
                                           r["solid_body_speed_m_per_s"]) for r in rows], spec.parameter),
               "curves": P.plot_model_comparison(
                   [(f"{spec.field_name} = {r['label']}", r["runs"], curves[r["label"]]) for r in rows])}
    drum = [r for r in rows if r.get("drum_frame")]
    if drum:
        figures["drum_frame"] = P.plot_drum_frame_ratio(
            [(r["label"], r["drum_frame"]["levels"][r["drum_frame"]["level"]]["runs"], r["omega_rad_per_s"],
              curves[r["label"]]["drum_frame"]["t"], curves[r["label"]]["drum_frame"]["ratio"],
              curves[r["label"]]["drum_frame"]["lambda_bar"], curves[r["label"]]["drum_frame"]["V_drum"],
              r["drum_frame"]["levels"][r["drum_frame"]["level"]]["onset"]["value"],
              r["drum_frame"]["levels"][r["drum_frame"]["level"]]["sign_change"]["value"]) for r in drum],
            float(drum[0]["drum_frame"]["level"]))
    paths = {}
    for name, fig in figures.items():
        paths[name] = str(out_dir / f"{name}.png")
        fig.savefig(paths[name], dpi=90)  # < 200 kB each
    report = {"format": SWEEP_FORMAT, "name": spec.name, "title": spec.title,
              "description": spec.description, "spec": str(spec.path), "command": command,
              "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
              "package_version": __version__, "parameter": spec.parameter,
              "unit": _unit(spec.parameter), "seed": spec.seed, "bin_s": spec.bin_s,
              "runs_per_value_requested": spec.runs, "chunk": spec.chunk,
              "rule": dataclasses.asdict(spec.rule),
              "status": [{k: s[k] for k in ("label", "runs_done", "runs", "reused")}
                         for s in status.values()],
              "values": rows, "trend": _trend_of(rows, spec),
              "differences": lag_differences(rows),
              "collapse": speed_collapse(rows, curves, spec),
              "figures": paths, "markdown": str(md_path)}
    report = _jsonable(report)
    (out_dir / "sweep.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    (out_dir / "summary.md").write_text("\n".join(summary_table(report)) + "\n")
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(sweep_markdown(report, md_path))
    return report


def _unit(parameter: str) -> str:
    from .config import FIELD_UNITS

    section, key = parameter.split(".", 1)
    return FIELD_UNITS[section][key]


def summary_table(r: dict) -> list[str]:
    """The summary as markdown table lines; every number from the report dict `r`."""
    unit = f" [{r['unit']}]" if r["unit"] not in ("", "1") else ""
    lines = [f"| {r['parameter']}{unit} | N | runs/core-h | onset λ fit [s] | V fit [s] | "
             "avalanche onset [s] | t*_onset [s] | onset lag [s] | robust λ̄ up-crossing [s] (− onset) | "
             "decay fit [s] | t*_decay [s] | decay lag [s] | ρ onset | ρ decay |",
             "|---:|---:|---:|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|"]
    for v in r["values"]:
        on, off, w = v["onset"], v["decay"], v["windows_s"]
        rate = "—" if v["runs_per_core_hour"] is None else f"{v['runs_per_core_hour']:.0f}"
        up = "—" if on["robust_upcrossing_s"] is None else f"{on['robust_upcrossing_s']:.4g}"
        if up != "—" and on["start"] and on["start"]["value"] is not None:
            up += f" ({on['robust_upcrossing_s'] - on['start']['value']:.4g})"
        lines.append(
            f"| {v['label']}{' (reused)' if v['reused'] else ''} | {v['runs']} | {rate} | "
            f"{w['onset_fit'][0]:.4g}–{w['onset_fit'][1]:.4g} | {w['onset_V_fit'][0]:.4g}–{w['onset_V_fit'][1]:.4g} | "
            f"{estimate_cell(on['start'])} | {root_cell(on)} | {estimate_cell(on['lag'])} | {up} | "
            f"{w['decay_fit'][0]:.4g}–{w['decay_fit'][1]:.4g} | {root_cell(off)} | {estimate_cell(off['lag'])} | "
            f"{spearman_cell(on['spearman'])} | {spearman_cell(off['spearman'])} |")
    return lines


def _trend_line(t: dict, what: str, runs: dict, parameter: str = "", unit: str = "") -> str:
    used = ", ".join(f"{v}: N = {runs[v]}" for v in t["values"]) or "none"
    if t["slope"] is None:
        return f"- {what}: **{t['verdict']}** ({t['reason']}; resolved values: {used})."
    if t.get("against", "omega") == "omega":
        slope = f"d(lag)/dω = {value_err(t['slope'], t['err'], 3)} s²/rad"
    else:
        per = f"s/({unit})" if unit not in ("", "1") else "s"
        slope = f"d(lag)/d({parameter}) = {value_err(t['slope'], t['err'], 3)} {per}"
    return f"- {what}: {slope} over {t['n']} values ({used}) — **{t['verdict']}**."


def _verdict_lines(r: dict, runs: dict) -> list[str]:
    """The sweep's verdicts: the paper's statement for a period sweep, else the lags' trends
    against the swept parameter."""
    if r["parameter"] == "model.period":
        out = [_trend_line(r["trend"]["onset"], "\"Higher rotation speeds decrease the onset lag\" "
                           "(onset from the paper's V parabola)", runs)]
        drum, angle = r["trend"].get("drum_frame"), r["trend"].get("drum_frame_angle")
        if drum is not None and _drum_runs(r):
            out.append(_trend_line(drum, "The same with the drum-frame onset (lag in s; N = runs with V_drum)",
                                   _drum_runs(r)))
        if angle is not None and angle["slope"] is not None:
            out.append(f"- The same with the drum-frame onset, lag as a drum angle: d(lag)/dω = "
                       f"{value_err(angle['slope'], angle['err'], 3)} deg·s/rad over {angle['n']} values "
                       f"— **{angle['verdict'].replace('lag', 'angle lag')}**.")
        return out + [_trend_line(r["trend"]["decay"], "Decay lag against rotation speed", runs)]
    p, u = r["parameter"], r["unit"]
    return [_trend_line(r["trend"]["onset"], f"Onset lag against {p}", runs, p, u),
            _trend_line(r["trend"]["decay"], f"Decay lag against {p}", runs, p, u)]


def _angle_cell(e: dict | None) -> str:
    """An estimate [s] with its angle [deg]: 'v ± e s (a ± b°)', '—' when not found."""
    if e is None or e["value"] is None:
        return "—"
    deg = f"{e['deg']:.3g}°" if e["err_deg"] is None else f"{value_err(e['deg'], e['err_deg'], 2)}°"
    return f"{estimate_cell(e)} ({deg})"


def drum_frame_lines(r: dict, rel) -> list[str]:
    """The page's section on the drum-frame onset (granchaos.avalanche_onset); [] when no value
    recorded V_drum."""
    from .avalanche_onset import HOLD_DEG, RATIO_LEVEL, SENSITIVITY_LEVELS

    rows = [v for v in r["values"] if v.get("drum_frame")]
    if not rows:
        return []
    main = f"{RATIO_LEVEL:g}"
    others = [f"{x:g}" for x in SENSITIVITY_LEVELS if f"{x:g}" != main]
    L = ["## The avalanche onset in the drum's frame", "",
         "R(t) = ⟨V_drum⟩ / ⟨V⟩ (means over the runs that recorded V_drum, of their 0.1 s block "
         "averages) rises at every speed from about 0.1, the pile carried round with the drum, to "
         "a plateau, the flowing state (last column). Avalanche onset t_a: the first up-crossing of "
         f"R* = {main} that holds for {HOLD_DEG:g}° of rotation; sign change t_l: the first "
         f"up-crossing of λ̄ = 0 (Eq. (2) window {r['rule']['window_s']:g} s) that holds as long; "
         "lag t_l − t_a, in seconds and as a drum angle. No fit window; errors: bootstrap over "
         "runs (the same replicates for t_a and t_l). The onset at "
         f"R* = {' and '.join(others)} shows how much of the lag is the choice of level "
         "(granchaos.avalanche_onset).", "",
         f"| {r['parameter']} | runs with V_drum | t_a at R* = {main} | t_l | lag t_l − t_a | "
         + " | ".join(f"t_a at R* = {x}" for x in others) + " | lag at R* = " + " / ".join(others)
         + " | flowing: R, λ̄ [1/s] |", "|---:|---:|---:|---:|---:|" + "---:|" * (len(others) + 2)]
    for v in rows:
        lv = v["drum_frame"]["levels"]
        m = lv[main]
        L.append(f"| {v['label']} | {m['runs']} | {_angle_cell(m['onset'])} | {_angle_cell(m['sign_change'])} | "
                 f"{_angle_cell(m['lag'])} | " + " | ".join(_angle_cell(lv[x]["onset"]) for x in others)
                 + " | " + " / ".join(_angle_cell(lv[x]["lag"]) for x in others) + " | "
                 + (", ".join(estimate_cell(fl[k], 3) for k in ("ratio", "lambda"))
                    if (fl := v["drum_frame"].get("flowing")) else "—") + " |")
    L += ["", "Flowing: the state the onset leads to, over the last 5 s of the record (per run "
          "mean V_drum / mean V, and mean λ; mean ± standard error over runs; "
          "granchaos.avalanche_onset.flowing_state).", "",
          "Its verdicts on the paper's statement are under Verdicts below."]
    L += _collapse_lines(r.get("collapse"))
    if "drum_frame" in r["figures"]:
        L += ["", f"![R and λ̄ against the drum angle, λ̄ against V̄_drum]({rel(r['figures']['drum_frame'])})"]
    return L + [""]


def _drum_runs(r: dict) -> dict:
    """{label: runs with V_drum} of the values with a drum-frame estimate."""
    return {v["label"]: v["drum_frame"]["levels"][v["drum_frame"]["level"]]["runs"]
            for v in r["values"] if v.get("drum_frame")}


def _collapse_lines(c: dict | None) -> list[str]:
    """Does λ̄(V) collapse over the speeds (granchaos.collapse)?  [] without the test."""
    if not c or c["V"] is None or c["V_drum"] is None:
        return []
    def offsets(x):
        errs = x["offset_errs"] or [None] * len(x["offsets"])
        return ", ".join(f"{lab}: {value_err(o, e, 2)}" for lab, o, e in zip(x["labels"], x["offsets"], errs))

    def verdict(x):
        return {True: "collapses within errors", False: "does not collapse within errors",
                None: "not bootstrapped"}[x["collapses"]]
    v, d = c["V"], c["V_drum"]
    return ["", "**Does λ̄ against the speed collapse onto one curve?** One shape λ̄ = a_s + b u + c u² "
            "(u = log₁₀ of the speed) fitted to every speed at once with an intercept a_s per speed, on "
            "the runs with V_drum, samples after 1° of rotation (granchaos.collapse); the curves "
            "collapse when the offsets a_s − ā vanish within their bootstrap errors (3σ).", "",
            f"- against the paper's V̄: spread of the offsets {value_err(v['spread'], v['spread_err'], 2)} s⁻¹ "
            f"(offsets {offsets(v)}) — **{verdict(v)}**;",
            f"- against V̄_drum: spread {value_err(d['spread'], d['spread_err'], 2)} s⁻¹ "
            f"(offsets {offsets(d)}) — **{verdict(d)}**;",
            f"- the range of λ̄ the curves cover: {v['lambda_range']:.3g} s⁻¹."]


def _failed_lines(r: dict) -> list[str]:
    """One line per value with failed runs: their indices and reasons (kept out of N)."""
    out = []
    for v in r["values"]:
        for index, why in sorted((v.get("failed") or {}).items(), key=lambda x: int(x[0])):
            out.append(f"- {r['parameter']} = {v['label']}: run {index} failed ({why}); not in N.")
    return ["", "**Failed runs:**", "", *out] if out else []


def sweep_markdown(r: dict, md_path: Path) -> str:
    """The sweep's document; every number from the report dict `r`."""
    def rel(p):
        try:
            return Path(p).resolve().relative_to(md_path.parent.resolve())
        except ValueError:
            return Path(p)

    rule = r["rule"]
    runs = {v["label"]: v["runs"] for v in r["values"]}
    ns = ", ".join(f"{v['label']}: N = {v['runs']}" for v in r["values"])
    missing = [s["label"] for s in r["status"] if not s["runs_done"]]
    L = [f"# {r['title'] or 'Sweep `' + r['name'] + '`'}: the paper's estimates against {r['parameter']}", "",
         *([r["description"].strip(), ""] if r["description"] else []),
         f"Generated by `{r['command'] or 'granchaos sweep report'}` from `{r['spec']}` (granchaos "
         f"{r['package_version']}, {r['created']}); every number below is in "
         f"`{rel(Path(r['figures']['fig5']).parent / 'sweep.json')}`. Pair ensembles of ensemble seed "
         f"{r['seed']}, binned at {r['bin_s']:g} s; {r['runs_per_value_requested']} runs requested per value.",
         "", f"**Runs per value now:** {ns}" + (f"; no runs yet: {', '.join(missing)}" if missing else "") + ".",
         *_failed_lines(r),
         "", "## Window rule", "",
         f"With s = T / {rule['reference_period_s']:g} s: onset λ fit "
         f"({rule['onset_fit'][0]:g}–{rule['onset_fit'][1]:g} s) × s and V parabola "
         f"({rule['onset_V_fit'][0]:g}–{rule['onset_V_fit'][1]:g} s) × s (fixed drum angles); decay λ fit "
         f"{rule['decay_fit'][0]:g}–{rule['decay_fit'][1]:g} s measured from the drum stop at "
         f"T = {rule['reference_period_s']:g} s, i.e. the same seconds after the stop at every T; records "
         "in fixed seconds (stretched with the angle only above the reference period); equilibration a "
         f"fixed angle; Eq. (2) window {rule['window_s']:g} s. See docs/sweep.md.", "",
         "## Estimates", ""]
    L += summary_table(r)
    L += ["", "† the fitted line's root lies outside its fit window (more than 2 of its errors): an "
          "extrapolation, not a sign change of λ̄ in the window. Errors: bootstrap over runs where "
          "N ≥ 3, else fit covariance. Robust up-crossing: first time after the avalanche onset at "
          f"which λ̄ turns ≥ 0 and stays so for {HOLD_POSITIVE_S:g} s (needs no window; in brackets "
          "its lag behind the avalanche onset), a check that the rule's window did not place the "
          "sign change.", "",
          ]
    if r["differences"]:
        first = r["values"][0]["label"]
        L += [f"Lags minus those at {r['parameter']} = {first} (errors in quadrature; — where a lag is "
              "not resolved):", "", "| " + r["parameter"] + " | Δ onset lag [s] | Δ decay lag [s] |",
              "|---:|---:|---:|"]
        for d in r["differences"]:
            L.append(f"| {d['label']} | {difference_cell(d['onset'])} | {difference_cell(d['decay'])} |")
        L.append("")
    L += [f"## What V measures at each {'speed' if r['parameter'] == 'model.period' else 'value'}", "",
          f"| {r['parameter']} | V_rigid [m/s] | V̄, first {RECORD_START_S:g} s [m/s] | V_rigid / V̄ | "
          "V̄, last 5 s [m/s] | rise of V̄ | runs with V_drum | V̄_drum, first "
          f"{RECORD_START_S:g} s [m/s] | V̄_drum, last 5 s [m/s] |",
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v in r["values"]:
        sc = v["speed_scale"]
        share = "—" if sc["rigid_share"] is None else f"{sc['rigid_share']:.2f}"
        rigid = "—" if sc["rigid_m_per_s"] is None else f"{sc['rigid_m_per_s']:.4f}"
        drum = [("—" if sc.get(k) is None else f"{sc[k]:.4f}")
                for k in ("V_drum_start_m_per_s", "V_drum_end_m_per_s")]
        L.append(f"| {v['label']} | {rigid} | {sc['V_start_m_per_s']:.4f} | {share} | "
                 f"{sc['V_end_m_per_s']:.4f} | {100 * sc['rise']:+.0f} % | "
                 f"{sc.get('V_drum_runs', 0)} | {drum[0]} | {drum[1]} |")
    L += ["", "V_rigid = |ω| √(Σ_i |r_i − c|²), the paper's global speed V of the settled pile (one "
          "run's snapshot) if it turned rigidly with the drum. Where V_rigid / V̄ is close to 1 the "
          "paper's V (lab frame) is the drum's rotation plus a small avalanche part: its rise at the "
          "onset shrinks relative to V, so the V-parabola estimate of the avalanche onset (and every "
          "lag measured from it) weakens with speed. V_drum = √(Σ_i |v_i − ω ẑ × (r_i − c)|²), the "
          "speed in the frame turning with the drum, is what flows; it is recorded by runs made "
          "since it exists (the column says how many)" + ("; the next section dates the avalanche by it."
          if any(v.get("drum_frame") for v in r["values"]) else "."), ""]
    L += drum_frame_lines(r, rel)
    L += ["## Verdicts", "",
          *_verdict_lines(r, runs), "",
          "## Figures", "",
          f"![estimates against {r['parameter']}]({rel(r['figures']['estimates'])})", "",
          f"![Fig. 5: λ̄ against V̄ at every value]({rel(r['figures']['fig5'])})", "",
          "Fig. 5 at every value (top: V̄ in m/s; bottom: V̄ / (ω R √N), the global speed of N disks "
          "at the wall speed ωR, so that curves of different rotation speeds can be laid on each other).", "",
          f"![λ̄(t), V̄(t) at every value]({rel(r['figures']['curves'])})", ""]
    return "\n".join(L)
