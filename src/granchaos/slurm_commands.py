"""The Slurm command-line tools as `granchaos.slurm` calls them: ``sinfo``, ``squeue`` and
``scancel``, each with a timeout, each failure one `SlurmError` line.

Owns `SlurmError`, the preflight (`preflight`: the commands on PATH, the partition and its
nodes), whether the partition's nodes are this machine (`nodes_are_local`: a one-node test
Slurm), the job states (`ALIVE_STATES`, `squeue_jobs`: {job id: (state, reason)}) and the
cancelling of jobs by id and by name (`cancel_jobs`).  Timeouts in s.  It logs to the
``granchaos.slurm`` logger, the one logger of `granchaos.slurm` and the modules it is built on.
"""
from __future__ import annotations

import contextlib
import getpass
import ipaddress
import logging
import shlex
import shutil
import socket
import subprocess
import time

from .errors import GranchaosError
from .slurm_options import SlurmOptions

log = logging.getLogger("granchaos.slurm")


#: squeue states (``%T``) of a job that is, or will be, a worker.
ALIVE_STATES = frozenset({
    "PENDING", "CONFIGURING", "RUNNING", "SUSPENDED", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED",
    "RESIZING", "SIGNALING", "STAGE_OUT",
})
SLURM_COMMANDS = ("sbatch", "squeue", "scancel", "sinfo")


class SlurmError(GranchaosError, RuntimeError):
    """Slurm cannot run the ensemble: no sbatch, no such partition, no worker started, ..."""


def _run(cmd: list[str], timeout: float = 30.0) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise SlurmError(f"{cmd[0]} not found on PATH") from None
    except subprocess.TimeoutExpired:
        raise SlurmError(f"`{shlex.join(cmd)}` did not answer within {timeout:g} s "
                         "(is slurmctld up?)") from None


def _first_line(text: str) -> str:
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    return lines[0] if lines else ""


def preflight(opts: SlurmOptions) -> list[tuple[str, str]]:
    """Check that Slurm can take the jobs; returns the partition's (node name, node address)
    pairs.  Raises :class:`SlurmError` (one line, saying which check failed)."""
    missing = [c for c in SLURM_COMMANDS if shutil.which(c) is None]
    if missing:
        raise SlurmError(
            f"--slurm needs the Slurm commands {', '.join(SLURM_COMMANDS)}; not found on PATH: "
            f"{', '.join(missing)} (run on a Slurm login node; for a one-node test Slurm: "
            "scripts/slurm.sh install && scripts/slurm.sh start)")
    res = _run(["sinfo", "-h", "-o", "%P"])
    if res.returncode != 0:
        raise SlurmError(f"sinfo failed (is slurmctld up?): {_first_line(res.stderr) or res.returncode}")
    partitions = [p.strip() for p in res.stdout.split() if p.strip()]
    names = [p.rstrip("*") for p in partitions]
    if opts.partition is None:
        if not any(p.endswith("*") for p in partitions):
            raise SlurmError("no Slurm partition given (--slurm-partition or cluster.partition) "
                             f"and the cluster has no default; partitions: {', '.join(names) or 'none'}")
        part = next(p.rstrip("*") for p in partitions if p.endswith("*"))
    else:
        part = opts.partition
        if part not in names:
            raise SlurmError(f"Slurm partition {part!r} does not exist "
                             f"(sinfo lists: {', '.join(names) or 'none'})")
    res = _run(["sinfo", "-h", "-N", "-p", part, "-o", "%N %o"])
    nodes = []
    for line in res.stdout.splitlines():
        bits = line.split()
        if len(bits) == 2:
            nodes.append((bits[0], bits[1]))
    if not nodes:
        raise SlurmError(f"Slurm partition {part!r} has no nodes")
    return nodes


def _is_this_machine(addr: str) -> bool:
    names = {"localhost", socket.gethostname(), socket.gethostname().split(".")[0]}
    with contextlib.suppress(OSError):
        names.add(socket.getfqdn())
    if addr in names:
        return True
    try:
        infos = socket.getaddrinfo(addr, None)
    except OSError:
        return False
    for info in infos:
        with contextlib.suppress(ValueError):
            if ipaddress.ip_address(info[4][0]).is_loopback:
                return True
    return False


def nodes_are_local(nodes: list[tuple[str, str]]) -> bool:
    """True when every node of the partition is this machine (a one-node test Slurm)."""
    return bool(nodes) and all(_is_this_machine(addr) or _is_this_machine(name)
                               for name, addr in nodes)


def squeue_jobs(job_name: str) -> dict[str, tuple[str, str]] | None:
    """{job id: (state, reason)} of this user's jobs called ``job_name``; None if squeue failed."""
    try:
        res = _run(["squeue", "-h", "-u", getpass.getuser(), "-n", job_name, "-o", "%i|%T|%r"],
                   timeout=30)
    except SlurmError:
        return None
    if res.returncode != 0:
        return None
    out = {}
    for line in res.stdout.splitlines():
        bits = line.strip().split("|")
        if len(bits) == 3:
            out[bits[0]] = (bits[1], bits[2])
    return out


def cancel_jobs(job_name: str, job_ids, tries: int = 3) -> bool:
    """scancel the given ids and every job of this user called ``job_name`` (retried while
    scancel fails, e.g. a busy slurmctld); True when scancel succeeded."""
    ids = sorted({str(j) for j in job_ids if j})
    cmds = ([["scancel", *ids]] if ids else []) + [["scancel", "-u", getpass.getuser(), "-n", job_name]]
    ok = True
    for cmd in cmds:
        for attempt in range(tries):
            try:
                res = _run(cmd, timeout=30)
            except SlurmError:
                res = None
            if res is not None and res.returncode == 0:
                break
            time.sleep(0.5 * (attempt + 1))
        else:
            ok = False
            log.warning("Slurm: `%s` failed", shlex.join(cmd))
    return ok


def _default_partition() -> str | None:
    res = _run(["sinfo", "-h", "-o", "%P"])
    for p in res.stdout.split():
        if p.endswith("*"):
            return p.rstrip("*")
    return None
