"""``--slurm``: Dask workers as Slurm jobs (granchaos.slurm), against a one-node Slurm.

The ``slurm`` fixture installs and starts a one-node Slurm with ``scripts/slurm.sh`` (Debian's
slurm-wlm and munge; node = this machine at 127.0.0.1) when the tests run as root -- as in CI --
and stops the daemons it started, by their PIDs, at the end.  Not root and no Slurm: skipped.
After every Slurm test ``squeue`` must be empty (no orphan jobs).

The ensembles are tiny (150 disks, short records; ~1 s a run) so each test takes seconds.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from granchaos.config import Config, ModelParams, ProtocolParams, SettleParams
from granchaos.errors import ConfigError
from granchaos import slurm
from granchaos.slurm import (SlurmError, SlurmOptions, add_slurm_arguments, options_from_args,
                             slurm_cluster, walltime_seconds)

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "slurm.sh"
STATE = Path(os.environ.get("GRANCHAOS_SLURM_STATE", "/var/spool/granchaos-slurm"))
RUNS = 10
SEED = 5


def tiny_config() -> Config:
    return Config(model=ModelParams(n_mobile=150, n_wall=60, period=60.0),
                  settle=SettleParams(hold=0.05, max_time=20.0),
                  protocol=ProtocolParams(equilibration_angle=0.5, onset_duration=0.5,
                                          decay_rotating=0.1, decay_total=0.3, block=0.05))


# ------------------------------------------------------------------------------ no Slurm needed

def test_walltime_forms():
    assert walltime_seconds("01:00:00") == 3600
    assert walltime_seconds("1-02:00:00") == 26 * 3600
    assert walltime_seconds("30:00") == 1800
    assert walltime_seconds("45") == 45 * 60
    with pytest.raises(ConfigError, match="cluster.walltime"):
        walltime_seconds("an hour")


def test_options_validate_and_table(tmp_path):
    with pytest.raises(ConfigError, match="cluster.jobs"):
        SlurmOptions(jobs=0)
    with pytest.raises(ConfigError, match="unknown field cluster.nodes"):
        SlurmOptions.from_table({"nodes": 3})
    with pytest.raises(ConfigError, match="cluster.memory"):
        SlurmOptions(memory="lots")
    cfg = tmp_path / "c.toml"
    cfg.write_text(textwrap.dedent("""
        [model]
        n_mobile = 150
        [cluster]
        partition = "batch"
        jobs = 8
        cores = 4
        walltime = "02:00:00"
        extra_directives = ["--qos=normal"]
        setup = ["module load python"]
    """))
    p = argparse.ArgumentParser()
    add_slurm_arguments(p)
    args = p.parse_args(["--slurm", "--slurm-jobs", "3", "--slurm-directive=--constraint=cpu"])
    opts = options_from_args(args, cfg)
    assert (opts.partition, opts.jobs, opts.cores, opts.walltime) == ("batch", 3, 4, "02:00:00")
    assert opts.extra_directives == ["--qos=normal", "--constraint=cpu"]
    assert opts.setup == ["module load python"]
    assert opts.job_memory == "4GB"
    # the physics config ignores the [cluster] table
    from granchaos.config import load_config
    assert load_config(cfg).model.n_mobile == 150


def test_no_sbatch_is_one_line(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(SlurmError) as err:
        with slurm_cluster(SlurmOptions(partition="debug")):
            pass
    msg = str(err.value)
    assert "\n" not in msg and "sbatch" in msg and "not found on PATH" in msg


def test_cli_no_sbatch_exit_2(tmp_path):
    env = dict(os.environ, PATH=f"{tmp_path}:{os.path.dirname(sys.executable)}")
    env.pop("PYTHONPATH", None)
    r = subprocess.run([sys.executable, "-m", "granchaos", "ensemble", "pair", "--runs", "2",
                        "--out", str(tmp_path / "e.h5"), "--slurm", "--quiet"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --slurm needs the Slurm commands")


def test_local_nodes_detection():
    assert slurm.nodes_are_local([("vm", "127.0.0.1")])
    assert slurm.nodes_are_local([("n1", "localhost")])
    assert not slurm.nodes_are_local([("n1", "203.0.113.7")])


# ------------------------------------------------------------------------- one-node Slurm

def _slurm_answers() -> bool:
    if shutil.which("sinfo") is None:
        return False
    r = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True, timeout=20)
    return r.returncode == 0 and r.stdout.strip().startswith(("idle", "mix", "alloc"))


def _alive_pids() -> list[int]:
    pids = []
    with_file = STATE / "pids"
    if with_file.exists():
        for line in with_file.read_text().splitlines():
            bits = line.split()
            if len(bits) == 2:
                try:
                    os.kill(int(bits[1]), 0)
                    pids.append(int(bits[1]))
                except (OSError, ValueError):
                    pass
    return pids


@pytest.fixture(scope="session")
def slurm_up():
    """A one-node Slurm: started here (root) and stopped by its PIDs afterwards, or one that
    already runs (left running)."""
    running = _slurm_answers()
    if not running and os.geteuid() != 0:
        if shutil.which("slurmctld") is None:
            pytest.skip("no Slurm here and not root (scripts/slurm.sh install needs root)")
        pytest.skip("Slurm is installed but not running; start it as root: scripts/slurm.sh start")
    try:
        import dask_jobqueue  # noqa: F401
    except ImportError:
        pytest.fail("dask-jobqueue is not installed: pip install -e '.[test,slurm]'")
    if running:
        yield "debug"
        return
    subprocess.run(["bash", str(SCRIPT), "install"], check=True, timeout=900)
    subprocess.run(["bash", str(SCRIPT), "start"], check=True, timeout=180)
    started = _alive_pids()
    assert started, "scripts/slurm.sh start recorded no daemon PIDs"
    try:
        yield "debug"
    finally:
        subprocess.run(["bash", str(SCRIPT), "stop"], check=False, timeout=60)
        for pid in started:
            with pytest.raises(OSError):
                os.kill(pid, 0)


def _squeue_all() -> list[str]:
    r = subprocess.run(["squeue", "-h", "-o", "%i %j %T"], capture_output=True, text=True,
                       timeout=30)
    return [ln for ln in r.stdout.splitlines() if ln.strip()]


@pytest.fixture
def partition(slurm_up):
    """The test partition; after the test, squeue must be empty (no orphan worker jobs)."""
    yield slurm_up
    left = _squeue_all()
    t0 = time.monotonic()
    while left and time.monotonic() - t0 < 30:
        time.sleep(0.5)
        left = _squeue_all()
    assert not left, f"jobs left in squeue: {left}"


def opts_for(partition, tmp_path, **kw) -> SlurmOptions:
    base = dict(partition=partition, jobs=2, cores=1, memory="1GB", walltime="00:30:00",
                timeout=120.0, poll=0.5, log_directory=str(tmp_path / "slurm-logs"))
    base.update(kw)
    return SlurmOptions(**base)


def test_partition_missing(partition, tmp_path):
    with pytest.raises(SlurmError, match=r"partition 'nope' does not exist \(sinfo lists: debug"):
        with slurm_cluster(opts_for("nope", tmp_path)):
            pass


def test_no_worker_within_timeout(partition, tmp_path):
    t0 = time.monotonic()
    with pytest.raises(SlurmError) as err:
        with slurm_cluster(opts_for(partition, tmp_path, jobs=1, timeout=3.0,
                                    extra_directives=["--begin=now+3600"])):
            pass
    msg = str(err.value)
    assert "\n" not in msg
    # the message states the time actually waited: the 3 s timeout plus polling delays
    waited = re.search(r"no Slurm worker job started within (\d+) s", msg)
    assert waited and 3 <= int(waited.group(1)) <= 30 and "PENDING (BeginTime)" in msg, msg
    assert time.monotonic() - t0 < 60


def test_sbatch_rejects_request(partition, tmp_path):
    with pytest.raises(SlurmError, match="sbatch failed: .*[Mm]emory"):
        with slurm_cluster(opts_for(partition, tmp_path, jobs=1, memory="100000GB")):
            pass


def test_jobs_that_never_connect(partition, tmp_path):
    with pytest.raises(SlurmError) as err:
        with slurm_cluster(opts_for(partition, tmp_path, jobs=1, timeout=90.0,
                                    setup=["echo broken setup >&2", "exit 3"])):
            pass
    msg = str(err.value)
    assert "ended before their Dask worker connected" in msg and "broken setup" in msg, msg


def test_error_in_block_cancels_jobs(partition, tmp_path):
    with pytest.raises(RuntimeError, match="boom"):
        with slurm_cluster(opts_for(partition, tmp_path)) as s:
            assert len(s.submitted) == 2
            assert s.address.startswith("tcp://127.0.0.1:")
            raise RuntimeError("boom")


# ------------------------------------------------------------------ ensembles on Slurm workers

def _read(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        out["runs_done"] = np.sort(f.attrs["runs_done"])
        out["runs_failed"] = f.attrs["runs_failed"]
        out["snapshot_index"] = int(f["snapshots"].attrs["run_index"])
        out["snapshot"] = f["snapshots/avalanche/positions"][()]
        for rec in ("onset", "decay"):
            g = f[rec]
            for key in g:
                if isinstance(g[key], h5py.Dataset):
                    out[f"{rec}/{key}"] = g[key][()]
            order = np.argsort(g["blocks/run_index"][()])
            out[f"{rec}/blocks/run_index"] = g["blocks/run_index"][()][order]
            for q in ("lambda", "V"):
                out[f"{rec}/blocks/{q}"] = g[f"blocks/{q}"][()][order]
    return out


def assert_same_ensemble(a: Path, b: Path) -> None:
    """Everything stored equal bitwise: per-run quantities and the per-step statistics, which the
    ensemble merges in submission order whatever the schedule (same batch size here), and which
    a resume continues from the stored count, mean and M2."""
    x, y = _read(a), _read(b)
    assert x.keys() == y.keys()
    np.testing.assert_array_equal(x["runs_done"], np.arange(RUNS))
    for key in x:
        if isinstance(x[key], np.ndarray):
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)
        else:
            assert x[key] == y[key], key


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """The same ensemble on the local default (a LocalCluster, one worker per core)."""
    from granchaos.ensemble import run_ensemble

    out = tmp_path_factory.mktemp("ref") / "ref.h5"
    prog = run_ensemble("pair", tiny_config(), SEED, RUNS, out, batch_size=1, progress=False)
    assert prog.runs_done == RUNS and not prog.interrupted
    return out


def test_pair_ensemble_on_two_slurm_jobs_equals_local(partition, tmp_path, reference):
    from granchaos.ensemble import run_ensemble

    out = tmp_path / "slurm.h5"
    with slurm_cluster(opts_for(partition, tmp_path, jobs=2)) as s:
        prog = run_ensemble("pair", tiny_config(), SEED, RUNS, out, scheduler=s.address,
                            batch_size=1, progress=False)
        assert len(s.submitted) == 2 and not s.replaced
    assert prog.runs_done == RUNS and prog.runs_new == RUNS and not prog.interrupted
    assert_same_ensemble(out, reference)


def _running_job(session) -> str:
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        jobs = slurm.squeue_jobs(session.job_name) or {}
        running = sorted(j for j, (st, _) in jobs.items() if st == "RUNNING")
        if running:
            return running[0]
        time.sleep(0.2)
    raise AssertionError("no RUNNING worker job to cancel")


def test_scancel_one_worker_mid_ensemble(partition, tmp_path, reference):
    from granchaos.ensemble import run_ensemble

    out = tmp_path / "scancel.h5"
    killed = []
    with slurm_cluster(opts_for(partition, tmp_path, jobs=2)) as s:

        def on_batch(prog):
            if prog.batches == 2 and not killed:
                job = _running_job(s)
                subprocess.run(["scancel", job], check=True, timeout=30)
                killed.append(job)
                t0 = time.monotonic()  # let the watcher see it and submit the replacement
                while job not in s.replaced and time.monotonic() - t0 < 30:
                    time.sleep(0.1)

        prog = run_ensemble("pair", tiny_config(), SEED, RUNS, out, scheduler=s.address,
                            batch_size=1, progress=False, on_batch=on_batch)
        assert killed and killed[0] in s.replaced, (killed, s.replaced)
        assert len(s.submitted) >= 3  # the two first jobs and the replacement
    assert prog.runs_done == RUNS and prog.runs_new == RUNS and not prog.interrupted
    assert_same_ensemble(out, reference)


def test_resume_across_cluster_restart(partition, tmp_path, reference):
    from granchaos.ensemble import run_ensemble

    out = tmp_path / "resume.h5"
    with slurm_cluster(opts_for(partition, tmp_path, jobs=2)) as s:
        first = run_ensemble("pair", tiny_config(), SEED, RUNS, out, scheduler=s.address,
                             batch_size=1, progress=False, max_batches=3)
    assert first.interrupted and 3 <= first.runs_done < RUNS
    assert not _squeue_all()
    with slurm_cluster(opts_for(partition, tmp_path, jobs=2)) as s:
        second = run_ensemble("pair", tiny_config(), SEED, RUNS, out, scheduler=s.address,
                              batch_size=1, progress=False, resume=True)
    assert not second.interrupted and second.runs_done == RUNS
    assert first.runs_done + second.runs_new == RUNS  # no run repeated
    assert_same_ensemble(out, reference)


CTRL_C_SCRIPT = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_slurm import tiny_config, opts_for, SEED
from granchaos.slurm import slurm_cluster
from granchaos.ensemble import run_ensemble

tmp = Path({tmp!r})
def on_batch(prog):
    (tmp / "started").write_text(str(prog.batches))
with slurm_cluster(opts_for({partition!r}, tmp, jobs=2)) as s:
    (tmp / "job_name").write_text(s.job_name)
    prog = run_ensemble("pair", tiny_config(), SEED, 200, tmp / "e.h5", scheduler=s.address,
                        batch_size=1, progress=False, on_batch=on_batch)
print("interrupted" if prog.interrupted else "done", prog.runs_done)
"""


