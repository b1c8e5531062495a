"""Parameter sweeps: one binned pair ensemble per value of one config field, analysed the same way.

A sweep is a TOML spec (docs/sweep.md)::

    [sweep]
    name = "rotation-speed"
    parameter = "model.period"          # a config field path, section.key
    values = [900, 450, 225, 112.5, 56.25]
    runs = 100                          # pair runs per value
    chunk = 20                          # runs per ensemble file (a chunk)
    seed = 0                            # ensemble seed: run i of every value is child i of it
    bin = 0.01                          # s, bin width of the stored statistics
    out = "../../data/sweeps/rotation-speed"   # folder of the chunk files (relative to the spec)
    config = "base.toml"                # optional base config (else the [model] ... tables below)

    [sweep.reuse]                       # optional: an existing ensemble file stands for a value
    "900" = "../../src/granchaos/data/reference/pair-seed0.h5"

    [sweep.analysis]                    # optional: the paper's windows at the reference period
    reference_period = 900.0            # s

Each value v gives the config ``base`` with the field set to v and then the record rule of
:class:`WindowRule` applied; its runs are computed as chunk files
``OUT/<field>-<v>-seed<S>-runs<first>-<last>.h5`` by the ensemble engine
(:func:`granchaos.ensemble.run_ensemble`: Dask local cluster, scheduler address or Slurm), chunk 0
of every value, then chunk 1 of every value, ... so that every value grows evenly; a finished chunk
is skipped and an unfinished one resumed.  The report (:mod:`granchaos.sweep_report`) merges each
value's chunk files, analyses them with :func:`granchaos.report.analyze_ensemble` at that value's
windows, and writes one summary table (markdown + JSON) and figures of every estimate of the
paper against the parameter.

A spec that cannot be run (unknown field, a value the config rejects, duplicate values, two specs
or existing files that would make the same file with another ensemble) raises :class:`SweepError`
with one line before anything is written.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .config import Config, read_toml
from .ensemble_file import read_identity
from .errors import ConfigError, GranchaosError
from .sweep_windows import PAPER_PERIOD_S, WindowRule  # noqa: F401  (re-exported)

SWEEP_FORMAT = "granchaos-sweep/1"
"""Value of `format` in the report's sweep.json."""

KIND = "pair"
"""The default ``sweep.kind``: pair ensembles analysed by the window rule.  Another registered
protocol (e.g. ``"shear"``, :mod:`granchaos.cell_study`) is chunked and folded alike, with its
own analysis and no window rule."""

SPEC_KEYS = {"name", "title", "description", "parameter", "values", "runs", "chunk", "seed", "bin",
             "out", "config", "reuse", "analysis", "kind", "report"}
ANALYSIS_KEYS = {"reference_period", "onset_fit", "onset_V_fit", "decay_fit", "window",
                 "narrow_window", "bootstrap", "bootstrap_seed"}

HOLD_POSITIVE_S = 1.0
"""A robust up-crossing of lambda-bar is one after which lambda-bar stays >= 0 for this long [s]
(a cross-check of the fitted sign change that needs no window)."""


class SweepError(GranchaosError):
    """A spec that cannot be run or reported (one line naming the key)."""


# ------------------------------------------------------------------------------ spec

@dataclass(frozen=True)
class Chunk:
    """One ensemble file of a sweep: runs first .. first+runs-1 of one value."""

    label: str
    value: Any
    first: int
    runs: int
    path: Path


