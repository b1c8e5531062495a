"""Faults and bad input (issue 21 items 2-5, docs/reliability.md): merges that cannot double
count, one writer per ensemble file, a checksum on every dataset, and faults (disk full,
read-only or vanished files, killed clients and workers) that end in one line with nothing lost.

Every ensemble is the tiny drum of tests/test_ensemble.py (60 disks, 0.1 s records, a pair run
~0.1-0.3 s).  "Nothing lost" is checked bitwise: every dataset of a file finished after a
fault equals, byte for byte, the same ensemble computed without one (same batch order, so the
same floating-point sums).  The file-system faults are real where the test runs as root (a
small tmpfs: a full disk, a remount read-only); elsewhere they are skipped.
"""
from __future__ import annotations

import errno
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from granchaos.cli import main as cli_main
from granchaos.config import Config
from granchaos.ensemble import run_ensemble
from granchaos.ensemble_file import read_ensemble
from granchaos.errors import GranchaosError
from granchaos.filelock import OutputLock, lock_path
from granchaos.integrity import check_file, rewrite_with_checksums

SMALL = {
    "model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
    "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0},
    "protocol": {"equilibration_angle": 1.0, "onset_duration": 0.1, "decay_rotating": 0.05,
                 "decay_total": 0.1, "block": 0.01},
}
SEED = 11
RUNS = 10
PROVENANCE_ATTRS = {"created", "sessions", "command", "git_commit", "package_version", "inputs"}


def ens(argv):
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
def reference(cfg, tmp_path_factory) -> Path:
    """RUNS pair runs, serial, one run per batch, a checkpoint after each: the uninterrupted
    ensemble every faulted one must equal bit for bit."""
    out = tmp_path_factory.mktemp("ref") / "ref.h5"
    run_ensemble("pair", cfg, SEED, RUNS, out, scheduler="serial", batch_size=1,
                 checkpoint_every=0, progress=False)
    return out


def serial(cfg, out, runs=RUNS, **kw):
    kw.setdefault("batch_size", 1)
    kw.setdefault("checkpoint_every", 0)
    return run_ensemble("pair", cfg, SEED, runs, out, scheduler="serial", progress=False, **kw)


def assert_bitwise_same(a_path, b_path):
    """Every dataset (dtype, shape, bytes) and every non-provenance attribute the same."""
    with h5py.File(a_path, "r") as a, h5py.File(b_path, "r") as b:
        names_a, names_b = [], []
        a.visit(names_a.append)
        b.visit(names_b.append)
        assert sorted(names_a) == sorted(names_b)
        for obj_a, obj_b in [(a, b)] + [(a[n], b[n]) for n in names_a]:
            keys = set(obj_a.attrs) - PROVENANCE_ATTRS
            assert keys == set(obj_b.attrs) - PROVENANCE_ATTRS, obj_a.name
            for k in keys:
                assert np.asarray(obj_a.attrs[k]).tobytes() == np.asarray(obj_b.attrs[k]).tobytes(), \
                    f"{obj_a.name}@{k}"
            if isinstance(obj_a, h5py.Dataset):
                x, y = obj_a[()], obj_b[()]
                assert x.dtype == y.dtype and x.shape == y.shape, obj_a.name
                assert np.asarray(x).tobytes() == np.asarray(y).tobytes(), obj_a.name


def one_line_error(capsys, *needles) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if not ln.startswith("granchaos: ")]  # notes
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# ------------------------------------------------------------------- 2. no double counting