def test_ctrl_c_cancels_every_job(partition, tmp_path):
    script = tmp_path / "ctrl_c.py"
    script.write_text(CTRL_C_SCRIPT.format(tests=str(Path(__file__).parent), tmp=str(tmp_path),
                                           partition=partition))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not (tmp_path / "started").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 120, "the ensemble did not start"
            time.sleep(0.2)
        job_name = (tmp_path / "job_name").read_text()
        assert slurm.squeue_jobs(job_name)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert out.split()[0] == "interrupted", out
    assert slurm.squeue_jobs(job_name) == {}
    # the checkpoint is valid and resumable
    with h5py.File(tmp_path / "e.h5", "r") as f:
        assert 1 <= len(f.attrs["runs_done"]) < 200


def test_ctrl_c_while_waiting_for_workers(partition, tmp_path):
    """Ctrl-C before any worker connected (the jobs held by --begin): exit 130, one line, no job
    left.  (dask_jobqueue's import replaces the SIGINT handler by sys.exit(); slurm.py undoes it.)"""
    cfg = tmp_path / "c.toml"
    cfg.write_text('[cluster]\npartition = "%s"\njobs = 2\nwalltime = "00:10:00"\n' % partition)
    cmd = [sys.executable, "-m", "granchaos", "ensemble", "pair", "--runs", "4", "--config", str(cfg),
           "--out", str(tmp_path / "e.h5"), "--slurm", "--slurm-directive=--begin=now+3600",
           "--slurm-log-dir", str(tmp_path / "logs"), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while len(_squeue_all()) < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 60, "no job was submitted"
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (out, err)
    assert err.strip().splitlines() == ["error: interrupted"]
    assert not _squeue_all()


@pytest.mark.slow
def test_walltime_retirement_replaces_jobs(partition, tmp_path):
    """Workers retire a margin before their walltime (--lifetime), their jobs end and are
    replaced; the ensemble completes with every run once.  (~2-3 min: run with -m slow.)"""
    from granchaos.ensemble import run_ensemble

    runs = 300  # ~100 s on two workers: beyond the 63 s lifetime
    out = tmp_path / "wall.h5"
    with slurm_cluster(opts_for(partition, tmp_path, jobs=2, walltime="00:01:10")) as s:
        prog = run_ensemble("pair", tiny_config(), SEED, runs, out, scheduler=s.address,
                            batch_size=1, progress=False)
        assert len(s.replaced) >= 2, s.replaced
    assert prog.runs_done == runs and not prog.interrupted
    with h5py.File(out, "r") as f:
        np.testing.assert_array_equal(np.sort(f.attrs["runs_done"]), np.arange(runs))