@dataclass
class Spec:
    """A parsed, validated sweep spec (see the module docstring); paths resolved."""

    path: Path
    name: str
    parameter: str
    values: list
    labels: list[str]
    runs: int
    chunk: int
    seed: int
    bin_s: float
    out: Path
    base: Config
    rule: WindowRule
    reuse: dict[str, Path] = field(default_factory=dict)
    n_boot: int = 1000
    bootstrap_seed: int = 0
    configs: dict[str, Config] = field(default_factory=dict)
    title: str = ""
    description: str = ""
    kind: str = KIND
    report: dict = field(default_factory=dict)  # sweep.report: a non-pair kind's report options

    @property
    def field_name(self) -> str:
        return self.parameter.split(".", 1)[1]

    def config_of(self, label: str) -> Config:
        return self.configs[label]

    def windows_of(self, label: str) -> dict[str, tuple[float, float]]:
        return self.rule.windows(self.base, self.configs[label].model.period)

    def label_of(self, value) -> str:
        """The label of a value given on the command line (``--value 112.5``); SweepError
        unless it is one of sweep.values."""
        label = value_label(_parse_value(str(value)))
        if label not in self.labels:
            raise SweepError(f"--value {value} is not one of sweep.values ({', '.join(self.labels)})")
        return label

    def folded_path(self, label: str) -> Path:
        """The value's folded file ``OUT/<field>-<v>-seed<S>.h5``: runs 0 .. M-1, its finished
        chunks merged into one file by :func:`fold_sweep` (the data policy: one copy of each
        datum)."""
        return self.out / f"{self.field_name}-{label}-seed{self.seed}.h5"

    def folded_runs(self, label: str) -> int:
        """M, the number of runs (0 .. M-1, each done or failed) in the value's folded file; 0
        when it has none.  SweepError when the file is not such a prefix of the value's runs."""
        path = self.folded_path(label)
        if not path.is_file():
            return 0
        from .ensemble_file import describe_file

        d = describe_file(path)
        ident = read_identity(path)
        if not d["complete"] or ident["first_run"] != 0:
            raise SweepError(f"{path} is not a folded file of runs 0 .. M-1 (first run "
                             f"{ident['first_run']}, {d['runs_done']} of {d['runs_requested']} done): "
                             "move it away")
        return int(d["runs_requested"])

    def chunks(self, labels=None) -> list[Chunk]:
        """The chunk files to compute, in order of their first run (chunk 0 of every value, chunk
        1, ...: every value grows evenly); a value's chunks start after its folded runs, and a
        reused value has none."""
        labels = [x for x in self.labels if (labels is None or x in labels) and x not in self.reuse]
        out = []
        for label in labels:
            value = self.values[self.labels.index(label)]
            for first in range(self.folded_runs(label), self.runs, self.chunk):
                n = min(self.chunk, self.runs - first)
                name = (f"{self.field_name}-{label}-seed{self.seed}-"
                        f"runs{first:05d}-{first + n - 1:05d}.h5")
                out.append(Chunk(label, value, first, n, self.out / name))
        return sorted(out, key=lambda c: c.first)  # stable: values in spec order at each first

    def files_of(self, label: str) -> list[Path]:
        """The ensemble files that hold the value's runs now: the reused file, or the folded file
        and the chunk files that exist."""
        if label in self.reuse:
            return [self.reuse[label]]
        folded = [self.folded_path(label)] if self.folded_path(label).is_file() else []
        return folded + [c.path for c in self.chunks([label]) if c.path.is_file()]


