"""What every benchmark records beside its times: the CPU, Numba's target and the code version,
and the one way results are written (JSON).  Imported by the scripts of this folder
(``from _timing import ...``: a script's own folder is first on ``sys.path``)."""
from __future__ import annotations

import json
import statistics
import os
import platform
import subprocess
import time

import granchaos


def timed(fn) -> float:
    """Wall-clock seconds of one call of ``fn()`` (time.perf_counter)."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def interleaved_times(fns: dict, repeats: int, steps: int) -> tuple[dict, dict, dict]:
    """Call every fn of ``fns`` once (compile, warm up), then ``repeats`` rounds of one call
    each in order; returns (times, median, min), each {name: ...} in microseconds per step."""
    for fn in fns.values():
        fn()
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(timed(fn) / steps * 1e6)
    return (times, {k: statistics.median(v) for k, v in times.items()},
            {k: min(v) for k, v in times.items()})


def cpu_name() -> str:
    """The model name of /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def numba_target() -> tuple[str, str | None]:
    """(NUMBA_CPU_NAME or "host", NUMBA_CPU_FEATURES or None): the target the kernels were
    compiled for."""
    return os.environ.get("NUMBA_CPU_NAME", "host"), os.environ.get("NUMBA_CPU_FEATURES")


def commit_of_package() -> str:
    """The git commit of the imported granchaos package's tree ("unknown" outside a checkout)."""
    here = os.path.dirname(os.path.abspath(granchaos.__file__))
    try:
        return subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine_header() -> dict:
    """The fields every benchmark's JSON starts with: cpu, numba_target, commit."""
    return {"cpu": cpu_name(), "numba_target": numba_target(), "commit": commit_of_package()}


def write_json(path: str | None, results: dict) -> None:
    """Write ``machine_header() | results`` to ``path`` (nothing when path is None)."""
    if path:
        with open(path, "w") as fh:
            json.dump(machine_header() | results, fh, indent=1)
