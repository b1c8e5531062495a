"""Ensembles: exact merging, reproducible single runs, a real Dask deployment, faults, protocol facts.

Every test uses a tiny drum (60 disks, 40 wall disks, T = 36 s so 1 degree = 0.1 s) and records of
0.1 s; a run takes ~0.1-0.3 s.  The distributed tests start a real `dask scheduler` and two
`dask worker` processes on 127.0.0.1 (free ports, no dashboard) and stop them by PID.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from granchaos.config import Config
from granchaos.errors import GranchaosError
from granchaos.cli import add_ensemble_commands, main as cli_main
from granchaos.ensemble import (FORMAT, step_quantities, run_batch, run_blocks, run_ensemble, run_seed,
                                run_single)
from granchaos.report import FORMAT as READER_FORMAT, read_ensemble
from granchaos.simulation import Simulation

SMALL = {
    "model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
    "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0},
    "protocol": {"equilibration_angle": 1.0, "onset_duration": 0.1, "decay_rotating": 0.05,
                 "decay_total": 0.1, "block": 0.01},
}
SEED = 11


def main(argv):
    """``granchaos ensemble ARGV``."""
    return cli_main(["ensemble", *argv])


@pytest.fixture(scope="module")
def cfg() -> Config:
    return Config.from_dict(SMALL)


@pytest.fixture(scope="module")
def config_toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "small.toml"
    lines = []
    for section, values in SMALL.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {v!r}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def serial8(cfg, tmp_path_factory) -> Path:
    """The reference: 8 pair runs computed in this process, without Dask."""
    out = tmp_path_factory.mktemp("ref") / "serial8.h5"
    prog = run_ensemble("pair", cfg, SEED, 8, out, scheduler="serial", progress=False)
    assert prog.runs_done == 8 and not prog.interrupted
    return out


# ------------------------------------------------------------------------------------ helpers

def _scale(rec, q):
    mean = getattr(rec, f"{q}_mean")
    var = getattr(rec, f"{q}_var")
    return np.nan_to_num(np.abs(mean)) + np.sqrt(np.nan_to_num(var))


def assert_same_ensemble(a_path, b_path, rtol=1e-12):
    """Same runs, counts and blocks (bitwise, rows sorted by run index); means and variances to
    rtol relative to the size of the samples at each step (|mean| + std)."""
    a, b = read_ensemble(a_path), read_ensemble(b_path)
    assert np.array_equal(a.runs_done, b.runs_done)
    assert (a.kind, a.seed, a.config) == (b.kind, b.seed, b.config)
    assert set(a.records) == set(b.records)
    for name, ra in a.records.items():
        rb = b.records[name]
        assert np.array_equal(ra.t, rb.t)
        assert np.array_equal(ra.count, rb.count) and np.array_equal(ra.lambda_count, rb.lambda_count)
        for q in step_quantities():
            s = _scale(ra, q)
            for stat, tol in (("mean", rtol * s), ("var", rtol * s * s)):
                x, y = getattr(ra, f"{q}_{stat}"), getattr(rb, f"{q}_{stat}")
                assert np.all(np.abs(x - y) <= tol), f"{name}/{q}_{stat}"
        ia, ib = np.argsort(ra.block_run_index), np.argsort(rb.block_run_index)
        assert np.array_equal(ra.block_run_index[ia], rb.block_run_index[ib])
        assert np.array_equal(ra.block_t, rb.block_t)
        assert np.array_equal(ra.block_lambda[ia], rb.block_lambda[ib], equal_nan=True)
        assert np.array_equal(ra.block_V[ia], rb.block_V[ib], equal_nan=True)
    for key, sa in a.snapshots.items():
        assert sa.run_index == b.snapshots[key].run_index
        assert np.array_equal(sa.positions, b.snapshots[key].positions)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # its own session: only what this test started
            proc.wait(5)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A real deployment: `dask scheduler` and two `dask worker --nthreads 1` on loopback."""
    from distributed import Client

    cwd = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    common = dict(cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                  start_new_session=True)
    procs = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **common)]
    try:
        for k in range(2):
            procs.append(subprocess.Popen(["dask", "worker", address, "--nthreads", "1",
                                           "--host", "127.0.0.1", "--no-dashboard",
                                           "--name", f"w{k}"], **common))
        deadline = time.time() + 60
        while True:
            try:
                with Client(address, timeout="5s") as c:
                    c.wait_for_workers(2, timeout=max(1, deadline - time.time()))
                break
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(0.3)
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)