def value_label(value) -> str:
    """The value as it appears in file names and tables: 900, 112.5, 0.44, spring, true."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        v = float(value)
        return str(int(v)) if v.is_integer() and abs(v) < 1e15 else format(v, ".12g")
    return str(value)


def _need(table: dict, key: str, kind, what: str):
    if key not in table:
        raise SweepError(f"sweep.{key} is missing ({what})")
    value = table[key]
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise SweepError(f"sweep.{key} = {value!r} must be an integer ({what})")
    if kind is float and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise SweepError(f"sweep.{key} = {value!r} must be a number ({what})")
    if kind is str and not isinstance(value, str):
        raise SweepError(f"sweep.{key} = {value!r} must be a string ({what})")
    return value


def _window(table: dict, key: str, default) -> tuple[float, float]:
    w = table.get(key, default)
    if (not isinstance(w, (list, tuple)) or len(w) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in w)
            or not (math.isfinite(w[0]) and math.isfinite(w[1]) and w[0] < w[1])):
        raise SweepError(f"sweep.analysis.{key} = {w!r} must be [t0, t1] with t0 < t1 (s)")
    return float(w[0]), float(w[1])


def _rule(table: dict) -> tuple[WindowRule, int, int]:
    unknown = set(table) - ANALYSIS_KEYS
    if unknown:
        raise SweepError(f"unknown key sweep.analysis.{sorted(unknown)[0]}; known: "
                         f"{', '.join(sorted(ANALYSIS_KEYS))}")
    d = WindowRule()
    ref = table.get("reference_period", d.reference_period_s)
    if isinstance(ref, bool) or not isinstance(ref, (int, float)) or not (math.isfinite(ref) and ref > 0):
        raise SweepError(f"sweep.analysis.reference_period = {ref!r} s must be positive")
    widths = {}
    for key, default in (("window", d.window_s), ("narrow_window", d.narrow_window_s)):
        w = table.get(key, default)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not (math.isfinite(w) and w > 0):
            raise SweepError(f"sweep.analysis.{key} = {w!r} s must be positive")
        widths[key] = float(w)
    n_boot, bseed = table.get("bootstrap", 1000), table.get("bootstrap_seed", 0)
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 2:
        raise SweepError(f"sweep.analysis.bootstrap = {n_boot!r} must be an integer >= 2")
    if isinstance(bseed, bool) or not isinstance(bseed, int) or bseed < 0:
        raise SweepError(f"sweep.analysis.bootstrap_seed = {bseed!r} must be an integer >= 0")
    rule = WindowRule(float(ref), _window(table, "onset_fit", d.onset_fit),
                      _window(table, "onset_V_fit", d.onset_V_fit),
                      _window(table, "decay_fit", d.decay_fit), widths["window"],
                      widths["narrow_window"])
    return rule, n_boot, bseed


def _base_config(raw: dict, table: dict, here: Path) -> tuple[Config, dict]:
    inline = {k: v for k, v in raw.items() if k != "sweep"}
    if "config" in table:
        if inline:
            raise SweepError(f"sweep.config and the tables [{', '.join(sorted(inline))}] exclude each "
                             "other: give the base config in one place")
        path = _near(here, _need(table, "config", str, "path of the base config, relative to the spec"))
        try:
            data = read_toml(path)
        except ConfigError as exc:
            raise SweepError(f"sweep.config: {exc}") from None
    else:
        data = inline
    try:
        return Config.from_dict(data), data
    except ConfigError as exc:
        raise SweepError(f"base config: {exc}") from None


def _with_field(data: dict, parameter: str, value) -> dict:
    section, key = parameter.split(".", 1)
    out = {k: dict(v) for k, v in data.items() if isinstance(v, dict)}
    out.setdefault(section, {})[key] = value
    return out


def _check_parameter(parameter: str) -> None:
    from .config import FIELD_UNITS

    section, dot, key = parameter.partition(".")
    if not dot or section not in FIELD_UNITS:
        raise SweepError(f"sweep.parameter = {parameter!r} must be a config field section.key with "
                         f"section one of {', '.join(FIELD_UNITS)}")
    if key not in FIELD_UNITS[section]:
        raise SweepError(f"sweep.parameter = {parameter!r}: unknown field {parameter}; known: "
                         f"{', '.join(FIELD_UNITS[section])}")
    if parameter in ("protocol.onset_duration", "protocol.decay_rotating", "protocol.decay_total"):
        raise SweepError(f"sweep.parameter = {parameter!r}: the record durations are set by the "
                         "sweep's window rule (docs/sweep.md); sweep another field")


def value_config(base_data: dict, base: Config, parameter: str, value,
                 rule: WindowRule | None) -> Config:
    """The config of one value: the base config (nested dict `base_data`) with `parameter` set to
    `value`, then the record durations of the window rule at its period (none when rule is None:
    a sweep of another kind than pair); ConfigError if the config rejects it."""
    cfg = Config.from_dict(_with_field(base_data, parameter, value))
    if rule is None:
        return cfg
    records = rule.records(base, cfg.model.period)
    if records == {k: getattr(cfg.protocol, k) for k in records}:
        return cfg
    return cfg.replace(protocol=dataclasses.replace(cfg.protocol, **records))


def load_spec(path) -> Spec:
    """Read and validate a sweep spec; SweepError (one line, naming the key) for anything wrong.
    Checks every value's config; reads nothing but the spec, its base config and reused files'
    attributes, writes nothing."""
    path = Path(path)
    try:
        raw = read_toml(path)
    except ConfigError as exc:
        raise SweepError(str(exc)) from None
    table = raw.get("sweep")
    if not isinstance(table, dict):
        raise SweepError(f"{path}: no [sweep] table")
    unknown = set(table) - SPEC_KEYS
    if unknown:
        raise SweepError(f"unknown key sweep.{sorted(unknown)[0]}; known: {', '.join(sorted(SPEC_KEYS))}")
    here = path.parent
    name = _need(table, "name", str, "names the sweep")
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise SweepError(f"sweep.name = {name!r} must be letters, digits, '-', '_' or '.'")
    parameter = _need(table, "parameter", str, "a config field, e.g. model.period")
    _check_parameter(parameter)
    values = _need(table, "values", list, "the list of values")
    if not isinstance(values, list) or not values:
        raise SweepError(f"sweep.values = {values!r} must be a non-empty list")
    runs = _need(table, "runs", int, "pair runs per value")
    chunk = table.get("chunk", runs)
    seed = _need(table, "seed", int, "the ensemble seed")
    bin_s = _need(table, "bin", float, "bin width in s, e.g. 0.01")
    if runs < 1:
        raise SweepError(f"sweep.runs = {runs} must be at least 1")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise SweepError(f"sweep.chunk = {chunk!r} must be a positive integer (runs per file)")
    if seed < 0:
        raise SweepError(f"sweep.seed = {seed} must be >= 0")
    if not (math.isfinite(bin_s) and bin_s > 0):
        raise SweepError(f"sweep.bin = {bin_s!r} s must be positive")
    out = _near(here, _need(table, "out", str, "folder of the chunk files, relative to the spec"))
    base, base_data = _base_config(raw, table, here)
    rule, n_boot, bseed = _rule(table.get("analysis", {}))
    kind = _kind(table)
    labels, configs = [], {}
    for i, value in enumerate(values):
        label = value_label(value)
        if not all(c.isalnum() or c in "-_.+" for c in label):
            raise SweepError(f"sweep.values[{i}] = {value!r} cannot name a file")
        if label in configs:
            raise SweepError(f"sweep.values[{i}] = {value!r} repeats value {label} "
                             f"(sweep.values[{labels.index(label)}])")
        try:
            cfg = value_config(base_data, base, parameter, value, rule if kind == KIND else None)
        except ConfigError as exc:
            raise SweepError(f"sweep.values[{i}] = {value!r}: {' '.join(str(exc).split())}") from None
        _check_bin(kind, cfg, bin_s, f"sweep.values[{i}] = {value!r}")
        labels.append(label)
        configs[label] = cfg
    text = {key: table.get(key, "") for key in ("title", "description")}
    for key, value in text.items():
        if not isinstance(value, str):
            raise SweepError(f"sweep.{key} = {value!r} must be a string")
    spec = Spec(path, name, parameter, list(values), labels, int(runs), int(chunk), int(seed),
                float(bin_s), out, base, rule, {}, n_boot, bseed, configs, **text, kind=kind,
                report=_report_table(table, kind))
    for label, file in (table.get("reuse") or {}).items():
        key = value_label(_parse_value(label))
        if key not in configs:
            raise SweepError(f"sweep.reuse: {label!r} is not one of sweep.values ({', '.join(labels)})")
        spec.reuse[key] = _near(here, str(file))
        _check_reused(spec, key)
    for label in labels if kind == KIND else ():
        _check_windows(spec, label)
    return spec


def _report_table(table: dict, kind: str) -> dict:
    report = table.get("report", {})
    if not isinstance(report, dict):
        raise SweepError(f"sweep.report = {report!r} must be a table")
    if report and kind == KIND:
        raise SweepError("sweep.report holds the options of a non-pair sweep's report; a pair "
                         "sweep is reported by its window rule (sweep.analysis)")
    return dict(report)


def _kind(table: dict) -> str:
    """sweep.kind: a registered protocol (default pair); sweep.analysis only for pair."""
    from .protocols import UnknownProtocolError, get_protocol

    kind = table.get("kind", KIND)
    if not isinstance(kind, str):
        raise SweepError(f"sweep.kind = {kind!r} must be a protocol name")
    try:
        get_protocol(kind)
    except UnknownProtocolError as exc:
        raise SweepError(f"sweep.kind: {' '.join(str(exc).split())}") from None
    if kind != KIND and "analysis" in table:
        raise SweepError(f"sweep.analysis is the window rule of pair sweeps; a {kind} sweep "
                         "has its own analysis (remove the table)")
    return kind


def _near(here: Path, text: str) -> Path:
    """A path of the spec, relative to the spec's folder, normalised (no '..' left inside)."""
    return Path(os.path.normpath(here / text))


