"""Shared fixtures and helpers of the granchaos test suite.

Expensive states are built once per session and stored with :func:`granchaos.formats.run_file.save_state` in a
temporary directory; each test loads a fresh copy (:func:`granchaos.formats.run_file.load_state`), so tests can
modify their state freely.

* ``settled``: the Table 1 drum (736 disks, 150 walls), filled at random from seed 1 and settled
  with the drum at rest by :meth:`granchaos.Simulation.settle` (V < 1e-3 m/s for 0.5 s).
* ``flowing``: the settled pile turned for 1.5 s at a period of 30 s (18 degrees), where the pile
  slides and avalanches, so contacts in the Coulomb branch of Eq. (1) exist.  The Table 1 period
  (900 s) needs ~10 degrees, i.e. minutes of CPU, to do that; only the period differs.

Everything is in reduced units unless a name says SI.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from granchaos import Config, Simulation  # noqa: E402
from granchaos.config import ModelParams  # noqa: E402
from granchaos.stepping import advance, zero_tangent  # noqa: E402

import hypothesis  # noqa: E402

# The fuzz tests (tests/test_fuzz.py) draw new cases on every run of a developer's machine; CI
# (CI=true, as .ci/run is called) draws the same cases every time, so that a landing is decided by
# the code and not by which cases came up; a case a developer finds becomes a fixed test.
hypothesis.settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    hypothesis.settings.load_profile("ci")
from granchaos.formats.run_file import load_state, save_state  # noqa: E402
from granchaos.kernels.neighbors import build_pairs  # noqa: E402
from granchaos.units import reduce_model  # noqa: E402

SETTLED_SEED = 1
FLOW_PERIOD = 30.0  # s, drum period used to make a flowing pile quickly
FLOW_SPINUP = 1.5  # s of rotation at FLOW_PERIOD before the flowing state is taken

D_S = 1.0
D_L = 14.0 / 12.0
D_W = 16.615 / 12.0


def lmp_available() -> bool:
    return shutil.which(os.environ.get("GRANCHAOS_LMP", "lmp")) is not None


needs_lmp = pytest.mark.skipif(not lmp_available(), reason="LAMMPS binary 'lmp' not installed")


# --------------------------------------------------------------------------------------------
# models and configurations
# --------------------------------------------------------------------------------------------


def table1_model():
    """Table 1 in reduced units (the kernel's view)."""
    return reduce_model(Config().model)


def free_model(dt_factor: float = 1.0):
    """Table 1 contact law without gravity and without walls (two-body collisions)."""
    base = table1_model()
    return dataclasses.replace(base, gravity=0.0, n_wall=0, dt=base.dt * dt_factor)


def params_dict(model) -> dict:
    kn, gn, gt, mu = model.contact_params
    return {"kn": kn, "gamma_n": gn, "gamma_t": gt, "mu": mu}


def random_dense(seed: int, n: int = 80, n_wall: int = 12, box: float = 6.5):
    """Random dense bidisperse disks (deep overlaps), a few of them walls, with random velocities
    of magnitude 0.1..10 so that both tangential branches of Eq. (1) occur."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, box, size=(n, 2))
    d = rng.choice([D_S, D_L], size=n)
    w = np.zeros(n, dtype=bool)
    w[rng.choice(n, size=n_wall, replace=False)] = True
    d[w] = D_W
    speed = 10.0 ** rng.uniform(-1.0, 1.0, size=(n, 1))
    ang = rng.uniform(0, 2 * np.pi, size=(n, 1))
    v = speed * np.concatenate([np.cos(ang), np.sin(ang)], axis=1)
    return x, v, d, w


def brute_force_pairs(pos, diam, is_wall, skin: float) -> set:
    """All pairs i < j, not both walls, with |r_ij| < (d_i + d_j)/2 + skin (O(M^2))."""
    pos = np.asarray(pos)
    diff = pos[:, None, :] - pos[None, :, :]
    dist2 = np.sum(diff**2, axis=2)
    cut = 0.5 * (diam[:, None] + diam[None, :]) + skin
    wall = np.asarray(is_wall, bool)
    ok = (dist2 < cut**2) & ~(wall[:, None] & wall[None, :])
    i, j = np.nonzero(np.triu(ok, k=1))
    return set(zip(i.tolist(), j.tolist()))


def contact_pairs(pos, diam, is_wall) -> np.ndarray:
    """Touching pairs (delta <= 0), shape (P, 2), i < j, wall-wall pairs excluded."""
    pairs, npairs = build_pairs(np.ascontiguousarray(pos), np.ascontiguousarray(diam),
                                np.asarray(is_wall).astype(np.uint8), 1e-9,
                                np.zeros((16, 2), np.int64))
    pairs = pairs[:npairs]
    r = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
    return pairs[r <= 0.5 * (diam[pairs[:, 0]] + diam[pairs[:, 1]])]


def overlaps(state) -> tuple[np.ndarray, np.ndarray]:
    """(pairs, overlap -delta / min(d_i, d_j)) of every touching pair of a State."""
    pairs = contact_pairs(state.pos, state.diam, state.is_wall)
    r = np.linalg.norm(state.pos[pairs[:, 0]] - state.pos[pairs[:, 1]], axis=1)
    di, dj = state.diam[pairs[:, 0]], state.diam[pairs[:, 1]]
    return pairs, (0.5 * (di + dj) - r) / np.minimum(di, dj)


def half_kicked_velocity(state, model) -> np.ndarray:
    """v' = v - (dt/2) a(F) of the last step: the velocities the engine fed to Eq. (1)."""
    v = state.vel - 0.5 * model.dt * state.inv_mass[:, None] * state.force
    v[: state.n_mobile, 1] += 0.5 * model.dt * model.gravity
    v[state.n_mobile:] = state.vel[state.n_mobile:]
    return v


def random_mobile_tangent(state, seed: int, force_scale: float):
    """A tangent vector of ``state`` with entries uniform in (-1, 1) in dpos and dvel and
    force_scale times that in dforce on the mobile disks, zero on the walls (reproducible)."""
    rng = np.random.default_rng(seed)
    n = state.n_mobile
    t = zero_tangent(state)
    t.dpos[:n] = rng.uniform(-1, 1, (n, 2))
    t.dvel[:n] = rng.uniform(-1, 1, (n, 2))
    t.dforce[:n] = force_scale * rng.uniform(-1, 1, (n, 2))
    return t


def prepared_with_tangent(config: Config, seed: int, **run):
    """A Simulation of `config` from `seed`: filled, settled (a cell: compressed), its tangent
    vector drawn, then run(**run) (e.g. seconds=3.0 or steps=300)."""
    from granchaos import Simulation

    sim = Simulation.from_seed(config, seed)
    sim.settle()
    sim.init_perturbation()
    sim.run(**run)
    return sim


def perturbed_run(state, tangent, eps: float, run):
    """A copy of ``state`` displaced by eps * tangent on its mobile disks (positions, velocities,
    forces), advanced by ``run(state) -> record``; returns (state, record).  Central differences
    of two such runs (+eps, -eps) check a tangent map."""
    n = state.n_mobile
    s = state.copy()
    s.pos[:n] += eps * tangent.dpos[:n]
    s.vel[:n] += eps * tangent.dvel[:n]
    s.force[:n] += eps * tangent.dforce[:n]
    return s, run(s)


# --------------------------------------------------------------------------------------------
# session fixtures: the settled and the flowing Table 1 drum, saved once
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def state_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("states")


@pytest.fixture(scope="session")
def settled_info(state_dir):
    """Path of the settled Table 1 drum and the SettleResult of settling it."""
    sim = Simulation.from_seed(Config(), SETTLED_SEED)
    result = sim.settle()
    path = state_dir / "settled.h5"
    save_state(path, sim)
    return path, result


@pytest.fixture(scope="session")
def settled_path(settled_info):
    return settled_info[0]


@pytest.fixture
def settled(settled_path):
    """A fresh Simulation holding the settled Table 1 drum (drum at rest, omega = 0)."""
    return load_state(settled_path)


def flow_config() -> Config:
    return Config(model=ModelParams(period=FLOW_PERIOD))


@pytest.fixture(scope="session")
def flowing_path(settled_path, state_dir):
    base = load_state(settled_path)
    sim = Simulation(flow_config(), base.state, base.seed)
    # The 10 % blow-up limit of production runs is too tight for a 20-disk-deep pile with the
    # soft k_n of Table 1 (static overlaps reach ~8 % at the walls); the spin-up only needs a
    # physical pile, so it uses the fill's 50 % limit.
    advance(sim.state, sim.model, sim.steps_for(FLOW_SPINUP), sim.model.omega,
            overlap_limit=Config().model.settle_overlap_limit)
    path = state_dir / "flowing.h5"
    save_state(path, sim)
    return path


@pytest.fixture
def flowing(flowing_path):
    """A fresh Simulation of the flowing drum (state.omega = the drum's angular velocity)."""
    return load_state(flowing_path)


# ---------------------------------------------------------------------- tiny ensembles
SMALL_ENSEMBLE = {
    "model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
    "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0},
    "protocol": {"equilibration_angle": 1.0, "onset_duration": 0.1, "decay_rotating": 0.05,
                 "decay_total": 0.1, "block": 0.01},
}
"""A drum of 60 disks with 0.1 s records: a pair run takes ~0.1-0.3 s (ensemble tests)."""


def _toml_value(v) -> str:
    """A TOML literal of a str, int, float, bool or list of them (Python's repr, but true/false)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def write_toml(path, tables: dict):
    """Write a config dict {section: {key: value}} as TOML to path; returns path."""
    lines = []
    for section, values in tables.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path