# ------------------------------------------------------------------------------ exact merging

def test_merge_is_exact(cfg, tmp_path):
    """4 runs in one ensemble == merge of 2 + 2 batches == NumPy over the 4 runs one by one."""
    out = tmp_path / "four.h5"
    run_ensemble("pair", cfg, SEED, 4, out, scheduler="serial", batch_size=4, progress=False)
    ens = read_ensemble(out)
    a = run_batch("pair", cfg, SEED, [0, 1])
    a_b = run_batch("pair", cfg, SEED, [2, 3])
    results = [run_single("pair", cfg, SEED, i) for i in range(4)]
    for name, rec in ens.records.items():
        part = a.records[name]
        part.merge(a_b.records[name])
        for q, (attr, _, _) in step_quantities().items():
            x = np.stack([getattr(r.records[name], attr) for r in results]).astype(np.float64)
            mean, var = np.mean(x, axis=0), np.var(x, axis=0)
            s = np.abs(mean) + np.sqrt(var)
            for got in (getattr(rec, f"{q}_mean"), part.stats[q].mean_or_nan()):
                assert np.all(np.abs(got - mean) <= 1e-12 * s), (name, q)
            for got in (getattr(rec, f"{q}_var"), part.stats[q].variance(ddof=0)):
                assert np.all(np.abs(got - var) <= 1e-12 * s * s), (name, q)
        assert np.all(rec.count == 4) and np.array_equal(rec.lambda_count,
                                                         np.isfinite(x).sum(axis=0) * 0 + 4)
        assert np.array_equal(np.sort(part.block_run_index), [0, 1, 2, 3])


def test_file_layout_follows_the_format_doc(serial8, cfg):
    assert FORMAT == READER_FORMAT
    with h5py.File(serial8, "r") as f:
        assert f.attrs["format"] == FORMAT and f.attrs["kind"] == "pair"
        assert f.attrs["config"] == cfg.to_json() and int(f.attrs["seed"]) == SEED
        assert np.array_equal(f.attrs["runs_done"], np.arange(8)) and f.attrs["n_runs_requested"] == 8
        for key in ("package_version", "git_commit", "created"):
            assert f.attrs[key]
        for name in ("onset", "decay"):
            g = f[name]
            assert g.attrs["dt"] == cfg.model.dt and g.attrs["t0"] == g["t"][0]
            assert g["count"].dtype == np.int64 and g["lambda_count"].dtype == np.int64
            assert g["blocks/lambda"].shape == (8, 10) and g["blocks/V"].attrs["units"] == "m/s"
        assert f["decay"].attrs["stop_time"] == cfg.protocol.decay_rotating
        assert "stop_time" not in f["onset"].attrs
        assert set(f["snapshots"]) == {"settled", "avalanche"}
        assert f["snapshots/avalanche"].attrs["time"] == cfg.protocol.decay_rotating
    ens = read_ensemble(serial8)  # the report's reader accepts it
    assert ens.records["onset"].n_runs == 8 and ens.snapshots["settled"].run_index == 0


def test_run_alone_equals_its_contribution(serial8, cfg):
    """Run i recomputed alone reproduces its stored blocks bit for bit (and run 0 its snapshots)."""
    ens = read_ensemble(serial8)
    for i in (0, 5):
        alone = run_blocks(run_single("pair", cfg, SEED, i), cfg)
        for name, rec in ens.records.items():
            row = int(np.nonzero(rec.block_run_index == i)[0][0])
            assert np.array_equal(alone[name]["t"], rec.block_t)
            assert np.array_equal(alone[name]["lambda"], rec.block_lambda[row], equal_nan=True)
            assert np.array_equal(alone[name]["V"], rec.block_V[row], equal_nan=True)
    first = run_single("pair", cfg, SEED, 0)
    assert np.array_equal(first.snapshots["settled"]["positions"], ens.snapshots["settled"].positions)
    assert np.array_equal(first.snapshots["avalanche"]["velocities"], ens.snapshots["avalanche"].velocities)
    # the seed of run i is child i of SeedSequence(S), and it does not depend on other runs
    assert run_seed(SEED, 5).spawn_key == (5,) and run_seed(SEED, 5).entropy == SEED
    single = run_batch("pair", cfg, SEED, [5]).records["onset"].stats["V"]
    assert np.array_equal(single.mean, run_single("pair", cfg, SEED, 5).records["onset"].V)


