"""One copy of each datum (docs/data.md): chunks are folded into one file per ensemble, exactly.

Tiny drums (conftest.SMALL_ENSEMBLE), three two-run chunks; and the repository's own data.
"""
from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE, write_toml
from granchaos.cli import main as cli_main
from ieee import assert_ieee_equal

SEED = 3
ROOT = Path(__file__).resolve().parents[1]
DATA_DIRS = (ROOT / "data", ROOT / "src" / "granchaos" / "data")
DATA_LIMIT_MB = 60.0  # the budget per study: docs/data.md, "Growth"
# Attributes that say when and by which command a file was written: not data.
PROVENANCE = {"created", "command", "inputs", "sessions", "git_commit", "package_version",
              "toolchain", "numba_version", "llvmlite_version", "numpy_version",
              "python_version", "host"}


def _ens(args, out, toml):
    argv = ["ensemble", "pair", "--seed", str(SEED), "--bin", "0.01", *args, "--config", str(toml),
            "--out", str(out), "--scheduler", "serial", "--quiet"]
    assert cli_main(argv) == 0, argv
    return out


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _datasets(path) -> dict:
    """{name: array} of every dataset and {name@attr: value} of every non-provenance attribute."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            for k, v in obj.attrs.items():
                if k not in PROVENANCE:
                    out[f"{name}@{k}"] = v
        f.visititems(visit)
        for k, v in f.attrs.items():
            if k not in PROVENANCE:
                out[f"@{k}"] = v
    return out


def _assert_same_data(a, b):
    da, db = _datasets(a), _datasets(b)
    assert set(da) == set(db)
    for k in da:
        x, y = np.asarray(da[k]), np.asarray(db[k])
        if x.dtype.kind == "f":
            assert_ieee_equal(x, y, err_msg=k)
        else:
            assert np.array_equal(x, y), k


def leaf_inputs(entry_list) -> list[dict]:
    """The chunks a merged file was made from, through merges of merged files."""
    out = []
    for e in entry_list:
        out.extend(leaf_inputs(e["inputs"]) if e.get("inputs") else [e])
    return out


@pytest.fixture(scope="module")
def chunk_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("policy")
    toml = write_toml(d / "small.toml", SMALL_ENSEMBLE)
    files = [_ens(["--first", str(first), "--runs", "2"], d / f"c{first}.h5", toml)
             for first in (0, 2, 4)]
    return d, files


def test_folding_chunk_by_chunk_is_bitwise_the_one_shot_merge(chunk_files, tmp_path, capsys):
    d, (a, b, c) = chunk_files
    once = tmp_path / "once.h5"
    assert cli_main(["ensemble", "merge", str(a), str(b), str(c), "--out", str(once)]) == 0
    work = [tmp_path / p.name for p in (a, b, c)]
    for src, dst in zip((a, b, c), work):
        dst.write_bytes(src.read_bytes())
    target = tmp_path / "target.h5"
    assert cli_main(["ensemble", "merge", str(work[0]), str(work[1]), "--out", str(target)]) == 0
    digest_c = _sha(work[2])
    assert cli_main(["ensemble", "merge", str(work[2]), "--into", str(target)]) == 0
    assert "folded 1 files" in capsys.readouterr().out
    assert not work[2].exists()  # one copy: the folded chunk is gone ...
    _assert_same_data(once, target)  # ... and its data is in the target, bitwise
    with h5py.File(target, "r") as f:
        assert list(f.attrs["runs_done"]) == [0, 1, 2, 3, 4, 5]
        leaves = leaf_inputs(json.loads(f.attrs["inputs"]))
    assert [e["file"] for e in leaves] == ["c0.h5", "c2.h5", "c4.h5"]
    assert leaves[2]["sha256"] == digest_c and sum(e["runs"] for e in leaves) == 6


def test_a_refused_fold_changes_nothing(chunk_files, tmp_path, capsys):
    d, (a, b, c) = chunk_files
    target = tmp_path / "t.h5"
    target.write_bytes(a.read_bytes())
    unfinished = tmp_path / "u.h5"
    unfinished.write_bytes(b.read_bytes())
    with h5py.File(unfinished, "r+") as f:
        f.attrs["n_runs_requested"] = 3  # one run still to compute
    overlap = tmp_path / "o.h5"
    overlap.write_bytes(a.read_bytes())  # the target's own runs again
    before = _sha(target)
    for chunk, needle in ((unfinished, "unfinished"), (overlap, "")):
        capsys.readouterr()
        assert cli_main(["ensemble", "merge", str(chunk), "--into", str(target)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and len(err.splitlines()) == 1 and needle in err
        assert chunk.exists() and _sha(target) == before
    assert not list(tmp_path.glob("*.fold"))
    capsys.readouterr()
    assert cli_main(["ensemble", "merge", str(c), "--into", str(tmp_path / "none.h5")]) == 2
    assert "does not exist" in capsys.readouterr().err


def _ensemble_files():
    for d in DATA_DIRS:
        for p in sorted(d.rglob("*.h5")):
            with h5py.File(p, "r") as f:
                if f.attrs.get("format", b"") in (b"granchaos-ensemble/1", "granchaos-ensemble/1"):
                    yield p


def test_no_run_of_an_ensemble_is_stored_twice_in_the_repository():
    """Files of one ensemble (kind, config, seed) hold disjoint runs; each merged file's chunks
    (its inputs, through nested merges) add up to its runs."""
    seen = defaultdict(dict)
    files = list(_ensemble_files())
    assert files, "no ensemble files found"
    for p in files:
        with h5py.File(p, "r") as f:
            key = (str(f.attrs["kind"]), str(f.attrs["config"]), int(f.attrs["seed"]))
            runs = [int(i) for i in np.atleast_1d(f.attrs["runs_done"])]
            inputs = json.loads(f.attrs["inputs"]) if "inputs" in f.attrs else []
        for i in runs:
            assert i not in seen[key], f"run {i} is in {p} and in {seen[key][i]}"
            seen[key][i] = p
        if inputs:
            assert sum(e["runs"] for e in leaf_inputs(inputs)) == len(runs), p


def test_no_finite_perturbation_run_is_stored_twice():
    """The finite-perturbation runs files of one study (config, protocol, seed, bin) hold
    disjoint runs: read together they give each run once (formats/finite_runs.read_many)."""
    from granchaos.formats.finite_runs import FORMAT, IDENTITY, read_many

    studies = defaultdict(list)
    for d in DATA_DIRS:
        for p in sorted(d.rglob("*.h5")):
            with h5py.File(p, "r") as f:
                if f.attrs.get("format", b"") in (FORMAT, FORMAT.encode()):
                    studies[tuple(str(f.attrs[k]) for k in IDENTITY)].append(p)
    for paths in studies.values():
        attrs, _ = read_many(paths)  # refuses a run held twice
        assert np.all(np.diff(attrs["runs"]) > 0), paths


def test_the_repository_data_stays_small():
    total = sum(p.stat().st_size for d in DATA_DIRS for p in d.rglob("*") if p.is_file())
    assert total / 2**20 < DATA_LIMIT_MB, f"{total / 2**20:.1f} MB of data in the working tree"
