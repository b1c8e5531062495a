"""What to ask Slurm for (used by `granchaos.slurm`): the options of the worker jobs, from the
``[cluster]`` table of a TOML config and the ``--slurm-*`` command-line flags.

Owns `SlurmOptions` (partition, jobs, cores, memory, walltime, account, directives, setup lines,
timeouts and polling [s], network and log settings; validated on construction, each bad value
one `ConfigError` line), `walltime_seconds` (a Slurm time ``[D-]HH:MM:SS`` in s),
`load_cluster_table`, and the command line: `add_slurm_arguments` and `options_from_args` (the
flags override the table).  See docs/slurm.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .argtypes import pos_float, pos_int
from .config import read_toml
from .errors import ConfigError


_WALLTIME = re.compile(r"^(?:(?P<d>\d+)-)?(?P<a>\d+)(?::(?P<b>\d+))?(?::(?P<c>\d+))?$")


@dataclass
class SlurmOptions:
    """What to ask Slurm for; the ``[cluster]`` table of the config uses the same keys.

    partition: ``sbatch -p`` (None: the cluster's default partition).
    jobs: worker jobs kept queued or running.
    cores: cores per job = single-threaded Dask worker processes per job.
    memory: memory per job, e.g. ``"4GB"`` (None: 1 GB per core).
    walltime: ``sbatch -t`` of each worker job, ``[D-]HH:MM:SS``.  Workers retire themselves a
        margin before it (``--lifetime``), so their jobs end cleanly and are replaced.
    account: ``sbatch -A`` (None: the user's default account).
    extra_directives: more ``#SBATCH`` lines, e.g. ``["--qos=normal", "--constraint=cpu"]``.
    setup: shell lines run in each job before the worker starts (``module load ...``,
        ``source venv/bin/activate``).  The job inherits the submitting shell's environment
        (``sbatch --export=ALL``), so on a cluster with a shared file system none are needed.
    timeout: seconds to wait for the first Dask worker to connect.
    python: the Python the workers run (None: the one running granchaos).
    interface: network interface of the scheduler and workers (e.g. ``"ib0"``).
    host: address the scheduler listens on (None: 127.0.0.1 on a one-node Slurm on this machine,
        else Dask's default).
    log_directory: where the jobs' stdout/stderr go (None: ``./granchaos-slurm-logs``); must be
        visible from the compute nodes.
    local_directory: the workers' scratch directory (shell-expanded in the job).
    poll: seconds between the watcher's ``squeue`` calls.
    """

    partition: str | None = None
    jobs: int = 2
    cores: int = 1
    memory: str | None = None
    walltime: str = "01:00:00"
    account: str | None = None
    extra_directives: list[str] = field(default_factory=list)
    setup: list[str] = field(default_factory=list)
    timeout: float = 300.0
    python: str | None = None
    interface: str | None = None
    host: str | None = None
    log_directory: str | None = None
    local_directory: str = "${TMPDIR:-/tmp}"
    poll: float = 5.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ConfigError(f"cluster.jobs = {self.jobs!r} must be an integer >= 1")
        if isinstance(self.cores, bool) or not isinstance(self.cores, int) or self.cores < 1:
            raise ConfigError(f"cluster.cores = {self.cores!r} must be an integer >= 1")
        if self.memory is not None:
            try:
                from dask.utils import parse_bytes

                if parse_bytes(self.memory) < 2**20:
                    raise ValueError
            except (ValueError, TypeError):
                raise ConfigError(f"cluster.memory = {self.memory!r} must be a size such as '4GB'"
                                  ) from None
        walltime_seconds(self.walltime)
        for name in ("timeout", "poll"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
                raise ConfigError(f"cluster.{name} = {value!r} must be a number > 0")
        for name in ("extra_directives", "setup"):
            value = getattr(self, name)
            if isinstance(value, str):
                value = [value]
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"cluster.{name} must be a list of strings")
            setattr(self, name, list(value))
        for name in ("partition", "account", "python", "interface", "host", "log_directory"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ConfigError(f"cluster.{name} = {value!r} must be a non-empty string")

    @property
    def job_memory(self) -> str:
        return self.memory or f"{self.cores}GB"

    @classmethod
    def from_table(cls, table: dict[str, Any] | None) -> "SlurmOptions":
        """From the ``[cluster]`` table of a parsed TOML config; unknown keys are errors."""
        table = dict(table or {})
        known = {f.name for f in dataclasses.fields(cls)}
        for key in table:
            if key not in known:
                raise ConfigError(f"unknown field cluster.{key}; known: {', '.join(sorted(known))}")
        if "timeout" in table and isinstance(table["timeout"], int):
            table["timeout"] = float(table["timeout"])
        return cls(**table)

    def updated(self, **changes) -> "SlurmOptions":
        """A copy with the non-None ``changes`` applied (command-line flags over the table)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


def walltime_seconds(text: str) -> int:
    """Seconds in a Slurm time ``[D-]HH:MM:SS``, ``HH:MM:SS``, ``MM:SS`` or ``MM``."""
    m = _WALLTIME.match(str(text).strip()) if isinstance(text, str) else None
    if not m:
        raise ConfigError(f"cluster.walltime = {text!r} must be a Slurm time such as '01:00:00' "
                          "or '1-00:00:00'")
    d = int(m["d"] or 0)
    parts = [int(p) for p in (m["a"], m["b"], m["c"]) if p is not None]
    if m["d"] is not None:  # D-HH[:MM[:SS]]
        parts += [0] * (3 - len(parts))
        h, mi, s = parts
    elif len(parts) == 3:
        h, mi, s = parts
    elif len(parts) == 2:
        h, mi, s = 0, parts[0], parts[1]
    else:
        h, mi, s = 0, parts[0], 0
    total = ((d * 24 + h) * 60 + mi) * 60 + s
    if total <= 0:
        raise ConfigError(f"cluster.walltime = {text!r} must be > 0")
    return total


def load_cluster_table(config_path: str | Path | None) -> dict[str, Any]:
    """The ``[cluster]`` table of a TOML config file ({} when there is none)."""
    if config_path is None:
        return {}
    table = read_toml(config_path).get("cluster", {})
    if not isinstance(table, dict):
        raise ConfigError("[cluster] must be a table of key = value pairs")
    return table


def add_slurm_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--slurm`` flags of ``granchaos ensemble`` and ``granchaos sweep run|resume`` to
    parser (an argument group; parsing is the caller's); each overrides the config's [cluster]."""
    g = parser.add_argument_group(
        "Slurm", "run the workers as Slurm jobs (dask-jobqueue); flags override the config's "
                 "[cluster] table; see docs/slurm.md")
    g.add_argument("--slurm", action="store_true",
                   help="submit Dask worker jobs with sbatch and run the ensemble on them")
    g.add_argument("--slurm-partition", metavar="NAME", help="partition (sbatch -p)")
    g.add_argument("--slurm-jobs", type=pos_int, metavar="N",
                   help="worker jobs to keep queued or running (default 2)")
    g.add_argument("--slurm-cores", type=pos_int, metavar="N",
                   help="cores per job = single-threaded workers per job (default 1)")
    g.add_argument("--slurm-memory", metavar="SIZE", help="memory per job, e.g. 4GB "
                   "(default 1GB per core)")
    g.add_argument("--slurm-walltime", metavar="TIME", help="walltime per job, [D-]HH:MM:SS "
                   "(default 01:00:00)")
    g.add_argument("--slurm-account", metavar="NAME", help="account (sbatch -A)")
    g.add_argument("--slurm-directive", action="append", metavar="OPT", dest="slurm_directives",
                   help="extra #SBATCH option, e.g. --slurm-directive=--qos=normal (repeatable)")
    g.add_argument("--slurm-setup", action="append", metavar="LINE", dest="slurm_setup",
                   help="shell line run in each job before the worker, e.g. "
                        "'source ~/venv/bin/activate' (repeatable)")
    g.add_argument("--slurm-timeout", type=pos_float, metavar="SECONDS",
                   help="wait this long for the first worker to start (default 300)")
    g.add_argument("--slurm-interface", metavar="IFACE",
                   help="network interface of scheduler and workers, e.g. ib0")
    g.add_argument("--slurm-log-dir", metavar="DIR",
                   help="directory for the jobs' stdout/stderr (default ./granchaos-slurm-logs)")


def options_from_args(args: argparse.Namespace, config_path: str | Path | None = None
                      ) -> SlurmOptions:
    """The config's [cluster] table with the ``--slurm-*`` flags applied."""
    base = SlurmOptions.from_table(load_cluster_table(config_path))
    extra = getattr(args, "slurm_directives", None)
    setup = getattr(args, "slurm_setup", None)
    return base.updated(
        partition=getattr(args, "slurm_partition", None),
        jobs=getattr(args, "slurm_jobs", None),
        cores=getattr(args, "slurm_cores", None),
        memory=getattr(args, "slurm_memory", None),
        walltime=getattr(args, "slurm_walltime", None),
        account=getattr(args, "slurm_account", None),
        extra_directives=(base.extra_directives + extra) if extra else None,
        setup=(base.setup + setup) if setup else None,
        timeout=getattr(args, "slurm_timeout", None),
        interface=getattr(args, "slurm_interface", None),
        log_directory=getattr(args, "slurm_log_dir", None),
    )
