"""Observables declared once (issue 24 item 3): one observable registered here, in the test file,
is recorded, written to run files, binned, merged and analysed without a package edit.

The observable: R = V_drum / V [1], the ratio of the drum-frame speed to the lab-frame speed,
derived (vectorised over the steps of a compiled call) from the two declared speeds; every value
is checked against R computed here from the recorded V and V_drum.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE
from granchaos import Config
from granchaos.cli import main as cli_main
from granchaos.ensemble import run_ensemble, run_single
from granchaos.ensemble_file import BIN_OBSERVABLES, MISSING_ALLOWED, OBSERVABLES
from granchaos.ensemble_file.reader import read_ensemble
from granchaos.formats.run_file import read_record, write_run
from granchaos.observables import (BY_NAME, Observable, register, registered, run_observables,
                                   unregister)
from granchaos.simulation import Recording
from granchaos.stats import block_means

SEED = 11
BIN_S = 0.01
NAME = "V_ratio"
CALLS = []


def _ratio(values, sim):
    """V_drum / V [1] over one call's steps (values: the SI series declared before it)."""
    CALLS.append(values["V"].shape)
    assert sim.state.n_mobile > 0  # the Simulation, its state at the end of the call
    with np.errstate(divide="ignore", invalid="ignore"):
        return values["V_drum"] / values["V"]


RATIO = Observable(NAME, "v_ratio", "1", "1", "f8", None, None, True,
                   "V_drum / V, the drum-frame share of the global speed", blocks=True,
                   added=True, derive=_ratio)


def _expected(rec) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return rec.V_drum / rec.V


@pytest.fixture(scope="module")
def ratio():
    """R registered for this module only (the declaration is back as it was afterwards)."""
    before = run_observables()
    with registered(RATIO) as ob:
        yield ob
    assert run_observables() == before and NAME not in OBSERVABLES


@pytest.fixture(scope="module")
def cfg() -> Config:
    return Config.from_dict(SMALL_ENSEMBLE)


@pytest.fixture(scope="module")
def files(ratio, cfg, tmp_path_factory):
    """One 4-run binned ensemble file, two 2-run chunks of the same ensemble and their merge."""
    d = tmp_path_factory.mktemp("registry")
    kw = dict(scheduler="serial", progress=False, bin_s=BIN_S)
    run_ensemble("pair", cfg, SEED, 4, d / "one.h5", **kw)
    run_ensemble("pair", cfg, SEED, 2, d / "a.h5", first=0, **kw)
    run_ensemble("pair", cfg, SEED, 2, d / "b.h5", first=2, **kw)
    assert cli_main(["ensemble", "merge", str(d / "a.h5"), str(d / "b.h5"),
                     "--out", str(d / "merged.h5")]) == 0
    return d


def test_the_registered_observable_is_declared_everywhere(ratio):
    assert run_observables()[-1] is ratio and BY_NAME[NAME] is ratio
    assert NAME in OBSERVABLES and NAME in BIN_OBSERVABLES and NAME in MISSING_ALLOWED
    assert Recording.empty(3).v_ratio.shape == (3,)


def test_a_recording_from_before_the_registration_joins_with_nan(ratio):
    unregister(NAME)
    try:
        old = Recording.empty(2)
    finally:
        register(RATIO)
    new = Recording.empty(3)
    new.v_ratio[:] = 2.0
    both = Recording.concatenate([old, new])
    assert np.isnan(both.v_ratio[:2]).all() and (both.v_ratio[2:] == 2.0).all()


def test_registration_refuses_clashes_and_kernel_observables(ratio):
    with pytest.raises(ValueError, match="already declared"):
        register(RATIO)
    kernel = Observable("E", "e", "1", "1", "f8", "speed", None, False, "kernel", added=True)
    with pytest.raises(ValueError, match="derived observable"):
        register(kernel)
    with pytest.raises(KeyError):
        unregister("no_such_observable")


def test_recorded_in_the_recording_and_the_run_file(ratio, cfg, tmp_path):
    CALLS.clear()
    result = run_single("pair", cfg, SEED, 0)
    assert CALLS and all(len(shape) == 1 for shape in CALLS)  # one vectorised call per chunk
    for name, rec in result.records.items():
        assert rec.v_ratio.shape == rec.V.shape and np.isfinite(rec.v_ratio).any()
        np.testing.assert_array_equal(rec.v_ratio, _expected(rec), err_msg=name)
    path = tmp_path / "run.h5"
    write_run(path, cfg, result.records, SEED)
    for name, rec in result.records.items():
        stored = read_record(path, name)
        np.testing.assert_array_equal(stored[NAME], rec.v_ratio)
        np.testing.assert_array_equal(stored["V"], rec.V)
    with h5py.File(path, "r") as f:
        assert f["onset"][NAME].attrs["units"] == "1"


def _binned_runs(cfg, runs, name):
    """(runs, bins) bin averages of R computed here from each run's recorded V and V_drum."""
    steps = int(round(BIN_S / cfg.model.dt))
    return np.stack([block_means(_expected(run_single("pair", cfg, SEED, i).records[name]), steps)
                     for i in range(runs)])


def test_binned_with_its_unit_and_analysed(files, cfg):
    with h5py.File(files / "one.h5", "r") as f:
        for name in ("onset", "decay"):
            g = f[name]
            assert g[f"{NAME}_mean"].attrs["units"] == "1"
            assert g[f"{NAME}_var"].attrs["units"] == "1"
            assert f"{NAME}_count" in g and NAME in g["blocks"]
    ens = read_ensemble(files / "one.h5")
    for name in ("onset", "decay"):
        rec = ens.records[name] if hasattr(ens, "records") else ens[name]
        got = rec.extra[NAME]
        expected = _binned_runs(cfg, 4, name)
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(expected, axis=0)
        count = np.isfinite(expected).sum(axis=0)
        np.testing.assert_array_equal(got["count"], count)
        np.testing.assert_allclose(got["mean"], mean, rtol=1e-12, atol=0, equal_nan=True)
        assert rec.blocks[NAME].shape[0] == 4


def test_merged_across_chunks_as_the_one_file_ensemble(files):
    with h5py.File(files / "one.h5", "r") as fa, h5py.File(files / "merged.h5", "r") as fb:
        assert list(fa.attrs["runs_done"]) == list(fb.attrs["runs_done"])
        for name in ("onset", "decay"):
            for key in (f"{NAME}_mean", f"{NAME}_var", f"{NAME}_m2", f"{NAME}_count",
                        f"blocks/{NAME}", "V_mean", "lambda_mean"):
                assert key in fa[name] and key in fb[name], f"{name}/{key}"
                x, y = fa[name][key][()], fb[name][key][()]
                if x.dtype.kind == "f":
                    np.testing.assert_allclose(x, y, rtol=1e-12, atol=0, equal_nan=True,
                                               err_msg=f"{name}/{key}")
                else:
                    assert np.array_equal(x, y), f"{name}/{key}"


def test_a_file_written_with_it_still_reads_without_it(files):
    """After unregistering, the file that holds R reads (the observable is just not listed)."""
    unregister(NAME)
    try:
        ens = read_ensemble(files / "merged.h5")
        assert ens is not None
    finally:
        register(RATIO)
