"""The toolchain behind the bits (issue 25 item 4): recorded in every output, pinned in the lock
file, named by `ensemble verify` when a file differs."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import h5py
import llvmlite
import numba
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE, write_toml
from granchaos.cli import main as cli_main
from granchaos.formats.run_file import toolchain_differences, toolchain_versions

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory):
    """A binned pair ensemble of one run of the 60-disk drum."""
    d = tmp_path_factory.mktemp("env")
    toml = write_toml(d / "small.toml", SMALL_ENSEMBLE)
    out = d / "e.h5"
    assert cli_main(["ensemble", "pair", "--runs", "1", "--bin", "0.01", "--config", str(toml),
                     "--out", str(out), "--scheduler", "serial", "--quiet"]) == 0
    return out


def test_ensemble_file_records_the_toolchain(ensemble):
    with h5py.File(ensemble, "r") as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else str(v)) for k, v in f.attrs.items()}
    assert attrs["numba_version"] == numba.__version__
    assert attrs["llvmlite_version"] == llvmlite.__version__
    assert attrs["numpy_version"] == np.__version__
    assert attrs["python_version"].count(".") == 2 and attrs["git_commit"]
    assert toolchain_differences(attrs) == []


def _faked(ensemble, tmp_path, alter_bits: bool) -> Path:
    """A copy of the file claiming numba 0.59.0 / llvmlite 0.42.0 (optionally one block value
    moved by one ulp, so that verify finds a difference)."""
    fake = tmp_path / "fake.h5"
    shutil.copyfile(ensemble, fake)
    with h5py.File(fake, "r+") as f:
        f.attrs["numba_version"] = "0.59.0"
        f.attrs["llvmlite_version"] = "0.42.0"
        if alter_bits:
            f["onset/blocks/V"][0, 2] = np.nextafter(f["onset/blocks/V"][0, 2], np.inf)
    return fake


def test_verify_names_the_other_compiler_when_bits_differ(ensemble, tmp_path, capsys):
    fake = _faked(ensemble, tmp_path, alter_bits=True)
    assert cli_main(["ensemble", "verify", str(fake), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "numba 0.59.0 (file) vs " + numba.__version__ in err
    assert "llvmlite 0.42.0 (file) vs " + llvmlite.__version__ in err
    assert len(err.strip().splitlines()) == 1


def test_verify_identical_says_nothing_about_versions(ensemble, tmp_path, capsys):
    fake = _faked(ensemble, tmp_path, alter_bits=False)
    assert cli_main(["ensemble", "verify", str(fake), "--quiet"]) == 0
    out = capsys.readouterr()
    assert "identical" in out.out and "numba" not in out.out + out.err


def test_lock_file_pins_the_toolchain_that_runs():
    """requirements.lock pins exact versions; numba, llvmlite and numpy are the ones running."""
    lock = (ROOT / "requirements.lock").read_text()
    pins = dict(re.findall(r"^([A-Za-z0-9_.\-\[\]]+)==(\S+)", lock, re.M))
    lower = {k.lower(): v for k, v in pins.items()}
    assert lower["numba"] == numba.__version__ and lower["llvmlite"] == llvmlite.__version__
    assert lower["numpy"] == np.__version__
    for line in lock.splitlines():
        if line and not line.startswith((" ", "#", "-")):
            assert "==" in line, line  # every requirement exact
    now = toolchain_versions()
    assert now["numba_version"] == numba.__version__
