"""The readers of granchaos.ensemble_file checked against the file's own content (h5py):
read_identity and read_attributes against the root attributes written, Record.blocks against the
blocks datasets, and one-line EnsembleFileErrors (GranchaosErrors) for files they cannot read."""
from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE
from granchaos.config import Config
from granchaos.ensemble import run_ensemble
from granchaos.ensemble_file import (BLOCK_QUANTITIES, OBSERVABLES, OPTIONAL_BLOCK_QUANTITIES,
                                     EnsembleFileError, block_rows, canonical_config, read_attributes,
                                     read_ensemble, read_identity)
from granchaos.errors import GranchaosError

SEED = 5


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A binned file of runs 2-3 and a per-step file of runs 0-1 of ensemble SEED."""
    cfg = Config.from_dict(SMALL_ENSEMBLE)
    d = tmp_path_factory.mktemp("readers")
    run_ensemble("pair", cfg, SEED, 2, d / "bin.h5", first=2, scheduler="serial", bin_s=0.01,
                 progress=False)
    run_ensemble("pair", cfg, SEED, 2, d / "step.h5", scheduler="serial", progress=False)
    return {"bin": d / "bin.h5", "step": d / "step.h5", "cfg": cfg}


@pytest.mark.parametrize("which", ["bin", "step"])
def test_read_identity_is_the_root_attributes_written(files, which):
    ident = read_identity(files[which])
    with h5py.File(files[which], "r") as f:
        a = f.attrs
        steps = int(a["steps_per_bin"]) if a.get("sampling") in ("bin", b"bin") else None
        written = {"kind": a["kind"], "seed": int(a["seed"]), "config": canonical_config(a["config"]),
                   "first_run": int(a["first_run"]), "steps_per_bin": steps}
    assert ident == written
    assert ident["config"] == files["cfg"].to_json() and ident["seed"] == SEED
    assert ident["first_run"] == (2 if which == "bin" else 0)
    assert ident["steps_per_bin"] == (250 if which == "bin" else None)  # 0.01 s at dt = 4e-5 s


def test_read_identity_of_a_shipped_reference_file():
    from granchaos import reference_ensemble

    path = reference_ensemble()
    if path is None:
        pytest.skip("the shipped reference ensemble is not installed")
    with h5py.File(path, "r") as f:
        seed, kind, steps = int(f.attrs["seed"]), f.attrs["kind"], int(f.attrs["steps_per_bin"])
    ident = read_identity(path)
    assert (ident["kind"], ident["seed"], ident["steps_per_bin"]) == (kind, seed, steps)


def test_read_attributes_decodes_strings(files):
    attrs = read_attributes(files["bin"])
    with h5py.File(files["bin"], "r") as f:
        assert set(attrs) == set(f.attrs)
        for key, value in f.attrs.items():
            if isinstance(value, (bytes, np.bytes_)):
                assert attrs[key] == value.decode()
            elif isinstance(value, str):
                assert attrs[key] == value
    assert json.loads(attrs["config"]) == json.loads(files["cfg"].to_json())


def test_record_blocks_are_the_blocks_datasets(files):
    ens = read_ensemble(files["bin"])
    with h5py.File(files["bin"], "r") as f:
        for name, rec in ens.records.items():
            b = f[name]["blocks"]
            assert set(rec.blocks) == set(BLOCK_QUANTITIES)
            for q in BLOCK_QUANTITIES:
                assert np.array_equal(rec.blocks[q], b[q][...], equal_nan=True), (name, q)
                assert np.array_equal(rec.blocks[q], block_rows(b, q), equal_nan=True)
                assert b[q].attrs["units"] == OBSERVABLES[q].unit
            assert rec.block_lambda is rec.blocks["lambda"] and rec.block_V is rec.blocks["V"]
            assert np.array_equal(rec.block_run_index, b["run_index"][...])


def test_an_absent_optional_block_quantity_reads_as_nan_rows(files, tmp_path):
    import shutil

    old = tmp_path / "old.h5"
    shutil.copy(files["bin"], old)
    with h5py.File(old, "r+") as f:
        for q in OPTIONAL_BLOCK_QUANTITIES:
            del f["onset/blocks"][q]
    rec = read_ensemble(old).records["onset"]
    with h5py.File(old, "r") as f:
        b = f["onset/blocks"]
        for q in OPTIONAL_BLOCK_QUANTITIES:
            assert rec.blocks[q].shape == (b["run_index"].shape[0], b["t"].shape[0])
            assert np.isnan(rec.blocks[q]).all() and np.isnan(block_rows(b, q)).all()
        with pytest.raises(KeyError):  # a quantity every file has is not made up
            block_rows(b, "lambda", read=lambda g, n: g[n + "-absent"][...])


def test_an_extra_observable_in_blocks_is_read_with_its_unit(files, tmp_path):
    import shutil

    path = tmp_path / "extra.h5"
    shutil.copy(files["bin"], path)
    with h5py.File(path, "r+") as f:
        g = f["onset/blocks"]
        g.create_dataset("lambda_si", data=g["lambda"][...] + 0.5).attrs["units"] = "1/s"
    rec = read_ensemble(path).records["onset"]
    assert np.array_equal(rec.blocks["lambda_si"], rec.block_lambda + 0.5, equal_nan=True)
    with h5py.File(path, "r+") as f:
        f["onset/blocks/lambda_si"].attrs["units"] = "m/s"
    with pytest.raises(EnsembleFileError, match="blocks/lambda_si has units 'm/s', expected '1/s'"):
        read_ensemble(path)


@pytest.mark.parametrize("make, needle", [
    (lambda p: p / "missing.h5", "no such file"),
    (lambda p: p, "not a file"),
    (lambda p: (p / "a.txt").write_text("x\n") and p / "a.txt", "not an HDF5 file (expected a"),
    (lambda p: h5py.File(p / "o.h5", "w").close() or p / "o.h5", "not a granchaos ensemble file"),
])
@pytest.mark.parametrize("reader", [read_identity, read_ensemble])
def test_readers_refuse_in_one_line(tmp_path, make, needle, reader):
    path = make(tmp_path)
    with pytest.raises(EnsembleFileError, match=re.escape(needle)) as info:
        reader(path)
    assert isinstance(info.value, GranchaosError) and "\n" not in str(info.value)
    assert str(info.value).startswith(str(path))


def test_read_identity_names_a_missing_attribute(files, tmp_path):
    import shutil

    path = tmp_path / "noseed.h5"
    shutil.copy(files["bin"], path)
    with h5py.File(path, "r+") as f:
        del f.attrs["seed"]
    with pytest.raises(EnsembleFileError, match="attribute 'seed' of / is missing"):
        read_identity(path)
