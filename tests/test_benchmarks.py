"""The benchmark scripts (benchmarks/, not timed here) keep working against today's API.

benchmarks/ensemble_throughput.py once imported private names the ensemble engine had dropped
and failed before measuring anything; importing every script, and running the cheap part of one
that writes files, catches that without timing anything.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = sorted(p for p in BENCH.glob("*.py") if not p.name.startswith("_"))  # _x.py: shared helpers


def _load(path: Path):
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{path.stem}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(BENCH))


@pytest.mark.parametrize("path", SCRIPTS, ids=[p.name for p in SCRIPTS])
def test_benchmark_script_imports(path):
    """Each script imports (every granchaos name it uses exists) without running: its work sits
    behind a ``__main__`` guard."""
    assert 'if __name__ == "__main__":' in path.read_text(), f"{path.name} runs on import"
    _load(path)


def test_checkpoint_at_scale_writes_and_updates_a_pair_file(tmp_path):
    """The checkpoint-cost measurement of ensemble_throughput.py on a small file: the first write
    and one update of `batch` more runs go through the ensemble file writer."""
    mod = _load(BENCH / "ensemble_throughput.py")
    res = mod.checkpoint_at_scale(tmp_path, runs=6, batch=2)
    assert res["runs_in_file"] == 6 and res["file_bytes"] > 0
    assert res["first_write_s"] > 0 and res["update_checkpoint_s"] > 0
    assert not list(tmp_path.glob("*.h5"))  # it cleans up after itself
