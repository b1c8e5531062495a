"""Dask workers as Slurm jobs: ``granchaos ensemble ... --slurm``.

:func:`slurm_cluster` is a context manager around a ``dask_jobqueue.SLURMCluster``:

1. *Preflight*: ``sbatch``, ``squeue``, ``scancel`` and ``sinfo`` on ``PATH``; the partition exists
   (``sinfo -h -p PARTITION``).  Each failure is one :class:`SlurmError` line that says which.
2. It submits ``jobs`` worker jobs with ``sbatch`` (``cores`` single-threaded Dask worker processes
   per job: the kernels are serial, parallelism is one run per core) and waits up to ``timeout``
   seconds for the first Dask worker to connect; otherwise a one-line error names what the jobs
   were doing (``PENDING (Resources)``, or running but never connecting) and how long it waited.
3. A watcher thread keeps ``jobs`` worker jobs queued or running: every ``poll`` seconds it asks
   ``squeue`` which of the jobs it submitted are still alive, drops the dead ones (walltime reached,
   ``scancel``, node failure) from the cluster's spec and scales back to the target, so fresh jobs are
   submitted under fresh worker names.  (dask-jobqueue's own adaptive mode does not reliably
   replace workers that Slurm killed.)  Tasks that were running on a lost worker are rescheduled by
   Dask itself; the ensemble merges each batch once, so nothing is repeated or double-counted.
   Jobs that keep dying before their Dask worker ever connects (a broken ``setup`` line, a Python
   that does not exist on the compute nodes) stop the ensemble with an error that names the log.
4. On leaving the block -- normally, on an exception, on Ctrl-C or SIGTERM -- every job it
   submitted is cancelled (by id, and by its unique job name as a backstop) before the scheduler
   closes, and it waits until ``squeue`` no longer lists them: no orphan jobs.

Where all of a partition's nodes are this machine (a one-node test Slurm, see
``scripts/slurm.sh``) the scheduler and the workers listen on 127.0.0.1 only; on a real cluster
they use Dask's default address, or ``interface`` (e.g. ``ib0``) / ``host`` when given.

Options come from a ``[cluster]`` table of the TOML config (keys as in :class:`SlurmOptions`) and
from ``--slurm-*`` command-line flags, which win; see ``docs/slurm.md``.
"""
from __future__ import annotations

import argparse
import atexit
import contextlib
import logging
import os
import re
import signal
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Iterator

from .errors import GranchaosError
# The Slurm commands (slurm_commands) and the options (slurm_options) live in their own modules;
# their names stay importable from here.
from .slurm_commands import (ALIVE_STATES, SLURM_COMMANDS, SlurmError, _default_partition,  # noqa: F401
                             _first_line, _is_this_machine, _run, cancel_jobs, nodes_are_local,
                             preflight, squeue_jobs)
from .slurm_options import (SlurmOptions, _WALLTIME, add_slurm_arguments,  # noqa: F401
                            load_cluster_table, options_from_args, walltime_seconds)

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------- the cluster

def _cluster_class():
    main = threading.current_thread() is threading.main_thread()
    sigint = signal.getsignal(signal.SIGINT) if main else None
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:
        raise SlurmError("--slurm needs dask-jobqueue: pip install 'granchaos[slurm]'") from None
    finally:
        # dask_jobqueue.runner, imported by the package, replaces the SIGINT handler with
        # sys.exit() (dask-jobqueue 0.8-0.9): Ctrl-C would exit with status 0 and skip the
        # ensemble's clean stop.  Put the previous handler back.
        if main and sigint is not None and signal.getsignal(signal.SIGINT) is not sigint:
            signal.signal(signal.SIGINT, sigint)

    class GranchaosSLURMCluster(SLURMCluster):
        """SLURMCluster whose worker names are never reused (a replacement job gets a new one)."""

        _granchaos_counter = 0

        def _new_worker_name(self, worker_number):
            type(self)._granchaos_counter += 1
            return f"{self._name}-{type(self)._granchaos_counter}"

    return GranchaosSLURMCluster