@pytest.fixture(scope="module")
def pieces(cfg, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("pieces")
    a, b = d / "a.h5", d / "b.h5"
    run_ensemble("pair", cfg, SEED, 2, a, scheduler="serial", progress=False)
    run_ensemble("pair", cfg, SEED, 2, b, scheduler="serial", progress=False, first=1)  # 1, 2
    return {"a": a, "b": b}


@pytest.mark.parametrize("how", ["same path", "copy", "symlink", "hard link", "relative path",
                                 "overlapping ranges"])
def test_merge_refuses_any_run_seen_twice(how, pieces, tmp_path, capsys):
    a = pieces["a"]
    if how == "same path":
        second = a
    elif how == "copy":
        second = tmp_path / "copy.h5"
        shutil.copyfile(a, second)
    elif how == "symlink":
        second = tmp_path / "link.h5"
        second.symlink_to(a)
    elif how == "hard link":
        second = tmp_path / "hard.h5"
        os.link(a, second)
    elif how == "relative path":
        second = Path(os.path.relpath(a))
    else:
        second = pieces["b"]  # runs 1, 2 against a's 0, 1
    out = tmp_path / "m.h5"
    assert ens(["merge", str(a), str(second), "--out", str(out)]) == 2
    line = one_line_error(capsys, "counted twice", "runs 1" if how == "overlapping ranges" else "runs 0")
    assert ("(the same file)" in line) == (how in ("same path", "symlink", "hard link", "relative path"))
    assert not out.exists() and not lock_path(out).exists()
    assert not list(tmp_path.glob(".m.h5.tmp-*"))


def test_merge_refuses_a_file_listing_a_run_twice(pieces, cfg, tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    shutil.copyfile(pieces["a"], bad)
    with h5py.File(bad, "r+") as f:
        f.attrs["runs_done"] = np.array([0, 0], np.int64)
    c = tmp_path / "c.h5"
    run_ensemble("pair", cfg, SEED, 1, c, scheduler="serial", progress=False, first=2)
    out = tmp_path / "m.h5"
    assert ens(["merge", str(bad), str(c), "--out", str(out)]) == 2
    one_line_error(capsys, "lists run 0 twice")
    assert not out.exists()


def test_merge_of_disjoint_pieces_still_works(pieces, cfg, tmp_path):
    c = tmp_path / "c.h5"
    run_ensemble("pair", cfg, SEED, 1, c, scheduler="serial", progress=False, first=2)
    out = tmp_path / "m.h5"
    assert ens(["merge", str(pieces["a"]), str(c), "--out", str(out)]) == 0
    assert list(read_ensemble(out).runs_done) == [0, 1, 2]


# -------------------------------------------------------------------- 3. one writer per file

_HOLDER = """
import sys
from granchaos.filelock import OutputLock
lock = OutputLock(sys.argv[1]).acquire()
print("locked", flush=True)
sys.stdin.read()
lock.release()
print("released", flush=True)
"""


def _lock_holder(out: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_client_on_the_same_out_is_refused(config_toml, tmp_path, capsys):
    """A real second process holds the lock of --out: the ensemble client is refused in one
    line naming it and writes nothing; once the holder exits the lock is gone and the same
    command runs."""
    out = tmp_path / "e.h5"
    argv = ["pair", "--runs", "1", "--seed", str(SEED), "--config", str(config_toml),
            "--out", str(out), "--scheduler", "serial", "--quiet"]
    holder = _lock_holder(out)
    try:
        assert ens(argv) == 2
        one_line_error(capsys, "being written by another client", f"pid {holder.pid}")
        assert not out.exists() and lock_path(out).exists()
        assert ens(argv + ["--resume"]) == 2  # --resume is no way around it
        one_line_error(capsys, "being written by another client")
    finally:
        holder.communicate("", timeout=30)
    assert holder.returncode == 0 and not lock_path(out).exists()
    assert ens(argv) == 0
    assert out.exists() and not lock_path(out).exists()  # released on exit


def test_stale_lock_of_a_killed_client_is_named_and_taken_over(config_toml, tmp_path, capsys):
    out = tmp_path / "e.h5"
    holder = _lock_holder(out)
    holder.kill()
    holder.wait(30)
    assert lock_path(out).exists()  # SIGKILL: no chance to remove it; the kernel dropped the lock
    argv = ["pair", "--runs", "1", "--seed", str(SEED), "--config", str(config_toml),
            "--out", str(out), "--scheduler", "serial", "--quiet"]
    assert ens(argv) == 0
    err = capsys.readouterr().err
    assert f"took over the stale lock {lock_path(out)} of pid {holder.pid}" in err
    assert not lock_path(out).exists()


def test_lock_without_record_locks_falls_back_on_the_owner_pid(tmp_path, monkeypatch, capsys):
    """On a file system without record locks (NFS -o nolock, Lustre noflock) lockf fails with
    ENOLCK: a lock file of a dead pid on this host is stale, one of a live pid or of another
    host is refused."""
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "lockf", no_locks)
    out = tmp_path / "e.h5"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = os.uname().nodename
    lock_path(out).write_text(f"pid {dead.pid} on host {host} since 2026-01-01T00:00:00Z\n")
    with OutputLock(out) as lock:
        assert not lock.record_locks and f"pid {dead.pid}" in lock.stale_owner
        assert f"pid {os.getpid()} on host" in lock_path(out).read_text()
    assert not lock_path(out).exists()
    for owner in (f"pid {os.getppid()} on host {host}", "pid 1 on host elsewhere.cluster"):
        lock_path(out).write_text(f"{owner} since 2026-01-01T00:00:00Z\n")
        with pytest.raises(GranchaosError, match="locked by .*remove the lock file"):
            OutputLock(out).acquire()
    assert lock_path(out).read_text().startswith("pid 1 on host elsewhere")  # left alone


def test_concurrent_takers_one_wins(tmp_path):
    """Four processes race for one lock: exactly one holds it at a time (each holder appends
    its pid to a log while holding it; the log never shows two holders overlapping)."""
    out = tmp_path / "e.h5"
    log = tmp_path / "log"
    code = ("import sys, time, os\nfrom granchaos.filelock import OutputLock\n"
            "from granchaos.errors import GranchaosError\n"
            "deadline = time.time() + 60\n"
            "while time.time() < deadline:\n"
            "    try:\n"
            "        lock = OutputLock(sys.argv[1]).acquire()\n"
            "    except GranchaosError:\n"
            "        time.sleep(0.001); continue\n"
            "    with open(sys.argv[2], 'a') as f: f.write(f'in {os.getpid()}\\n')\n"
            "    time.sleep(0.01)\n"
            "    with open(sys.argv[2], 'a') as f: f.write(f'out {os.getpid()}\\n')\n"
            "    lock.release(); break\n")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(out), str(log)]) for _ in range(4)]
    for p in procs:
        assert p.wait(120) == 0
    lines = log.read_text().split()
    events = list(zip(lines[::2], lines[1::2]))
    assert len(events) == 8
    for k in range(0, 8, 2):  # strictly alternating: in A, out A, in B, out B, ...
        assert events[k][0] == "in" and events[k + 1] == ("out", events[k][1])