def _parse_value(text: str):
    try:
        return float(text)
    except ValueError:
        return {"true": True, "false": False}.get(text, text)


def _check_bin(kind: str, cfg: Config, bin_s: float, what: str) -> None:
    from .ensemble import _check_bin_fits
    from .ensemble_file import steps_per_bin

    try:
        _check_bin_fits(kind, cfg, steps_per_bin(bin_s, cfg.model.dt))
    except GranchaosError as exc:
        raise SweepError(f"sweep.bin with {what}: {' '.join(str(exc).split())}") from None


def _check_windows(spec: Spec, label: str) -> None:
    """Each analysis window of the sweep's protocol inside its record, and the moving-average
    widths not longer than any record, at one value of the sweep (SweepError otherwise)."""
    from .protocols import get_protocol

    cfg, w = spec.configs[label], spec.windows_of(label)
    protocol = get_protocol(KIND)
    seconds = protocol.record_seconds(cfg)
    for rec in protocol.records:
        end = seconds[rec.name]
        for key in (x.option for x in (rec.fit, rec.parabola) if x is not None):
            if w[key][0] < 0 or w[key][1] > end:
                raise SweepError(f"sweep.analysis.{key}: at {spec.parameter} = {label} the rule gives "
                                 f"{w[key][0]:g}-{w[key][1]:g} s, outside the {rec.name} record 0-{end:g} s")
    for key, width in (("window", spec.rule.window_s), ("narrow_window", spec.rule.narrow_window_s)):
        if width > min(seconds.values()):
            raise SweepError(f"sweep.analysis.{key} = {width:g} s is longer than a record at "
                             f"{spec.parameter} = {label}")


