"""Stored hashes of short runs: the results are bitwise the same on every x86-64 CPU target.

docs/reproducibility.md states the guarantee: with the same granchaos commit and the same numba
and llvmlite, a run gives the same IEEE 754 bits on every x86-64 CPU Numba can target (the host,
a Haswell-class AVX2 target, the generic x86-64 target). The kernels never let LLVM reassociate
or contract floating-point arithmetic (no fastmath, no FMA contraction), and every SIMD block
adds its pairs in pair order, so the instruction set changes how fast a result is computed, not
which result. scripts/test.sh runs this file under the host target and again under
NUMBA_CPU_NAME=generic; the hashes below were made on an AMD EPYC (AVX2, no AVX-512).

Regenerate (only with a data-changelog entry, CHANGELOG.md) with

    python tests/test_reproducibility.py --write
"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import llvmlite
import numba
import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.config import LyapunovParams, ModelParams, SettleParams
from granchaos.stepping import advance, advance_k, refresh_forces

sys.path.insert(0, str(Path(__file__).parent))
from ieee import ieee_digest  # noqa: E402

FIXTURE = Path(__file__).parent / "data" / "reproducibility.json"
STEPS = 1500
SMALL = Config(model=ModelParams(n_mobile=60), settle=SettleParams(speed=2e-3, hold=0.1))


def _settled() -> Simulation:
    sim = Simulation.from_seed(SMALL, 7)
    sim.settle()
    return sim


def _with_model(settled: Simulation, **model) -> Simulation:
    cfg = dataclasses.replace(SMALL, model=dataclasses.replace(SMALL.model, **model))
    state = settled.state.copy()
    if model:
        state.spin = state.torque = state.history = None
    sim = Simulation(cfg, state, settled.seed)
    refresh_forces(sim.state, sim.model)
    return sim


def run_hashes() -> dict[str, str]:
    """sha256 (IEEE bits, NaNs canonical) of the state, tangent and per-step records of three
    short runs of a settled 60-disk drum: Eq. (1) with its tangent, the spring model with
    rotation and its tangent, and a two-vector spectrum (QR every step)."""
    settled = _settled()
    out = {"settled/pos": ieee_digest(settled.state.pos),
           "settled/vel": ieee_digest(settled.state.vel)}
    for name, model in (("eq1", {}), ("spring+rotation", {"friction": "spring",
                                                           "rotation": True})):
        sim = _with_model(settled, **model)
        tg = sim.init_perturbation()
        rec = advance(sim.state, sim.model, STEPS, sim.model.omega, tg, overlap_limit=0.25)
        for f in ("pos", "vel", "force"):
            out[f"{name}/{f}"] = ieee_digest(getattr(sim.state, f))
        for f in ("dpos", "dvel"):
            out[f"{name}/{f}"] = ieee_digest(getattr(tg, f))
        for f in ("speed", "lam"):
            out[f"{name}/{f}"] = ieee_digest(getattr(rec, f))
    kcfg = dataclasses.replace(SMALL, lyapunov=LyapunovParams(vectors=2))
    ks = Simulation(kcfg, settled.state.copy(), settled.seed)
    ks.init_perturbation()
    rec = advance_k(ks.state, ks.model, STEPS, ks.model.omega, ks.tangents, overlap_limit=0.25)
    out["k2/pos"] = ieee_digest(ks.state.pos)
    out["k2/local"] = ieee_digest(rec.local)
    return out


def _versions() -> dict[str, str]:
    return {"numba": numba.__version__, "llvmlite": llvmlite.__version__}


def test_short_runs_are_bitwise_the_stored_ones():
    stored = json.loads(FIXTURE.read_text())
    if stored["versions"] != _versions():
        pytest.skip(f"hashes were made with {stored['versions']}, this is {_versions()}: the "
                    "bitwise guarantee holds for one numba/llvmlite (docs/reproducibility.md)")
    got = run_hashes()
    differ = sorted(k for k in stored["sha256"] if got.get(k) != stored["sha256"][k])
    assert not differ, f"not bitwise the stored run: {differ}"
    assert set(got) == set(stored["sha256"])


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    FIXTURE.write_text(json.dumps({"versions": _versions(), "cpu_note": "AMD EPYC, AVX2",
                                   "steps": STEPS, "sha256": run_hashes()}, indent=1,
                                  sort_keys=True) + "\n")
    print(f"wrote {FIXTURE}")