# ------------------------------------------------------------------------------ 4. integrity

def _flip_byte_in(path: Path, dataset: str, at: int = 3) -> None:
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        info = ds.id.get_chunk_info(0)
        offset, size = info.byte_offset, info.size
    assert at < size
    with open(path, "r+b") as fh:
        fh.seek(offset + at)
        b = fh.read(1)
        fh.seek(offset + at)
        fh.write(bytes([b[0] ^ 0x10]))


def test_every_dataset_of_an_ensemble_file_has_a_checksum(reference):
    rep = check_file(reference)
    assert rep.ok and not rep.unchecked and rep.checksummed >= 20, rep.line()


@pytest.mark.parametrize("dataset", ["onset/lambda_mean", "decay/V_m2", "onset/blocks/lambda",
                                     "snapshots/onset_start/positions"])
def test_one_flipped_byte_is_a_one_line_error_naming_the_dataset(dataset, reference, tmp_path,
                                                                 capsys):
    bad = tmp_path / "bad.h5"
    shutil.copyfile(reference, bad)
    with h5py.File(bad, "r") as f:
        if dataset not in f:
            dataset = next(f"snapshots/{k}/positions" for k in f["snapshots"])
    _flip_byte_in(bad, dataset)
    assert ens(["verify", "--integrity", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"dataset /{dataset} is damaged" in err
    assert ens(["verify", "--integrity", str(reference)]) == 0
    assert "all intact" in capsys.readouterr().out
    other = tmp_path / "m.h5"
    assert ens(["merge", str(bad), str(reference), "--out", str(other)]) == 2  # reading it
    one_line_error(capsys, f"/{dataset}", "damaged")
    assert not other.exists()
    assert ens(["pair", "--runs", str(RUNS + 1), "--seed", str(SEED), "--out", str(bad),
                "--scheduler", "serial", "--resume", "--quiet"]) == 2
    one_line_error(capsys, f"/{dataset}")


def test_checksum_rewrite_keeps_every_value_bitwise(reference, tmp_path, capsys):
    """An 'old' file without checksums (every dataset copied without the filter) is rewritten
    by `ensemble checksum`: every dataset then checksummed, every value and attribute the
    same bytes, and the ensemble reads back identically."""
    old = tmp_path / "old.h5"
    with h5py.File(reference, "r") as src, h5py.File(old, "w") as dst:
        def copy(name, obj):
            if isinstance(obj, h5py.Group):
                g = dst.require_group(name)
            else:
                g = dst.create_dataset(name, data=obj[()])
            for k in obj.attrs:
                g.attrs.create(k, obj.attrs[k], dtype=obj.attrs.get_id(k).dtype)
        for k in src.attrs:
            dst.attrs.create(k, src.attrs[k], dtype=src.attrs.get_id(k).dtype)
        src.visititems(copy)
    rep = check_file(old)
    assert rep.ok and rep.checksummed == 0 and rep.unchecked
    new = tmp_path / "new.h5"
    assert ens(["checksum", str(old), "--out", str(new)]) == 0
    assert "bitwise" in capsys.readouterr().out
    rep = check_file(new)
    assert rep.ok and not rep.unchecked
    assert_bitwise_same(old, new)
    assert_bitwise_same(reference, new)
    assert ens(["checksum", str(old), "--out", str(new)]) == 2  # never overwrites
    one_line_error(capsys, "exists")


def test_run_and_trajectory_files_carry_checksums(config_toml, tmp_path, capsys):
    run, traj = tmp_path / "r.h5", tmp_path / "t.h5md"
    assert cli_main(["run", "--config", str(config_toml), "--seed", "1", "--duration", "0.02",
                     "--out", str(run), "--trajectory", str(traj), "--every", "0.01",
                     "--quiet"]) == 0
    for path in (run, traj):
        rep = check_file(path)
        assert rep.ok and not rep.unchecked and rep.checksummed >= 5, rep.line()
    with h5py.File(traj, "r") as f:
        assert f["particles/trajectory/position/value"].shape[0] >= 2
    _flip_byte_in(traj, "particles/trajectory/position/value")
    from granchaos.formats.h5md import read_trajectory

    with pytest.raises(GranchaosError, match="dataset /particles/trajectory/position/value is damaged"):
        read_trajectory(traj)


# ------------------------------------------------------------------------------- 5. faults

def test_directory_as_out_is_refused(config_toml, tmp_path, pieces, capsys):
    d = tmp_path / "adir"
    d.mkdir()
    assert ens(["pair", "--runs", "1", "--out", str(d), "--scheduler", "serial", "--quiet"]) == 2
    one_line_error(capsys, "is a directory")
    assert ens(["merge", str(pieces["a"]), str(pieces["b"]), "--out", str(d)]) == 2
    one_line_error(capsys, "is a directory")
    assert list(d.iterdir()) == [] and not lock_path(d).exists()


@pytest.fixture
def small_fs(tmp_path):
    """A fresh 16 MiB tmpfs (root only): a disk that really fills and really turns read-only."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs",
                                            str(mnt)], capture_output=True).returncode:
        pytest.skip("needs root to mount a tmpfs")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(directory: Path) -> Path:
    """Fill the file system of `directory` to the last byte; returns the filler file."""
    filler = directory / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        for size in (1 << 16, 512, 1):  # unbuffered: the kernel says when it is full
            while True:
                try:
                    os.write(fd, b"\0" * size)
                except OSError as exc:
                    assert exc.errno == errno.ENOSPC
                    break
    finally:
        os.close(fd)
    return filler


def test_disk_full_during_a_checkpoint_then_resume(cfg, reference, small_fs):
    out = small_fs / "e.h5"
    state = {}

    def fill_after_two(prog):
        if prog.runs_done == 2 and "filler" not in state:
            state["filler"] = _fill(small_fs)

    with pytest.raises(GranchaosError) as info:
        serial(cfg, out, on_batch=fill_after_two)
    msg = str(info.value)
    assert "\n" not in msg and "No space left on device" in msg and "still holds its last" in msg
    assert "(2 runs)" in msg and "--resume" in msg
    assert list(read_ensemble(out).runs_done) == [0, 1]  # the last checkpoint, intact
    assert not list(small_fs.glob(".e.h5.tmp-*")) and not lock_path(out).exists()
    state["filler"].unlink()
    serial(cfg, out, resume=True)
    assert_bitwise_same(out, reference)


def test_read_only_directory(cfg, config_toml, reference, small_fs, capsys):
    """A new ensemble, and a --resume, in a read-only file system: one line, nothing written,
    the existing file untouched.  (A file system turning read-only mid-ensemble cannot be
    staged here: the kernel refuses to remount while the lock file is open for writing; its
    failure is the same OSError in the checkpoint as the full disk above.)"""
    part = small_fs / "part.h5"
    serial(cfg, part, runs=2)
    before = part.read_bytes()
    subprocess.run(["mount", "-o", "remount,ro", str(small_fs)], check=True)
    try:
        out = small_fs / "e.h5"
        argv = ["pair", "--runs", str(RUNS), "--seed", str(SEED), "--config", str(config_toml),
                "--scheduler", "serial", "--quiet", "--batch-size", "1"]
        assert ens(argv + ["--out", str(out)]) == 2
        one_line_error(capsys, "cannot create its lock file", "Read-only file system")
        assert ens(argv + ["--out", str(part), "--resume"]) == 2
        one_line_error(capsys, "cannot create its lock file", "Read-only file system")
    finally:
        subprocess.run(["mount", "-o", "remount,rw", str(small_fs)], check=True)
    assert sorted(p.name for p in small_fs.iterdir()) == ["part.h5"]
    assert part.read_bytes() == before
    serial(cfg, part, resume=True)
    assert_bitwise_same(part, reference)


def test_file_deleted_under_a_running_ensemble(cfg, reference, tmp_path, capsys):
    out = tmp_path / "e.h5"

    def delete_after_two(prog):
        if prog.runs_done in (2, 4):
            out.unlink()

    serial(cfg, out, on_batch=delete_after_two)
    assert "was deleted while the ensemble ran" in capsys.readouterr().err
    assert_bitwise_same(out, reference)


def _client(config_toml, out, *extra) -> list[str]:
    return [sys.executable, "-m", "granchaos", "ensemble", "pair", "--runs", str(RUNS),
            "--seed", str(SEED), "--config", str(config_toml), "--out", str(out),
            "--scheduler", "serial", "--batch-size", "1", "--checkpoint-every", "0", "--quiet",
            *extra]


def _inode(path: Path):
    try:
        return os.stat(path).st_ino
    except FileNotFoundError:
        return None


def _kill_loop(config_toml, reference, out, n_kills: int, rng: random.Random):
    """Start the client (with --resume once the file exists) and, once it has written a
    checkpoint of its own, kill it 0-0.6 s later with SIGTERM or SIGKILL (alternately), n_kills
    times (so every kill lands mid-ensemble: runs computing, merging or being checkpointed);
    then let it finish: bitwise the uninterrupted result."""
    outcomes = []
    for k in range(n_kills):
        cmd = _client(config_toml, out, *(["--resume"] if out.exists() else []))
        before = _inode(out)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 120  # until its first checkpoint (the file replaced): mid-work
        while _inode(out) == before and proc.poll() is None and time.time() < deadline:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.6))
        sig = (signal.SIGTERM, signal.SIGKILL)[k % 2]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, err
        assert proc.returncode in (0, 130, -sig), err
        outcomes.append((sig.name, proc.returncode,
                         len(read_ensemble(out).runs_done) if out.exists() else 0))
        if out.exists():
            assert check_file(out).ok
    cmd = _client(config_toml, out, *(["--resume"] if out.exists() else []))
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert not list(out.parent.glob(f".{out.name}.tmp-*")) and not lock_path(out).exists()
    assert_bitwise_same(out, reference)
    return outcomes


def test_client_killed_at_random_times_then_resume(config_toml, reference, tmp_path):
    outcomes = _kill_loop(config_toml, reference, tmp_path / "e.h5", 5, random.Random(21))
    print(outcomes)


@pytest.mark.slow
def test_client_killed_twenty_times_then_resume(config_toml, reference, tmp_path):
    _kill_loop(config_toml, reference, tmp_path / "e.h5", 20, random.Random(2021))


class FragileCluster:
    """`dask scheduler` with allowed-failures 0 (a task whose worker dies fails at once with
    KilledWorker) and one `dask worker --no-nanny` at a time, started by :meth:`new_worker`;
    every process in its own session, stopped by PID."""

    def __init__(self, cwd: Path):
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.address = f"tcp://127.0.0.1:{port}"
        env = {**os.environ, "NUMBA_NUM_THREADS": "1",
               "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
        self.common = dict(cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
        self.procs = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port",
                                        str(port), "--no-dashboard"], **self.common)]
        self.worker = self.new_worker()

    def new_worker(self) -> subprocess.Popen:
        from distributed import Client

        p = subprocess.Popen(["dask", "worker", self.address, "--nthreads", "1", "--no-nanny",
                              "--host", "127.0.0.1", "--no-dashboard"], **self.common)
        self.procs.append(p)
        deadline = time.time() + 90
        while True:
            try:
                with Client(self.address, timeout="5s") as c:
                    c.wait_for_workers(1, timeout=max(1, deadline - time.time()))
                break
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(0.3)
        self.worker = p
        return p

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)  # its own session: only what this test started
                p.wait(10)


@pytest.fixture
def fragile_cluster(tmp_path):
    cluster = FragileCluster(tmp_path)
    try:
        yield cluster
    finally:
        cluster.stop()


def test_worker_killed_repeatedly_reaches_the_retry_limit(cfg, reference, fragile_cluster):
    """After the first batch is merged, the worker is SIGKILLed whenever it is running a task,
    and replaced by a fresh one: the batch dies with its worker until the retry limit (Dask's
    allowed-failures 0, then retries=1 resubmission by the client) is reached; the error says
    so in one line and the file keeps every merged run; --resume completes it bitwise."""
    import threading

    from distributed import Client

    cluster = fragile_cluster
    out = reference.parent.parent / f"killed-{os.getpid()}.h5"
    go, stop, kills = threading.Event(), threading.Event(), []

    def killer():
        go.wait()
        with Client(cluster.address, timeout="10s") as c:
            while not stop.is_set():
                if any(c.processing().values()):
                    cluster.worker.kill()
                    cluster.worker.wait(10)
                    kills.append(time.time())
                    if not stop.is_set():
                        cluster.new_worker()
                time.sleep(0.02)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    try:
        with pytest.raises(GranchaosError) as info:
            run_ensemble("pair", cfg, SEED, RUNS, out, scheduler=cluster.address, batch_size=1,
                         in_flight_per_worker=1, checkpoint_every=0, retries=1, progress=False,
                         on_batch=lambda prog: go.set())
    finally:
        go.set()
        stop.set()
        thread.join(120)
    msg = str(info.value)
    assert "\n" not in msg and "retry limit reached" in msg and "KilledWorker" in msg, msg
    assert len(kills) >= 2
    kept = read_ensemble(out)
    assert 1 <= kept.runs_done.size < RUNS and f"{kept.runs_done.size} runs merged" in msg
    assert kept.records["onset"].block_V.shape[0] == kept.runs_done.size
    if cluster.worker.poll() is not None:
        cluster.new_worker()
    run_ensemble("pair", cfg, SEED, RUNS, out, scheduler=cluster.address, batch_size=1,
                 in_flight_per_worker=1, checkpoint_every=0, resume=True, progress=False)
    assert_bitwise_same(out, reference)
    print(f"{len(kills)} worker kills; {msg}")