def _identity_mismatch(spec: Spec, label: str, ident: dict, first: int | None) -> str | None:
    from .ensemble_file import config_diff, steps_per_bin

    cfg = spec.configs[label]
    if ident["kind"] != spec.kind:
        return f"it holds a {ident['kind']} ensemble, not {spec.kind}"
    if ident["seed"] != spec.seed:
        return f"it was made with seed {ident['seed']}, not {spec.seed}"
    if ident["config"] != cfg.to_json():
        return f"its config differs ({config_diff(json.loads(ident['config']), cfg.to_dict())})"
    if ident["steps_per_bin"] != steps_per_bin(spec.bin_s, cfg.model.dt):
        return f"it is not binned at {spec.bin_s:g} s"
    if first is not None and ident["first_run"] != first:
        return f"it starts at run {ident['first_run']}, not {first}"
    return None


def _check_reused(spec: Spec, label: str) -> None:
    path = spec.reuse[label]
    if not path.is_file():
        raise SweepError(f"sweep.reuse.{label}: {path} does not exist")
    why = _identity_mismatch(spec, label, read_identity(path), None)
    if why:
        raise SweepError(f"sweep.reuse.{label}: {path} cannot stand for {spec.parameter} = {label}: {why}")


def check_specs(specs: list[Spec]) -> None:
    """Refuse (SweepError, one line) specs that would write the same file twice, or whose files
    exist holding another ensemble (kind, seed, config, bin or first run); reads attributes only."""
    owner: dict[Path, str] = {}
    for spec in specs:
        folded = [Chunk(x, None, 0, 0, spec.folded_path(x)) for x in spec.labels if x not in spec.reuse]
        for c in folded + spec.chunks():
            key = c.path.resolve()
            if key in owner:
                raise SweepError(f"{spec.path} and {owner[key]} both write {c.path}: two specs cannot "
                                 "write the same files (change sweep.out or sweep.seed)")
            owner[key] = f"{spec.path}"
            if c.path.is_file():
                why = _identity_mismatch(spec, c.label, read_identity(c.path), c.first)
                if why:
                    raise SweepError(f"{c.path} exists and belongs to another ensemble ({why}); "
                                     f"{spec.path} cannot write it (change sweep.out)")


# ------------------------------------------------------------------------------ run / status

def chunk_state(c: Chunk) -> dict:
    """{"label", "first", "last", "file", "runs_done", "runs_failed", "runs", "state":
    missing|partial|done}; a chunk is done when every run is either done or failed (a failed
    run is final: the ensemble never computes it again, its reason is in the file)."""
    out = {"label": c.label, "first": c.first, "last": c.first + c.runs - 1, "file": str(c.path),
           "runs": c.runs, "runs_done": 0, "runs_failed": 0, "state": "missing"}
    if c.path.is_file():
        from .ensemble_file import describe_file

        d = describe_file(c.path)
        out["runs_done"] = d["runs_done"]
        out["runs_failed"] = len(d["runs_failed"])
        out["state"] = "done" if d["complete"] else "partial"
    return out