class SlurmSession:
    """A running Slurm-backed Dask cluster (what :func:`slurm_cluster` yields).

    address: the scheduler address to connect a ``Client`` (or ``run_ensemble``) to.
    job_name: the ``#SBATCH -J`` name of every worker job of this session.
    submitted: ids of every job submitted so far.  replaced: ids of the jobs that died and were
    replaced.  started_after: seconds until the first worker connected.
    """

    def __init__(self, opts: SlurmOptions):
        self.opts = opts
        self.job_name = f"granchaos-{uuid.uuid4().hex[:8]}"
        self.submitted: set[str] = set()
        self.replaced: list[str] = []
        self.cluster = None
        self.address: str | None = None
        self.local = False
        self.partition: str | None = None
        self.started_after: float | None = None
        self.log_directory: Path | None = None
        self.fatal: str | None = None
        self._stop = threading.Event()
        self._watcher: threading.Thread | None = None
        self._job_ids: dict[str, str] = {}  # spec name -> Slurm job id, of every job so far
        self._connected: set[str] = set()  # spec names whose Dask worker connected at least once
        self._early_deaths = 0
        self._closed = False

    # ----------------------------------------------------------------------- building
    def _make_cluster(self, nodes):
        opts = self.opts
        cls = _cluster_class()
        self.local = nodes_are_local(nodes)
        host = opts.host or ("127.0.0.1" if self.local and not opts.interface else None)
        scheduler_options: dict[str, Any] = {"port": 0}
        worker_args = ["--no-dashboard"]
        if host:
            scheduler_options["host"] = host
            scheduler_options["dashboard_address"] = f"{host}:0"
            if self.local:
                worker_args += ["--host", "127.0.0.1"]
        else:
            scheduler_options["dashboard_address"] = ":0"
        wall = walltime_seconds(opts.walltime)
        margin = min(300.0, 0.1 * wall)
        if wall - margin >= 60:  # retire a worker before Slurm kills it, so its job ends cleanly
            worker_args += ["--lifetime", f"{int(wall - margin)}s",
                            "--lifetime-stagger", f"{int(margin / 3)}s"]
        self.log_directory = Path(opts.log_directory or "granchaos-slurm-logs").absolute()
        self.log_directory.mkdir(parents=True, exist_ok=True)
        prologue = ["export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 "
                    "MKL_NUM_THREADS=1", *opts.setup]
        kwargs = dict(
            queue=self.partition, account=opts.account, cores=opts.cores,
            processes=opts.cores, memory=opts.job_memory, walltime=opts.walltime,
            job_name=self.job_name, job_extra_directives=list(opts.extra_directives),
            job_script_prologue=prologue, worker_extra_args=worker_args,
            local_directory=opts.local_directory, log_directory=str(self.log_directory),
            death_timeout=60, interface=opts.interface, scheduler_options=scheduler_options,
            python=opts.python, name=self.job_name,
        )
        try:
            return cls(**kwargs)
        except (ValueError, TypeError, OSError) as exc:
            raise SlurmError(f"cannot build the Slurm cluster: {_first_line(str(exc))}") from None

    def _record_ids(self) -> dict[str, str]:
        ids = {}
        for name, job in list(self.cluster.workers.items()):
            job_id = getattr(job, "job_id", None)
            if job_id:
                ids[name] = str(job_id)
                self.submitted.add(str(job_id))
                self._job_ids[name] = str(job_id)
        return ids

    def _scale(self) -> None:
        """Add worker specs up to the target and submit/cancel jobs until the cluster matches
        them, on the cluster's event loop; an sbatch failure surfaces here as a SlurmError.
        (Not ``cluster.scale``: it corrects the state in a callback whose errors are only logged.)
        """
        from distributed.core import Status

        cluster, target = self.cluster, self.opts.jobs

        async def scale_and_correct():
            while (len(cluster.worker_spec) < target
                   and cluster.status not in (Status.closing, Status.closed)):
                cluster.worker_spec.update(cluster.new_worker_spec())
            await cluster._correct_state()

        try:
            cluster.sync(scale_and_correct)
        except RuntimeError as exc:
            msg = str(exc)
            err = re.search(r"stderr:\s*(.+)", msg)
            line = _first_line(err.group(1)) if err else _first_line(msg)
            raise SlurmError(f"sbatch failed: {line}") from None
        finally:
            self._record_ids()

    def _connected_names(self) -> set[str]:
        names = set()
        for w in list(self.cluster.scheduler_info.get("workers", {}).values()):
            names.add(str(w.get("name")))
        spec_names = set()
        for spec_name in list(self.cluster.workers):
            s = str(spec_name)
            if any(n == s or n.startswith(s + "-") for n in names):
                spec_names.add(s)
        return spec_names

    def _n_connected_workers(self) -> int:
        return len(self.cluster.scheduler_info.get("workers", {}))

    def start(self) -> "SlurmSession":
        opts = self.opts
        nodes = preflight(opts)
        self.partition = opts.partition or _default_partition()
        self.cluster = self._make_cluster(nodes)
        self.address = self.cluster.scheduler_address
        self._scale()
        t0 = time.monotonic()
        next_check = t0 + min(opts.poll, 1.0)
        while self._n_connected_workers() == 0:
            now = time.monotonic()
            if now - t0 >= opts.timeout:
                raise SlurmError(self._no_worker_message(now - t0))
            if now >= next_check:  # squeue at most once a second (or every poll seconds)
                self._replace_dead(during_start=True)
                if self.fatal:
                    raise SlurmError(self.fatal)
                next_check = time.monotonic() + max(1.0, min(opts.poll, 5.0))
            time.sleep(0.1)
        self.started_after = time.monotonic() - t0
        self._connected |= self._connected_names()
        log.info("Slurm: first of %d worker jobs connected after %.1f s (scheduler %s)",
                 opts.jobs, self.started_after, self.address)
        self._watcher = threading.Thread(target=self._watch, name="granchaos-slurm-watcher",
                                         daemon=True)
        self._watcher.start()
        return self

    def _no_worker_message(self, waited: float) -> str:
        jobs = squeue_jobs(self.job_name) or {}
        ids = sorted(self.submitted, key=lambda s: (len(s), s))
        if not jobs:
            return (f"no Slurm worker job started within {waited:.0f} s: the {len(ids)} job(s) "
                    f"submitted to partition {self.partition!r} ({', '.join(ids) or 'none'}) "
                    f"are gone from squeue; see {self.log_directory}")
        running = [j for j, (st, _) in jobs.items() if st == "RUNNING"]
        states = ", ".join(f"{j} {st}" + (f" ({why})" if why and why != "None" else "")
                           for j, (st, why) in sorted(jobs.items()))
        if running:
            return (f"no Dask worker connected within {waited:.0f} s although Slurm job(s) "
                    f"{', '.join(running)} are RUNNING ({states}); the workers cannot reach the "
                    f"scheduler at {self.address} or fail to start; see {self.log_directory}")
        return (f"no Slurm worker job started within {waited:.0f} s on partition "
                f"{self.partition!r}: {states}")

    # ----------------------------------------------------------------------- watcher
    def _replace_dead(self, during_start: bool = False) -> list[str]:
        """Drop the jobs squeue no longer lists as alive and scale back to the target."""
        cluster = self.cluster
        before = self._record_ids()  # only jobs known before the squeue call can be judged
        alive = squeue_jobs(self.job_name)
        if alive is None:
            return []
        alive_ids = {j for j, (st, _) in alive.items() if st in ALIVE_STATES}
        self._connected |= self._connected_names()
        dead_names = [name for name, jid in before.items() if jid not in alive_ids]

        async def reconcile():
            async with cluster._lock:  # no job is being submitted while this holds
                gone = []
                for name, job in list(cluster.workers.items()):
                    if not getattr(job, "job_id", None):  # its sbatch failed
                        cluster.worker_spec.pop(name, None)
                        del cluster.workers[name]
                for name in dead_names:
                    job = cluster.workers.get(name)
                    if job is not None and str(getattr(job, "job_id", "")) == before[name]:
                        cluster.worker_spec.pop(name, None)
                        gone.append(name)
                # A job dask-jobqueue dropped on its own (lost-worker-timeout) stays in the spec and
                # would be resubmitted under its old name: drop it, so its replacement gets a new
                # one.  (Under the lock no job is half-submitted, so every spec entry without a
                # job is such a one.)
                for name in list(cluster.worker_spec):
                    if name not in cluster.workers:
                        cluster.worker_spec.pop(name, None)
                        gone.append(name)
                return gone

        try:
            gone = cluster.sync(reconcile)
        except Exception as exc:  # cluster closing
            log.debug("Slurm watcher: reconcile failed: %s", exc)
            return []
        if not gone and len(cluster.worker_spec) >= self.opts.jobs:
            return []
        for name in gone:
            jid = self._job_ids.get(name, "?")
            self.replaced.append(jid)
            if name not in self._connected:
                self._early_deaths += 1
            else:
                self._early_deaths = 0
            log.warning("Slurm: worker job %s (%s) is gone; submitting a replacement", jid, name)
        if self._early_deaths >= max(3, self.opts.jobs) and not self._n_connected_workers():
            self.fatal = (f"{self._early_deaths} Slurm worker jobs ended before their Dask worker "
                          f"connected to {self.address}; {self._log_hint()}")
            return gone
        if self._stop.is_set():
            return gone
        try:
            self._scale()
        except SlurmError as exc:
            if during_start:
                raise
            log.warning("Slurm: %s", exc)
        return gone

    def _log_hint(self) -> str:
        logs = sorted(self.log_directory.glob(f"{self.job_name}-*.err"),
                      key=lambda p: p.stat().st_mtime) if self.log_directory else []
        if not logs:
            return f"no job log in {self.log_directory}"
        lines = [ln for ln in logs[-1].read_text(errors="replace").splitlines() if ln.strip()]
        last = lines[-1].strip()[:200] if lines else "(empty)"
        return f"last line of {logs[-1]}: {last}"

    def _watch(self) -> None:
        while not self._stop.wait(self.opts.poll):
            try:
                self._replace_dead()
            except Exception as exc:  # keep watching; a transient squeue/sbatch failure
                log.warning("Slurm watcher: %s", exc)
            if self.fatal:
                log.error("Slurm: %s", self.fatal)
                # stop the main thread's ensemble the way Ctrl-C does; slurm_cluster turns the
                # KeyboardInterrupt into a SlurmError carrying self.fatal
                os.kill(os.getpid(), signal.SIGINT)
                return

    # ----------------------------------------------------------------------- teardown
    def close(self, wait: float = 60.0) -> None:
        """Cancel every submitted job, close the scheduler, wait until squeue lists none."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._watcher is not None and self._watcher is not threading.current_thread():
            self._watcher.join(timeout=max(30.0, 2 * self.opts.poll))
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self._record_ids()
        if self.cluster is None:
            return  # preflight failed: nothing was submitted
        cancel_jobs(self.job_name, self.submitted)
        with contextlib.suppress(Exception):
            self.cluster.close(timeout=30)
        cancel_jobs(self.job_name, self.submitted)
        # Wait until squeue lists none of them; cancel again whatever is still pending or running
        # (a job whose submission raced with the first scancel), and retry when squeue fails.
        t0 = time.monotonic()
        left = None
        while time.monotonic() - t0 < wait:
            left = squeue_jobs(self.job_name)
            if left is not None and not left:
                return
            if left is None or any(st in ALIVE_STATES for st, _ in left.values()):
                cancel_jobs(self.job_name, set(left or ()) | self.submitted, tries=1)
            time.sleep(0.5)
        log.warning("Slurm: jobs %s still listed by squeue %.0f s after scancel",
                    ", ".join(sorted(left or {})), wait)


@contextlib.contextmanager
def _signals_raise_interrupt():
    """SIGTERM/SIGHUP act like Ctrl-C inside the block (main thread only), so cleanup runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = {}
    for s in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(s) is signal.SIG_DFL:  # an ignored signal (nohup) stays ignored
            old[s] = signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _no_interrupts():
    """Ctrl-C (and SIGTERM) ignored while the jobs are cancelled: a second Ctrl-C must not
    leave orphans."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old = {s: signal.signal(s, signal.SIG_IGN) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def slurm_cluster(opts: SlurmOptions) -> Iterator[SlurmSession]:
    """Start Slurm worker jobs for a Dask cluster; cancel them all when the block ends.

    >>> with slurm_cluster(SlurmOptions(partition="debug", jobs=2)) as s:   # doctest: +SKIP
    ...     run_ensemble(..., scheduler=s.address)
    """
    session = SlurmSession(opts)

    def at_exit():  # the interpreter exits without leaving the block (os._exit excepted)
        cancel_jobs(session.job_name, session.submitted)

    atexit.register(at_exit)
    try:
        with _signals_raise_interrupt():
            try:
                session.start()
                yield session
                if session.fatal:  # the ensemble stopped cleanly after the watcher's SIGINT
                    raise SlurmError(session.fatal)
            except KeyboardInterrupt:
                if session.fatal:
                    raise SlurmError(session.fatal) from None
                raise
            except Exception:
                if session.fatal:
                    raise SlurmError(session.fatal) from None
                raise
    finally:
        with _no_interrupts():
            session.close()
        atexit.unregister(at_exit)


# --------------------------------------------------------------------------------- CLI helpers


@contextlib.contextmanager
def scheduler_from_args(args: argparse.Namespace, config_path: str | Path | None = None
                        ) -> Iterator[str | None]:
    """For the ``cli`` package's ensemble and sweep commands: yields the scheduler address to
    run the ensemble on -- the Slurm cluster's under ``--slurm``, else ``args.scheduler``
    (None: a LocalCluster)."""
    if not getattr(args, "slurm", False):
        yield getattr(args, "scheduler", None)
        return
    if getattr(args, "scheduler", None):
        raise GranchaosError("--slurm and --scheduler exclude each other")
    opts = options_from_args(args, config_path)
    with slurm_cluster(opts) as session:
        print(f"slurm: {opts.jobs} worker job(s) x {opts.cores} core(s) on partition "
              f"{session.partition!r}, job name {session.job_name}, scheduler {session.address} "
              f"(first worker after {session.started_after:.1f} s)", flush=True)
        yield session.address
        if session.replaced:
            print(f"slurm: replaced {len(session.replaced)} lost worker job(s): "
                  f"{', '.join(session.replaced)}", flush=True)


__all__ = [
    "SlurmError", "SlurmOptions", "SlurmSession", "slurm_cluster", "preflight", "squeue_jobs",
    "cancel_jobs", "add_slurm_arguments", "options_from_args", "scheduler_from_args",
    "load_cluster_table", "walltime_seconds", "nodes_are_local",
]