# ------------------------------------------------------------------------- distributed engine

def test_distributed_equals_local_default(dask_cluster, serial8, cfg, tmp_path):
    remote, local = tmp_path / "remote.h5", tmp_path / "local.h5"
    prog = run_ensemble("pair", cfg, SEED, 8, remote, scheduler=dask_cluster, batch_size=2,
                        progress=False)
    assert prog.runs_done == 8 and prog.threads == 2 and "127.0.0.1" in prog.engine
    prog = run_ensemble("pair", cfg, SEED, 8, local, progress=False)  # the default LocalCluster
    assert prog.runs_done == 8 and prog.engine.startswith("LocalCluster")
    assert_same_ensemble(remote, local)
    assert_same_ensemble(remote, serial8)


def test_killed_worker_loses_only_its_batch(dask_cluster, serial8, cfg, tmp_path):
    """SIGKILL a worker process while it runs a batch, after another batch has been merged."""
    import threading

    from distributed import Client

    killed, merged, stop = [], threading.Event(), threading.Event()
    with Client(dask_cluster, timeout="10s") as c:
        c.wait_for_workers(2, timeout=60)
        pids = c.run(os.getpid)

        def killer():
            merged.wait(60)
            while not stop.is_set():
                busy = c.processing()
                victims = [w for w in pids if busy.get(w)]
                if victims:
                    os.kill(pids[victims[0]], signal.SIGKILL)  # a worker of our `dask worker`
                    killed.append(len(busy[victims[0]]))
                    return
                time.sleep(0.005)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        out = tmp_path / "killed.h5"
        try:
            prog = run_ensemble("pair", cfg, SEED, 8, out, scheduler=dask_cluster, batch_size=1,
                                progress=False, on_batch=lambda p: merged.set())
        finally:
            stop.set()
            thread.join(10)
    assert killed and killed[0] >= 1  # it died holding at least one batch
    assert prog.runs_done == 8 and not prog.interrupted
    ens = read_ensemble(out)
    assert np.array_equal(ens.runs_done, np.arange(8))
    assert ens.records["onset"].count.max() == 8 and ens.records["decay"].block_V.shape[0] == 8
    assert_same_ensemble(out, serial8)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupted_client_then_resume(sig, dask_cluster, serial8, config_toml, tmp_path):
    """The CLI stopped mid-ensemble (Ctrl-C: clean stop; SIGKILL: no chance to clean up) leaves a
    valid file; --resume completes it, repeating no run, equal to the uninterrupted ensemble."""
    out = tmp_path / "stopped.h5"
    cmd = [sys.executable, "-m", "granchaos", "ensemble", "pair", "--runs", "8", "--seed", str(SEED),
           "--out", str(out), "--config", str(config_toml), "--scheduler", dask_cluster,
           "--batch-size", "1", "--in-flight", "1", "--checkpoint-every", "0", "--quiet"]
    # The first checkpoint is written when batch 0 is merged (batches are merged in order); if
    # run 0 happens to be the slowest, that checkpoint already holds all 8 runs and the signal
    # comes too late to interrupt anything.  Such an attempt is repeated on a fresh file.
    for _attempt in range(4):
        out.unlink(missing_ok=True)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.time() + 60
            while not out.exists() and proc.poll() is None and time.time() < deadline:
                time.sleep(0.02)
            proc.send_signal(sig)
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            _stop(proc)
        finished_first = (proc.returncode == 0 and out.exists()
                          and read_ensemble(out).runs_done.size == 8)
        if not finished_first:
            break
    assert not finished_first, "the ensemble finished before the signal in 4 attempts"
    if sig == signal.SIGINT:
        assert proc.returncode == 130, stderr
        assert "--resume" in stderr and "interrupted" in stdout
    else:
        assert proc.returncode == -signal.SIGKILL
    partial = read_ensemble(out)  # a valid, consistent file
    done = partial.runs_done.size
    assert 1 <= done < 8
    assert partial.records["onset"].count.max() == done == partial.records["onset"].block_V.shape[0]
    again = subprocess.run(cmd[:-1] + ["--resume", "--quiet"], capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stderr
    assert "8 of 8 runs" in again.stdout and f"({8 - done} this session)" in again.stdout
    assert not list(tmp_path.glob(".stopped.h5.tmp-*"))  # no temporary checkpoint left over
    assert_same_ensemble(out, serial8)


def test_programmatic_stop_then_resume(serial8, cfg, tmp_path):
    out = tmp_path / "stopped.h5"
    prog = run_ensemble("pair", cfg, SEED, 8, out, scheduler="serial", batch_size=3,
                        max_batches=1, progress=False)
    assert prog.interrupted and prog.runs_done == 3
    assert np.array_equal(read_ensemble(out).runs_done, [0, 1, 2])
    prog = run_ensemble("pair", cfg, SEED, 8, out, scheduler="serial", batch_size=2,
                        resume=True, progress=False)
    assert not prog.interrupted and prog.runs_new == 5 and prog.runs_done == 8
    assert_same_ensemble(out, serial8)
    prog = run_ensemble("pair", cfg, SEED, 8, out, scheduler="serial", resume=True, progress=False)
    assert prog.runs_new == 0  # nothing is repeated
    assert_same_ensemble(out, serial8)


def test_refusals_are_one_line_errors(serial8, cfg, tmp_path, capsys):
    with pytest.raises(GranchaosError, match="exists; pass --resume"):
        run_ensemble("pair", cfg, SEED, 8, serial8, scheduler="serial", progress=False)
    with pytest.raises(GranchaosError, match="--seed 11, not 12"):
        run_ensemble("pair", cfg, 12, 8, serial8, resume=True, scheduler="serial")
    with pytest.raises(GranchaosError, match="pair ensemble, not onset"):
        run_ensemble("onset", cfg, SEED, 8, serial8, resume=True, scheduler="serial")
    other = Config.from_dict({**SMALL, "model": {**SMALL["model"], "n_mobile": 62}})
    with pytest.raises(GranchaosError, match=r"model.n_mobile = 60 in the file, 62 now"):
        run_ensemble("pair", other, SEED, 8, serial8, resume=True, scheduler="serial")
    assert main(["pair", "--runs", "2", "--out", str(serial8), "--scheduler", "serial"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_cli_registration():
    import argparse

    parser = argparse.ArgumentParser()
    add_ensemble_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["ensemble", "decay", "--runs", "70000", "--seed", "3", "--out", "x.h5",
                              "--scheduler", "tcp://h:8786", "--resume", "--batch-size", "8"])
    assert (args.kind, args.runs, args.seed, args.scheduler, args.resume, args.batch_size) == \
        ("decay", 70000, 3, "tcp://h:8786", True, 8)
    assert callable(args.func)


# ---------------------------------------------------------------------------- protocol facts

@pytest.fixture
def run_log(monkeypatch):
    """Record, for every Simulation.run call: desc, rotating, drum angle before/after, sim."""
    log = []
    original = Simulation.run

    def run(self, *a, **k):
        before = self.angle_deg
        rec = original(self, *a, **k)
        log.append({"desc": k.get("desc"), "rotating": k.get("rotating"), "before": before,
                    "after": self.angle_deg, "wall_vel": self.state.vel[self.state.n_mobile:].copy()})
        return rec
    monkeypatch.setattr(Simulation, "run", run)
    return log


def test_onset_starts_after_exactly_one_degree(cfg, run_log):
    result = run_single("onset", cfg, SEED, 1)
    onset = [e for e in run_log if e["desc"] == "onset"]
    assert len(onset) == 1 and onset[0]["rotating"]
    assert abs(abs(onset[0]["before"]) - 1.0) < 1e-12  # t = 0 of the record: 1 degree turned
    assert result.records["onset"].t[0] == pytest.approx(cfg.model.dt)


def test_decay_walls_at_rest_after_stop_and_V_falls(cfg, run_log):
    result = run_single("decay", cfg, SEED, 2)
    stop = [e for e in run_log if e["desc"] == "decay/stop"]
    assert len(stop) == 1 and stop[0]["rotating"] is False
    assert np.all(stop[0]["wall_vel"] == 0.0) and stop[0]["after"] == stop[0]["before"]
    rec = result.records["decay"]
    n = int(np.searchsorted(rec.t, result.stop_time * (1 + 1e-9)))
    assert n == round(cfg.protocol.decay_rotating / cfg.model.dt)
    assert rec.V[n] < rec.V[n - 1]  # the first step after the stop
    assert rec.V[-n // 5:].mean() < 0.5 * rec.V[n - n // 5:n].mean()


def test_a_run_that_raises_is_recorded_not_fatal(cfg, tmp_path, monkeypatch):
    """A run whose pile does not settle (or that blows up) is left out and named in the file;
    --resume does not retry it (it would fail the same way: the run is deterministic)."""
    import json

    import granchaos.ensemble as E
    from granchaos.errors import SimulationError

    real = E.run_single

    def flaky(kind, config, ensemble_seed, index, progress=False):
        if index == 2:
            raise SimulationError("the pile did not settle within settle.max_time = 10 s")
        return real(kind, config, ensemble_seed, index, progress)

    monkeypatch.setattr(E, "run_single", flaky)
    out = tmp_path / "failed.h5"
    prog = run_ensemble("pair", cfg, SEED, 4, out, scheduler="serial", progress=False)
    assert prog.runs_done == 3 and prog.runs_failed == 1 and "1 failed" in prog.line()
    ens = read_ensemble(out)
    assert np.array_equal(ens.runs_done, [0, 1, 3]) and ens.records["onset"].count.max() == 3
    with h5py.File(out, "r") as f:
        assert "did not settle" in json.loads(f.attrs["runs_failed"])["2"]
    prog = run_ensemble("pair", cfg, SEED, 4, out, scheduler="serial", resume=True, progress=False)
    assert prog.runs_new == 0 and prog.runs_failed == 1


@pytest.mark.parametrize("bin_s", [None, 0.01])
def test_checkpoints_do_not_grow_the_file(cfg, tmp_path, bin_s):
    """Rewriting runs_done and the provenance attributes at every checkpoint reuses their space
    (a 70,000-run ensemble checkpoints thousands of times), per-step and binned files alike."""
    import copy

    from granchaos.ensemble_file import Accumulated, Meta, checkpoint
    from granchaos.formats.run_file import provenance

    res = run_batch("pair", cfg, SEED, [0], bin_s=bin_s)
    out, acc = tmp_path / "grow.h5", Accumulated()
    meta = Meta("pair", cfg, SEED, 1000, bin_s=bin_s)
    sizes = []
    for i in range(60):
        r = copy.deepcopy(res)
        r.indices = [i]
        for part in r.records.values():
            part.block_run_index = [i]
        acc.merge(r)
        checkpoint(out, meta, acc, i > 0, [{"runs": i}], provenance())
        sizes.append(out.stat().st_size)
    assert sizes[-1] - sizes[1] < 40_000, sizes[::10]  # a leak costs >= 4 KiB per checkpoint
    assert read_ensemble(out).records["decay"].block_V.shape == (60, 10)


def test_worker_compiles_after_its_environment_changed_numba_threads():
    """A spawned Dask worker imports numba (through the parent's ``granchaos`` script) before its
    environment is applied; the first kernel it compiles then rereads NUMBA_NUM_THREADS. That
    made every static-friction ensemble fail in its first batch ("Cannot set NUMBA_NUM_THREADS to
    a different value once the threads have been launched"). Replays the sequence in a fresh
    interpreter: import numba, change the variable, prepare the worker, compile a new kernel."""
    code = (
        "import os, numba\n"
        "os.environ['NUMBA_NUM_THREADS'] = str(numba.config.NUMBA_NUM_THREADS + 1)\n"
        "from granchaos.ensemble import _single_numba_thread\n"
        "_single_numba_thread()\n"
        "f = numba.njit(lambda x: x + 1)\n"
        "assert f(1) == 2\n"
        "print(numba.get_num_threads())\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["1"]