def sweep_status(spec: Spec) -> list[dict]:
    """Per value: {"label", "value", "runs_done", "runs_failed", "runs", "reused", "complete",
    "chunks": [chunk_state]} (the folded file first, state "folded"); complete: every chunk done
    (runs done or failed) or folded, or the value reused."""
    from .ensemble_file import describe_file

    rows = []
    for label, value in zip(spec.labels, spec.values):
        if label in spec.reuse:
            d = describe_file(spec.reuse[label])
            rows.append({"label": label, "value": value, "runs_done": d["runs_done"],
                         "runs_failed": len(d["runs_failed"]), "runs": d["runs_requested"],
                         "reused": str(spec.reuse[label]), "complete": True, "chunks": []})
            continue
        chunks = [chunk_state(c) for c in spec.chunks([label])]
        if spec.folded_runs(label):
            chunks.insert(0, dict(chunk_state(Chunk(label, value, 0, spec.folded_runs(label),
                                                    spec.folded_path(label))), state="folded"))
        rows.append({"label": label, "value": value, "runs": spec.runs, "reused": None,
                     "runs_done": sum(c["runs_done"] for c in chunks),
                     "runs_failed": sum(c["runs_failed"] for c in chunks),
                     "complete": all(c["state"] in ("done", "folded") for c in chunks),
                     "chunks": chunks})
    return rows


@dataclass
class SweepProgress:
    """What one `run_sweep` call did: chunk files finished, runs computed, whether it stopped."""

    chunks_done: int = 0
    chunks_skipped: int = 0
    runs_new: int = 0
    compute_s: float = 0.0
    interrupted: bool = False
    lines: list[str] = field(default_factory=list)


def run_sweep(spec: Spec, *, labels=None, max_chunks: int | None = None,
              scheduler: str | None = None, n_workers: int | None = None,
              batch_size: int | None = None, progress: bool = True,
              max_batches: int | None = None, command: str = "",
              on_chunk: Callable[[Chunk, Any], None] | None = None) -> SweepProgress:
    """Compute the missing runs of the sweep, chunk by chunk in round-robin order: finished chunk
    files are skipped, unfinished ones resumed.  labels: only these values; max_chunks: stop
    after finishing that many chunk files; max_batches: stop each chunk after that many batches
    (time-limited jobs, tests).  The engine options are those of run_ensemble.  Stops at the
    first interrupted chunk (Ctrl-C, SIGTERM) with .interrupted set; a rerun continues it."""
    from .ensemble import run_ensemble

    if labels:
        labels = [spec.label_of(x) for x in labels]
    check_specs([spec])
    prog = SweepProgress()
    for c in spec.chunks(labels):
        if max_chunks is not None and prog.chunks_done >= max_chunks:
            break
        if chunk_state(c)["state"] == "done":
            prog.chunks_skipped += 1
            continue
        res = run_ensemble(spec.kind, spec.configs[c.label], spec.seed, c.runs, c.path,
                           resume=c.path.exists(), scheduler=scheduler, n_workers=n_workers,
                           batch_size=batch_size, progress=progress, max_batches=max_batches,
                           first=c.first, bin_s=spec.bin_s, command=command)
        prog.runs_new += res.runs_new
        prog.compute_s += res.compute_s
        prog.lines.append(f"{spec.parameter} = {c.label}: {res.line()}")
        if on_chunk is not None:
            on_chunk(c, res)
        if res.interrupted:
            prog.interrupted = True
            break
        prog.chunks_done += 1
    return prog


# ------------------------------------------------------------------------------ report


# ------------------------------------------------------------------------------ fold

def fold_sweep(spec: Spec, *, labels=None, prov: dict, command: str = "") -> list[str]:
    """Fold each value's finished chunks into its folded file (:meth:`Spec.folded_path`): the
    leading run of finished chunks after the folded runs is merged into it exactly
    (:func:`granchaos.ensemble_file.fold_into`; the first chunk of a value with no folded file
    becomes it, renamed) and deleted; an unfinished chunk and those after it stay, to be resumed.
    Returns one line per value that changed."""
    from .ensemble_file import describe_file, fold_into

    check_specs([spec])
    lines = []
    for label in [x for x in spec.labels if (labels is None or x in labels) and x not in spec.reuse]:
        ready = []
        for c in spec.chunks([label]):
            if not c.path.is_file() or not describe_file(c.path)["complete"]:
                break
            ready.append(c.path)
        if not ready:
            continue
        target = spec.folded_path(label)
        if not target.is_file():
            os.replace(ready.pop(0), target)
        if ready:
            fold_into(target, ready, prov=prov, command=command)
        lines.append(f"{spec.parameter} = {label}: runs 0-{spec.folded_runs(label) - 1} in {target}")
    return lines
