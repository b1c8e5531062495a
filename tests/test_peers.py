"""Tests of the two independent peers for the Eq. (1) contact model:
the pure-NumPy reference (tests/reference.py) and LAMMPS (tests/peers/lammps.py).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

_HERE = os.path.dirname(os.path.abspath(__file__))
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

import reference as ref  # noqa: E402
from peers import lammps as lmp  # noqa: E402

from conftest import D_W, needs_lmp, random_dense  # noqa: E402

P = ref.table1_reduced()
ARGS = (P["kn"], P["gamma_n"], P["gamma_t"], P["mu"])


# --------------------------------------------------------------------------
# configurations
# --------------------------------------------------------------------------


def drum_like(seed, n_mobile=300, spacing=1.1):
    """150 wall disks on the 150-gon of side d_w plus a hexagonal pile at the
    bottom that overlaps the walls and itself slightly."""
    rng = np.random.default_rng(seed)
    xw, R = ref.drum_walls(150, D_W)
    xm = ref.hex_pile(n_mobile, spacing, R - 0.5 * D_W - 0.45, rng=rng, jitter=0.04)
    dm = ref.bidisperse_diameters(n_mobile, rng=rng)
    vm = rng.normal(0.0, 1.0, size=(n_mobile, 2)) * 10.0 ** rng.uniform(-1, 0.5, size=(n_mobile, 1))
    x = np.concatenate([xm, xw])
    d = np.concatenate([dm, np.full(150, D_W)])
    w = np.concatenate([np.zeros(n_mobile, bool), np.ones(150, bool)])
    omega = 0.05
    vw = omega * np.stack([-xw[:, 1], xw[:, 0]], axis=1)
    v = np.concatenate([vm, vw])
    return x, v, d, w


# --------------------------------------------------------------------------
# Table 1
# --------------------------------------------------------------------------


def test_table1_reduced_matches_printed_values():
    for key_calc, key_print in [("kn", "kn"), ("gamma_n", "gamma_n"), ("gamma_t", "gamma_t"), ("d_large", "d_l"),
                                ("d_wall", "d_w"), ("h", "h"), ("rho", "rho")]:
        assert P[key_calc] == pytest.approx(ref.TABLE1_PRINTED_REDUCED[key_print], rel=5e-5), key_calc
    # g = 9.81 does not reproduce the printed k_n = 565.97
    assert ref.table1_reduced(9.81)["kn"] != pytest.approx(565.97, rel=5e-5)
    # drum diameter = twice the circumradius of the 150-gon of side d_w
    _, R = ref.drum_walls(150, D_W)
    assert 2 * R == pytest.approx(ref.TABLE1_PRINTED_REDUCED["d_drum"], rel=1e-4)
    # dt = 4e-5 s ~ tau/82 for two small disks
    mij = 0.5
    tau = math.pi / math.sqrt(P["kn"] / mij - P["gamma_n"] ** 2 / (4 * mij**2))
    assert 80 < tau / P["dt"] < 86


# --------------------------------------------------------------------------
# (a) reference: Newton's third law
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reference_newton_third_law(seed):
    x, v, d, w = random_dense(seed)
    f = ref.reference_forces(x, v, d, w, *ARGS)
    assert np.abs(f).max() > 0
    assert np.abs(f.sum(axis=0)).max() <= 1e-12 * np.abs(f).max()


def test_reference_newton_third_law_drum():
    x, v, d, w = drum_like(3)
    f = ref.reference_forces(x, v, d, w, *ARGS)
    assert np.abs(f.sum(axis=0)).max() <= 1e-12 * np.abs(f).max()


def test_reference_two_disk_by_hand():
    """One pair, computed by hand from Eq. (1); both tangential branches."""
    kn, gn, gt, mu = ARGS
    x = np.array([[0.0, 0.0], [0.9, 0.0]])  # r_01 = -0.9 e_x, n = -e_x, delta = -0.1
    for vy, branch in [(0.01, "viscous"), (5.0, "coulomb")]:
        v = np.array([[0.2, vy], [0.0, 0.0]])  # v.n = -0.2
        f = ref.reference_forces(x, v, np.ones(2), None, *ARGS)
        fn = -kn * (-0.1) * -1.0 - gn * (-0.2) * -1.0  # x-component
        ft = -min(gt * vy, mu * abs(kn * 0.1 + gn * 0.2))
        assert (gt * vy < mu * abs(kn * 0.1 + gn * 0.2)) == (branch == "viscous")
        np.testing.assert_allclose(f[0], [fn, ft], rtol=1e-14)
        np.testing.assert_allclose(f[1], [-fn, -ft], rtol=1e-14)
    # walls do not interact with walls; no contact when apart
    v = np.zeros((2, 2))
    assert np.all(ref.reference_forces(x, v, np.ones(2), np.array([True, True]), *ARGS) == 0)
    assert np.all(ref.reference_forces(np.array([[0, 0], [1.01, 0]]), v, np.ones(2), None, *ARGS) == 0)


# --------------------------------------------------------------------------
# (b) reference vs LAMMPS forces
# --------------------------------------------------------------------------


def _rel_err(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.mark.lammps
@needs_lmp
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lammps_forces_random_dense(seed):
    x, v, d, w = random_dense(seed)
    counts = ref.tangential_branch_counts(x, v, d, w, *ARGS)
    # both tangential branches occur, including Coulomb contacts where the
    # viscous normal part opposes the elastic one
    assert counts["viscous"] >= 10 and counts["coulomb"] >= 10, counts
    assert counts["coulomb_opposed"] >= 3, counts
    fr = ref.reference_forces(x, v, d, w, *ARGS)
    fl = lmp.lammps_forces(x, v, d, d**2, w, *ARGS)
    assert _rel_err(fl, fr) <= 1e-12


@pytest.mark.lammps
@needs_lmp
def test_lammps_forces_drum_like():
    x, v, d, w = drum_like(4)
    counts = ref.tangential_branch_counts(x, v, d, w, *ARGS)
    assert counts["viscous"] > 0 and counts["coulomb"] > 0, counts
    # contacts with the walls exist
    fr = ref.reference_forces(x, v, d, w, *ARGS)
    assert np.abs(fr[w]).max() > 0
    fl = lmp.lammps_forces(x, v, d, d**2, w, *ARGS)
    assert _rel_err(fl, fr) <= 1e-12


@pytest.mark.lammps
@needs_lmp
def test_lammps_failure_reports_log_tail(tmp_path):
    with pytest.raises(lmp.LammpsError, match="log tail") as exc:
        lmp._run_lmp(str(tmp_path), ["units lj", "this_is_not_a_command 1 2 3"])
    assert "this_is_not_a_command" in str(exc.value)


# --------------------------------------------------------------------------
# (c) LAMMPS trajectory: analytic head-on collision and the reference integrator
# --------------------------------------------------------------------------


@pytest.mark.lammps
@needs_lmp
@pytest.mark.parametrize("u", [0.3, 3.0])
def test_lammps_head_on_collision(u):
    kn, gn = P["kn"], P["gamma_n"]
    m = np.array([1.0, 1.0])
    mij = 0.5
    omega = math.sqrt(kn / mij - gn**2 / (4 * mij**2))
    tau = math.pi / omega
    e = math.exp(-gn * tau / (2 * mij))
    x = np.array([[-0.5, 0.0], [0.5, 0.0]])  # just touching
    v = np.array([[0.5 * u, 0.0], [-0.5 * u, 0.0]])
    dt = tau / 2000
    n = 4000
    T = n * dt
    xf, vf = lmp.lammps_trajectory(x, v, np.ones(2), m, None, *ARGS, dt, n, 0.0, (0.0, 0.0), 0.0, 0.3)
    u_out = vf[1, 0] - vf[0, 0]
    sep = xf[1, 0] - xf[0, 0]
    e_meas = u_out / u
    tau_meas = T - (sep - 1.0) / u_out  # free flight after the contact ended
    assert e_meas == pytest.approx(e, rel=5e-3)
    assert tau_meas == pytest.approx(tau, rel=5e-3)
    # momentum conservation, no transverse motion
    np.testing.assert_allclose(vf[:, 0].sum(), 0.0, atol=1e-12 * u)
    assert np.all(vf[:, 1] == 0) and np.all(xf[:, 1] == 0)


def _small_rotating_drum(seed, n_wall=30, n_mobile=25):
    rng = np.random.default_rng(seed)
    center = np.array([0.3, -0.2])
    xw, R = ref.drum_walls(n_wall, D_W, center=center)
    xm = ref.hex_pile(n_mobile, 1.2, R - 0.5 * D_W - 0.6, rng=rng, center=center, jitter=0.03)
    dm = ref.bidisperse_diameters(n_mobile, rng=rng)
    x = np.concatenate([xm, xw])
    d = np.concatenate([dm, np.full(n_wall, D_W)])
    w = np.concatenate([np.zeros(n_mobile, bool), np.ones(n_wall, bool)])
    v = np.zeros_like(x)
    v[:n_mobile] = rng.normal(0.0, 0.5, size=(n_mobile, 2))
    return x, v, d, d**2, w, center


@pytest.mark.lammps
@needs_lmp
def test_lammps_trajectory_matches_reference_integrator():
    """Gravity, contacts with rotating walls, mobile-mobile contacts: LAMMPS
    fix nve + fix move variable vs the reference velocity Verlet."""
    x, v, d, m, w, c = _small_rotating_drum(0)
    omega, dt, n, g = 0.4, P["dt"], 300, 1.0
    xr, vr = ref.reference_trajectory(x, v, d, m, w, *ARGS, dt, n, g, c, omega)
    xl, vl = lmp.lammps_trajectory(x, v, d, m, w, *ARGS, dt, n, g, c, omega, 0.3)
    # walls: exact rigid rotation
    ang = omega * n * dt
    rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    xw_exact = c + (x[w] - c) @ rot.T
    np.testing.assert_allclose(xl[w], xw_exact, rtol=0, atol=1e-13)
    vw_exact = omega * np.stack([-(xw_exact[:, 1] - c[1]), xw_exact[:, 0] - c[0]], axis=1)
    np.testing.assert_allclose(vl[w], vw_exact, rtol=0, atol=1e-13)
    # mobile disks moved and touched things, and both integrators agree
    assert np.abs(xr[~w] - x[~w]).max() > 0.05
    np.testing.assert_allclose(xl, xr, rtol=0, atol=1e-9)
    np.testing.assert_allclose(vl, vr, rtol=0, atol=1e-9 * max(1.0, np.abs(vr).max()))


@pytest.mark.lammps
@needs_lmp
def test_lammps_time_per_step_runs():
    x, v, d, m, w, c = _small_rotating_drum(1)
    t = lmp.lammps_time_per_step(x, v, d, m, w, *ARGS, P["dt"], 200, 1.0, c, 0.1, 0.3, warmup=50)
    assert 0 < t < 1e-2
