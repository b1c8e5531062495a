"""Fuzzed input (issue 21 item 6, docs/reliability.md): random TOML configs and random argument
lists of every CLI sub-command.  Every outcome must be a valid config / a run that would start,
or a one-line ``error: ...`` with exit status 2 -- never a traceback, never a silently changed
value.

The CLI is called in process (:func:`granchaos.cli.main`).  A call whose validation passed and
that would start simulating stops at the first Simulation it builds (``WouldRun``, raised by a
stand-in for ``Simulation.__init__``): what is fuzzed is the validation, not the physics.
Commands that only read files (``ensemble info``, ``bin``, ``merge``, ``verify --integrity``,
``checksum``, ``export``, ``analyze``, ``study``) run for real, on small files (the shipped
reference ensemble of ``study reproduction`` is replaced by a 2-run one).  The test runs under
an address-space limit (+6 GiB), so that a request that would allocate without bound fails
here instead of taking the machine's memory.  Case counts: see ``max_examples`` (printed by
``pytest -s``; docs/reliability.md quotes them).

The draws are those of Hypothesis seed ``FUZZ_SEED`` (default 0): a run of the suite is
reproducible and its outcome does not depend on chance; set ``FUZZ_SEED`` (and ``FUZZ_N``) to
explore other draws (a failure prints its falsifying example).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from pathlib import Path

import pytest

import hypothesis  # the test extra: a missing test dependency is an error, not a skip
from hypothesis import HealthCheck, given, seed, settings, strategies as st  # noqa: E402

from granchaos.cli import build_parser, main as cli_main  # noqa: E402
from granchaos.config import FIELD_UNITS, Config, load_config  # noqa: E402
from granchaos.errors import GranchaosError  # noqa: E402

CONFIG_EXAMPLES = 300
CLI_EXAMPLES = int(os.environ.get('FUZZ_N', 250))
FUZZ_SEED = int(os.environ.get("FUZZ_SEED", 0))
TIMES = []
COUNTS = {"config": 0, "config_valid": 0, "cli": 0, "cli_ok": 0, "cli_error": 0,
          "cli_usage": 0, "cli_would_run": 0}


# ------------------------------------------------------------------------------ TOML configs

def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


scalars = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30), st.integers(-3, 5000),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(1e-9, 1e3),
    st.booleans(), st.text(max_size=12), st.sampled_from(["viscous", "spring", "clockwise",
                                                          "counterclockwise", "wall", "oldest"]))
values = st.one_of(scalars, st.lists(scalars, max_size=3), st.dictionaries(st.text(max_size=5),
                                                                            scalars, max_size=2))
SECTIONS = list(FIELD_UNITS) + ["cluster"]
section_names = st.one_of(st.sampled_from(SECTIONS), st.text(min_size=1, max_size=8))


@st.composite
def config_docs(draw) -> dict:
    doc = {}
    for name in draw(st.lists(section_names, max_size=4, unique=True)):
        known = list(FIELD_UNITS.get(name, {}))
        keys = st.one_of(st.sampled_from(known), st.text(min_size=1, max_size=8)) if known else \
            st.text(min_size=1, max_size=8)
        doc[name] = draw(st.dictionaries(keys, values, max_size=5))
    return doc


def toml_text(doc: dict) -> str:
    out = []
    for name, table in doc.items():
        out.append(f"[{json.dumps(name)}]")
        out += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@seed(FUZZ_SEED)
@settings(max_examples=CONFIG_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(doc=config_docs(), garbage=st.one_of(st.none(), st.binary(max_size=64)))
def test_config_is_valid_or_a_one_line_config_error(doc, garbage, scratch):
    """A TOML file (or raw bytes) either loads into a Config holding exactly the values given
    (ints and floats compared as numbers) or raises GranchaosError; nothing else escapes."""
    path = scratch / "c.toml"
    path.write_bytes(garbage if garbage is not None else toml_text(doc).encode("utf-8", "replace"))
    COUNTS["config"] += 1
    try:
        cfg = load_config(path)
    except GranchaosError as exc:
        assert str(exc)
        return
    COUNTS["config_valid"] += 1
    assert isinstance(cfg, Config)
    if garbage is None:
        got = cfg.to_dict()  # leaves out a default [geometry] (the drum): compare its fields
        for name, table in doc.items():
            if name == "cluster":
                continue
            section = got[name] if name in got else dataclasses.asdict(getattr(cfg, name))
            for key, value in table.items():
                assert section[key] == value, f"{name}.{key}: {value!r} became {section[key]!r}"


def test_config_edge_files(scratch):
    """Empty file: Table 1; a directory, a missing file, undecodable bytes: GranchaosError."""
    empty = scratch / "empty.toml"
    empty.write_bytes(b"")
    assert load_config(empty) == Config()
    binary = scratch / "bin.toml"
    binary.write_bytes(bytes(range(256)))
    for bad in (scratch, scratch / "missing.toml", binary):
        with pytest.raises(GranchaosError):
            load_config(bad)


# -------------------------------------------------------------------------- CLI arguments

class WouldRun(BaseException):
    """Raised where a valid call would start simulating (BaseException: nothing swallows it)."""


def _leaf_parsers(parser: argparse.ArgumentParser, prefix=()) -> dict[tuple, argparse.ArgumentParser]:
    out = {}
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return {prefix: parser}
    for name, p in subs[0].choices.items():
        out.update(_leaf_parsers(p, prefix + (name,)))
    return out


LEAVES = _leaf_parsers(build_parser())
SKIP_OPTIONS = {"--slurm", "--help", "-h", "--version"}  # --slurm: tests/test_slurm.py


@pytest.fixture(scope="module")
def inputs(scratch, tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("inputs")
    (d / "empty.h5").write_bytes(b"")
    (d / "binary.h5").write_bytes(bytes(range(256)) * 8)
    (d / "text.toml").write_text("[model]\nn_mobile = 60\nn_wall = 40\nperiod = 36.0\n")
    (d / "bad.toml").write_text("[model]\nn_mobile = -1\n")
    (d / "adir").mkdir()
    (d / "afile").write_text("an existing file that no case reads\n")
    import h5py

    with h5py.File(d / "other.h5", "w") as f:  # HDF5, but not a granchaos file
        f.create_dataset("x", data=[1.0, 2.0])
    from granchaos.ensemble import run_ensemble

    small = Config.from_dict({"model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
                              "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0},
                              "protocol": {"equilibration_angle": 1.0, "onset_duration": 0.1,
                                           "decay_rotating": 0.05, "decay_total": 0.1,
                                           "block": 0.01}})
    run_ensemble("pair", small, 3, 2, d / "ens.h5", scheduler="serial", progress=False)
    return {k: str(d / k) for k in ("empty.h5", "binary.h5", "text.toml", "bad.toml", "adir",
                                     "afile", "other.h5", "ens.h5")} | {"missing": str(d / "missing.h5")}


INTS = ["1", "2", "3", "0", "-1", "1e3", "nan", "10" * 20, "0x10", ""]
FLOATS = ["0.5", "0.01", "1", "0", "-1", "nan", "inf", "-inf", "1e308", "1e400", "1e-320", "x"]


DPIS = ["9", "10", "2400", "2401", "1489", "1490"]
FPSS = ["0.01", "0.009", "1000", "1001", "1e-300"]
OUT_NAMES = ("o.h5", "o.png", "o.mp4", "new/o.h5", "o.data", "o.h5md", "o.gsd", "o.pdf", "o.md",
             "o.webm", "o", "o.xyz", "new/deeper/o.png")


def _odd_outputs(inputs: dict) -> list[str]:
    """Output paths a user gets wrong: a directory, an existing file, a path below a file, an
    empty path."""
    return [inputs["adir"], inputs["afile"], inputs["afile"] + "/o.h5",
            inputs["afile"] + "/sub/o.png", ""]


def _junk(inputs: dict):
    """Anything at all: numbers, words, existing and missing paths, odd text."""
    return st.one_of(st.sampled_from(INTS + FLOATS + ["serial", "speed,lyapunov", "xyz", "--",
                                                      "-"] + list(inputs.values())),
                     st.text(alphabet=st.characters(blacklist_categories=("Cs",),
                                                    blacklist_characters="\x00"), max_size=6))


def _value_for(action, inputs: dict, out_dir: Path):
    """Values aimed at the action (its type, choices, or a path of the right kind), mostly
    well-formed so that the fuzz reaches the checks behind argparse; 1 in 5 is junk."""
    from granchaos import argtypes

    name = action.dest
    if action.choices:
        aimed = st.sampled_from(sorted(map(str, action.choices)))
    elif action.type is argtypes.dpi:
        aimed = st.sampled_from(INTS + DPIS)
    elif action.type is argtypes.fps:
        aimed = st.sampled_from(FLOATS + FPSS)
    elif action.type in (argtypes.pos_int, argtypes.nonneg_int, argtypes.run_count,
                         argtypes.run_index, argtypes.worker_count, int):
        aimed = st.sampled_from(INTS + ["1024", "1025"])
    elif action.type in (argtypes.pos_float, argtypes.nonneg_float, argtypes.bin_width, float):
        aimed = st.sampled_from(FLOATS)
    elif name in ("out", "trajectory", "lammps_data", "markdown"):
        aimed = st.sampled_from([str(out_dir / n) for n in OUT_NAMES] + _odd_outputs(inputs))
    elif name == "config":
        aimed = st.sampled_from([inputs[k] for k in ("text.toml", "bad.toml", "binary.h5",
                                                     "empty.h5", "adir", "missing")])
    elif name in ("file", "files", "inp", "input", "inputs", "ensembles", "trajectory_file"):
        aimed = st.one_of(st.just(inputs["ens.h5"]), st.sampled_from(list(inputs.values())))
    else:
        aimed = st.sampled_from(list(inputs.values()) + ["serial", "speed,lyapunov", "xyz"])
    return st.one_of(aimed, aimed, aimed, aimed, _junk(inputs))


@st.composite
def argv_lists(draw, inputs: dict, out_dir: Path):
    """A sub-command, its positionals, its required options and a few others, each with a value
    from :func:`_value_for`."""
    prefix = draw(st.sampled_from(sorted(LEAVES)))
    parser = LEAVES[prefix]
    argv = list(prefix)

    def values(action, n):
        return [draw(_value_for(action, inputs, out_dir)) for _ in range(n)]

    for action in parser._actions:
        if not action.option_strings:
            argv += values(action, 1 if action.nargs in (None, 1) else draw(st.integers(0, 3)))
    options = [a for a in parser._actions if a.option_strings
               and not set(a.option_strings) & SKIP_OPTIONS]
    chosen = [a for a in options if a.required and draw(st.integers(0, 9))]  # 1 in 10 left out
    chosen += draw(st.lists(st.sampled_from(options), max_size=4)) if options else []
    for action in chosen:
        argv.append(action.option_strings[-1])
        if action.nargs != 0:
            argv += values(action, action.nargs if isinstance(action.nargs, int)
                           else 1 if action.nargs is None else draw(st.integers(0, 2)))
    return argv


def _address_space() -> int:
    """Bytes of virtual memory this process maps now (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")


def test_every_subcommand_is_fuzzed():
    names = {" ".join(k) for k in LEAVES}
    assert {"run", "settle", "ensemble pair", "ensemble merge", "ensemble verify",
            "ensemble info", "ensemble checksum", "analyze", "reproduce"} <= names


def test_cli_arguments_give_a_run_or_a_one_line_error(inputs, tmp_path_factory, monkeypatch,
                                                      capsys):
    from granchaos import simulation

    def would_run(self, *a, **k):
        raise WouldRun

    monkeypatch.setattr(simulation.Simulation, "__init__", would_run)
    # `study reproduction` without --reference studies the shipped 400-run ensemble (~80 s):
    # the tiny ensemble stands in for it
    from granchaos import reference_data

    monkeypatch.setattr(reference_data, "reference_ensemble", lambda *a, **k: inputs["ens.h5"])
    out_dir = tmp_path_factory.mktemp("outs")
    cwd = os.getcwd()
    os.chdir(out_dir)  # anything written with a relative path lands here

    @seed(FUZZ_SEED)
    @settings(max_examples=CLI_EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(argv=argv_lists(inputs, out_dir))
    def check(argv):
        COUNTS["cli"] += 1
        capsys.readouterr()
        t0 = time.perf_counter()
        try:
            outcome = _call(argv)
        finally:
            TIMES.append((round(time.perf_counter() - t0, 2), argv))
        COUNTS[f"cli_{outcome}"] += 1

    def _call(argv) -> str:
        try:
            rc = cli_main(argv)
        except SystemExit as exc:  # argparse: usage line + "granchaos ...: error: ..."
            err = capsys.readouterr().err
            assert exc.code == 2 and ": error: " in err.splitlines()[-1], (argv, err)
            assert "Traceback" not in err
            return "usage"
        except WouldRun:
            return "would_run"
        err = capsys.readouterr().err
        assert "Traceback" not in err
        if rc == 2:
            lines = [ln for ln in err.splitlines() if not ln.startswith("granchaos: ")]
            assert len(lines) == 1 and lines[0].startswith("error: "), (argv, err)
            return "error"
        assert rc in (0, 1), (argv, rc, err)
        return "ok"

    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    # a request that would allocate without bound must fail here, not take the machine's memory
    resource.setrlimit(resource.RLIMIT_AS, (_address_space() + (6 << 30), hard))
    try:
        check()
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        os.chdir(cwd)
    print(f"fuzz counts: {COUNTS}")
    print("slowest:", *sorted(TIMES, key=lambda x: x[0], reverse=True)[:8], sep="\n")
    assert COUNTS["cli"] >= CLI_EXAMPLES // 2
    assert COUNTS["cli_error"] and COUNTS["cli_usage"]


@pytest.mark.parametrize("argv", [
    ["analyze", "ENS", "--out", "OUT", "--bootstrap", "10" * 20],  # ran for days (fuzz finding)
    ["analyze", "ENS", "--out", "OUT", "--bootstrap", "-1"],
    ["study", "reproduction", "--reference", "ENS", "--out", "OUT", "--bootstrap", "10" * 20],
])
def test_fuzz_findings_are_one_line_errors(argv, inputs, tmp_path, capsys):
    argv = [inputs["ens.h5"] if a == "ENS" else str(tmp_path / "o") if a == "OUT" else a
            for a in argv]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --bootstrap"), err


def test_movie_to_a_format_ffmpeg_cannot_write_is_one_line(inputs, tmp_path, capsys):
    """Fuzz finding: ffmpeg exiting at once (no format for .h5) broke the pipe: a traceback.
    The suffix is now refused before any frame is drawn (tests/test_cli_user_errors.py)."""
    assert cli_main(["movie", inputs["ens.h5"], "--out", str(tmp_path / "o.h5")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --out") and "a movie needs" in err, err
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.parametrize("argv", [
    # found by the CLI fuzz: a 40-digit run count allocated per-run bookkeeping (MemoryError)
    ["ensemble", "decay", "--runs", "1" * 40, "--out", "x.h5", "--resume"],
    ["ensemble", "pair", "--runs", "10000001", "--out", "x.h5"],
    ["ensemble", "pair", "--runs", "2", "--first", "1" * 20, "--out", "x.h5"],
    ["run", "--ensemble-seed", "1", "--index", "9" * 20, "--out", "x.h5"],
])
def test_absurd_run_counts_and_indices_are_usage_errors(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        cli_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and ": error: argument --" in err[-1]
    assert not list(tmp_path.iterdir())  # nothing written
