"""Bitwise fingerprint of the engine's outputs, to check that a kernel change keeps every result
bit for bit (issue 10: index-type changes must not move a single bit).

    python3 benchmarks/bitwise_check.py [--steps 20000] [--out hashes.json] [--compare old.json]

From fixed seeds: a small drum (60 disks) and the Table 1 drum (736 + 150 disks) are filled and
settled with Eq. (1) (every settle step is itself part of the fingerprint), then turned for
`--steps` steps, for the default Eq. (1) model and for model.friction = "spring" with and without
model.rotation (and viscous + rotation), each with the tangent (lambda every step) and without
it (the state-only pair loop is a different kernel).  The small drum also runs every model
straight from its random fill (falling pile: many rebuilds, stick/slip changes), and the Table 1
drum runs a two-vector spectrum (advance_k) as a bystander check.  Prints and writes the sha256
of every output array (state: positions, velocities, forces, spins, torques, history, pair list,
contact counts; tangent arrays; per-step V, lambda, rattlers, contacts, max overlap, PR,
lambda_all, lambda_si); with --compare, the names whose hash differs (exit status 1 if any).
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import time

import numpy as np

from granchaos import Config, Simulation
from granchaos.config import LyapunovParams, ModelParams, SettleParams
from granchaos.stepping import advance, advance_k, refresh_forces

STATE_FIELDS = ("pos", "vel", "force", "spin", "torque", "history", "pairs", "ncontact",
                "pos_at_build")
RECORD_FIELDS = ("speed", "contacts", "lam", "rattlers", "max_overlap", "pr", "lam_all", "lam_si")
MODELS = {"eq1": ("viscous", False), "spring": ("spring", False),
          "spring+rot": ("spring", True), "viscous+rot": ("viscous", True)}


def sha(a) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode() + str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def add_state(out: dict, name: str, sim: Simulation) -> None:
    s = sim.state
    for f in STATE_FIELDS:
        a = getattr(s, f)
        if a is None:
            continue
        if f in ("pairs", "history"):
            a = a[: s.npairs]
        out[f"{name}/state/{f}"] = sha(a)
    out[f"{name}/state/clock"] = sha(np.array([s.step, s.npairs, s.n_rebuilds, s.theta]))


def add_tangent(out: dict, name: str, tg) -> None:
    for f in ("dpos", "dvel", "dforce", "dspin", "dtorque", "dhistory"):
        a = getattr(tg, f)
        if a is not None:
            out[f"{name}/tangent/{f}"] = sha(a)


def add_record(out: dict, name: str, rec) -> None:
    for f in RECORD_FIELDS:
        out[f"{name}/record/{f}"] = sha(getattr(rec, f))


def switched(settled: Simulation, friction: str, rotation: bool, base: Config) -> Simulation:
    """The settled drum under another model (as benchmarks/friction.py)."""
    cfg = dataclasses.replace(base, model=dataclasses.replace(base.model, friction=friction,
                                                              rotation=rotation))
    state = settled.state.copy()
    if friction != "viscous" or rotation:
        state.spin = state.torque = state.history = None
    sim = Simulation(cfg, state, settled.seed)
    refresh_forces(sim.state, sim.model)
    return sim


def run_models(out: dict, drum: str, start: Simulation, base: Config, steps: int,
               prefix: str) -> None:
    for key, (friction, rotation) in MODELS.items():
        for tangent in (False, True):
            name = f"{drum}/{prefix}{key}/{'tangent' if tangent else 'state'}"
            t0 = time.perf_counter()
            sim = switched(start, friction, rotation, base)
            tg = sim.init_perturbation() if tangent else None
            limit = base.model.settle_overlap_limit if prefix else 0.25
            rec = advance(sim.state, sim.model, steps, sim.model.omega, tg, overlap_limit=limit)
            add_state(out, name, sim)
            add_record(out, name, rec)
            if tangent:
                add_tangent(out, name, tg)
            print(f"  {name}: {steps} steps in {time.perf_counter() - t0:.1f} s", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--out", default=None)
    ap.add_argument("--compare", default=None)
    ap.add_argument("--skip-table1", action="store_true")
    args = ap.parse_args(argv)
    out: dict[str, str] = {}
    drums = {"small": Config(model=ModelParams(n_mobile=60),
                             settle=SettleParams(speed=2e-3, hold=0.1))}
    if not args.skip_table1:
        drums["table1"] = Config()
    for drum, cfg in drums.items():
        t0 = time.perf_counter()
        sim = Simulation.from_seed(cfg, 7)
        if drum == "small":
            fill = sim.state.copy()
            fill_sim = Simulation(cfg, fill, sim.seed)
            refresh_forces(fill_sim.state, fill_sim.model)
            run_models(out, drum, fill_sim, cfg, args.steps, "fill-")
        res = sim.settle()
        add_state(out, f"{drum}/settled", sim)
        print(f"{drum}: settled in {res.steps} steps, {time.perf_counter() - t0:.1f} s",
              flush=True)
        run_models(out, drum, sim, cfg, args.steps, "")
        if drum == "table1":
            kcfg = Config(lyapunov=LyapunovParams(vectors=2))
            ks = Simulation(kcfg, sim.state.copy(), sim.seed)
            ks.init_perturbation()
            rec = advance_k(ks.state, ks.model, min(args.steps, 5000), ks.model.omega,
                            ks.tangents)
            add_state(out, "table1/k2", ks)
            add_record(out, "table1/k2", rec)
            out["table1/k2/record/local"] = sha(rec.local)
            for q in range(ks.tangents.k):
                add_tangent(out, f"table1/k2/v{q}", ks.tangents.vector(q))
    total = hashlib.sha256("".join(f"{k}={v}\n" for k, v in sorted(out.items())).encode())
    print(f"{len(out)} arrays, combined sha256 {total.hexdigest()}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1, sort_keys=True)
    if args.compare:
        with open(args.compare) as fh:
            ref = json.load(fh)
        bad = sorted(k for k in set(ref) | set(out) if ref.get(k) != out.get(k))
        for k in bad:
            print(f"DIFFERS: {k}")
        print("bitwise identical" if not bad else f"{len(bad)} of {len(ref)} hashes differ")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
