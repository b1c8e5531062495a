"""The contact law, Eq. (1), as the engine integrates it (Issue 2): two-disk collisions against
the closed form of the damped oscillator, both tangential branches, Newton's third law, and the
public ``contact_forces`` against the NumPy reference and against LAMMPS.

Reduced units throughout (length d_s, mass m_s, time sqrt(d_s/g)).

Integrator facts used for the tolerances (velocity Verlet in the LAMMPS ``fix nve`` form, the
force evaluated from the half-kicked velocity v' = v_{n+1} - (dt/2) a_{n+1}):

* For the linear normal force this scheme is *exactly* the implicit velocity Verlet of the same
  oscillator with the effective mass m' = m_ij - gamma_n dt / 2, so it is first order in dt with
  respect to the paper's m_ij (relative shift gamma_n dt / (2 m_ij) = 1.0 % for two small disks)
  and second order, O((omega dt)^2), with respect to m'.
* Eq. (1) jumps at delta = 0 (the viscous force -gamma_n v_n does not vanish there).  The step in
  which the disks separate therefore misplaces up to (dt/2) gamma_n |v_n| of impulse: a relative
  error of up to gamma_n dt / (2 m_ij) on the outgoing velocity, depending on where in the step
  the contact ends.  (The same holds for LAMMPS; see test_engine.py.)
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

import reference as ref
from conftest import (D_L, D_S, free_model, needs_lmp, params_dict, random_dense)
from granchaos import ContactParams, contact_forces
from granchaos.stepping import advance, new_state
from granchaos.kernels.contact import COULOMB, VISCOUS, pair_force

MODEL = free_model()
KN, GN, GT, MU = MODEL.contact_params


def oscillator(m_ij: float):
    """omega, beta, tau = pi/omega and e = exp(-beta tau) of the normal contact (Section II.2)."""
    omega = math.sqrt(KN / m_ij - GN**2 / (4 * m_ij**2))
    beta = GN / (2 * m_ij)
    tau = math.pi / omega
    return omega, beta, tau, math.exp(-beta * tau)


def two_disks(model, d1: float, u_n: float, v_t: float = 0.0):
    """Disk 0 (d_s) at the origin and disk 1 (diameter d1) just touching it on the +x side,
    approaching with relative velocity v_1 - v_0 = (-u_n, v_t), zero total momentum."""
    d0 = D_S
    m0, m1 = d0**2, d1**2
    cd = 0.5 * (d0 + d1)
    pos = np.array([[0.0, 0.0], [cd, 0.0]])
    vrel = np.array([-u_n, v_t])
    vel = np.array([-vrel * m1 / (m0 + m1), vrel * m0 / (m0 + m1)])
    return new_state(model, pos, np.array([d0, d1]), vel), m0 * m1 / (m0 + m1), cd


def head_on(d1: float, u: float, dt_factor: float = 1.0):
    """Run a head-on collision well past its end; measure tau and e from the free flight after it.

    The disks touch at t = 0.  After separation they fly freely, so the end of the contact is
    t_end = T - (sep - cd) / u_out: no resolution limit of one step.
    """
    model = free_model(dt_factor)
    state, m_ij, cd = two_disks(model, d1, u)
    tau = oscillator(m_ij)[2]
    nsteps = int(round(1.6 * tau / model.dt))
    rec = advance(state, model, nsteps, 0.0)
    assert rec.contacts[0] == 1 and rec.contacts[-1] == 0  # the contact began and ended
    u_out = state.vel[1, 0] - state.vel[0, 0]
    sep = state.pos[1, 0] - state.pos[0, 0]
    assert u_out > 0 and sep > cd
    tau_meas = nsteps * model.dt - (sep - cd) / u_out
    return dict(model=model, state=state, m_ij=m_ij, tau=tau_meas, e=u_out / u, rec=rec)


# ---------------------------------------------------------------------------------------------
# head-on collisions: contact time and restitution
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("d1", [D_S, D_L], ids=["small-small", "small-large"])
def test_head_on_contact_time_and_restitution(d1):
    res = head_on(d1, u=1.0)
    m_ij, dt = res["m_ij"], res["model"].dt
    omega, _, tau, e = oscillator(m_ij)  # the paper's closed form
    _, _, tau_mod, e_mod = oscillator(m_ij - 0.5 * GN * dt)  # what the scheme integrates
    step_bound = GN * dt / (2 * m_ij)  # impulse misplaced in the separation step (see top)
    odt2 = (omega * dt) ** 2
    # contact time: within 0.5 % of pi/omega at the default dt (measured: -0.47 % small-small,
    # -0.41 % small-large), and within O((omega dt)^2) of the scheme's effective oscillator
    assert res["tau"] == pytest.approx(tau, rel=5e-3)
    assert res["tau"] == pytest.approx(tau_mod, rel=odt2)
    # restitution: the separation-step error allows up to gamma_n dt/(2 m_ij) (1.0 % / 0.87 %);
    # measured -0.67 % / +0.86 % against e(m'), i.e. -1.1 % / +0.5 % against the paper's e.
    assert res["e"] == pytest.approx(e_mod, rel=step_bound + odt2)
    # momentum is conserved and nothing moves sideways
    s = res["state"]
    p = s.vel[0] / s.inv_mass[0] + s.vel[1] / s.inv_mass[1]
    assert np.abs(p).max() <= 1e-14
    assert np.all(s.vel[:, 1] == 0) and np.all(s.pos[:, 1] == 0)


@pytest.mark.parametrize("d1", [D_S, D_L], ids=["small-small", "small-large"])
def test_head_on_converges_to_closed_form(d1):
    """With dt/8 both tau and e are within 0.5 % of the paper's pi/omega and exp(-gamma_n tau/2m)
    (measured 0.06 % / 0.17 % small-small): the default-dt deviation is discretisation only."""
    res = head_on(d1, u=1.0, dt_factor=0.125)
    _, _, tau, e = oscillator(res["m_ij"])
    assert res["tau"] == pytest.approx(tau, rel=5e-3)
    assert res["e"] == pytest.approx(e, rel=5e-3)


def test_restitution_independent_of_impact_speed():
    """The linear spring-dashpot is scale free: e and tau do not depend on the impact speed."""
    slow, fast = head_on(D_S, u=0.01), head_on(D_S, u=3.0)
    assert slow["e"] == pytest.approx(fast["e"], rel=1e-9)
    assert slow["tau"] == pytest.approx(fast["tau"], rel=1e-9)


# ---------------------------------------------------------------------------------------------
# oblique collisions: the Coulomb and the viscous branch of the tangential force
# ---------------------------------------------------------------------------------------------


def oblique(d1: float, u_n: float, v_t: float):
    """Integrate an oblique collision one step at a time; per step, record the engine's force on
    disk 1 in its instantaneous (n, t) frame and the branch Eq. (1) takes at the velocities the
    engine used (the half-kicked ones), checked against ``contact_forces``."""
    model = MODEL
    state, m_ij, cd = two_disks(model, d1, u_n, v_t)
    dt = model.dt
    p1_before = state.vel[1] / state.inv_mass[1]
    f0 = state.force[1].copy()  # F(r_0, v_0): the contact starts exactly at t = 0
    steps = []
    max_law_err = 0.0
    nsteps = int(round(1.6 * oscillator(m_ij)[2] / dt))
    angle0 = None
    for _ in range(nsteps):
        advance(state, model, 1, 0.0)
        r = state.pos[1] - state.pos[0]
        n = r / np.linalg.norm(r)
        t = np.array([-n[1], n[0]])
        vh = state.vel - 0.5 * dt * state.inv_mass[:, None] * state.force  # no gravity here
        f = state.force[1]
        # the engine's stored force is Eq. (1) at (r_{n+1}, v'): contact_forces reproduces it
        f_api = contact_forces(state.pos, vh, state.diam, params=params_dict(model))
        max_law_err = max(max_law_err, np.abs(f_api - state.force).max())
        rv = vh[1] - vh[0]
        _, _, delta, branch = pair_force(r[0], r[1], rv[0], rv[1], 0.5 * state.diam.sum(),
                                         KN, GN, GT, MU)
        if branch == 0:
            assert np.all(f == 0)
            continue
        if angle0 is None:
            angle0 = math.atan2(n[1], n[0])
        steps.append(dict(fn=f @ n, ft=f @ t, vt=rv @ t, branch=branch,
                          angle=math.atan2(n[1], n[0])))
    assert state.force[1] @ state.force[1] == 0  # separated at the end
    dp = state.vel[1] / state.inv_mass[1] - p1_before
    # the impulse of |f_n| and of f_t in the instantaneous frame, with the trapezoid weights of
    # velocity Verlet (the t = 0 force enters with dt/2; F = 0 after separation)
    w = np.full(len(steps), dt)
    abs_fn = np.array([s["fn"] for s in steps])
    ft = np.array([s["ft"] for s in steps])
    j_abs_n = 0.5 * dt * abs(f0 @ np.array([1.0, 0.0])) + np.sum(w * np.abs(abs_fn))
    j_t = 0.5 * dt * (f0 @ np.array([0.0, 1.0])) + np.sum(w * ft)
    rotation = max(abs(s["angle"] - angle0) for s in steps)
    return dict(steps=steps, dp=dp, j_abs_n=j_abs_n, j_t=j_t, m_ij=m_ij, law_err=max_law_err,
                fmax=np.abs(abs_fn).max(), rotation=rotation)


def abs_normal_impulse_ratio(m_ij: float) -> float:
    """Closed form of  int |f_n| dt / int f_n dt  over one head-on contact.

    f_n = k x + gamma x' = -m x'' for the overlap x(t) = (u/omega) e^{-beta t} sin(omega t).
    The force turns attractive (f_n < 0, Eq. (1) does not clamp it) at t* where x'' = 0, so
    int f_n = m u (1 + e) and int |f_n| = m (u (1 - e) + 2 |x'(t*)|).
    """
    omega, beta, _, e = oscillator(m_ij)
    t_star = (math.pi + math.atan(2 * beta * omega / (beta**2 - omega**2))) / omega
    wt = omega * t_star
    xdot = math.exp(-beta * t_star) * (math.cos(wt) - beta / omega * math.sin(wt))  # per unit u
    return ((1 - e) + 2 * abs(xdot)) / (1 + e)


def test_abs_normal_impulse_closed_form():
    m_ij = 0.5
    omega, beta, tau, _ = oscillator(m_ij)

    def f_n(t):
        x = math.exp(-beta * t) * math.sin(omega * t) / omega
        xd = math.exp(-beta * t) * (math.cos(omega * t) - beta / omega * math.sin(omega * t))
        return KN * x + GN * xd

    t_star = brentq(f_n, 0.5 * tau, tau, xtol=1e-15)  # f_n turns attractive here
    num = quad(lambda t: abs(f_n(t)), 0, tau, limit=200, points=[t_star], epsabs=0, epsrel=1e-13)[0]
    den = quad(f_n, 0, tau, limit=200, epsabs=0, epsrel=1e-13)[0]
    assert num / den == pytest.approx(abs_normal_impulse_ratio(m_ij), rel=1e-10)
    assert den == pytest.approx(m_ij * (1 + math.exp(-beta * tau)), rel=1e-10)  # u = 1


@pytest.mark.parametrize("d1", [D_S, D_L], ids=["small-small", "small-large"])
def test_oblique_sliding_at_coulomb_cap(d1):
    """Tangential speed 3x the normal one: the contact slides at the Coulomb cap all along.

    Per step |f_t| = mu |f_n| (rounding).  The tangential impulse is therefore mu times the
    impulse of |f_n| -- not of f_n: Eq. (1) lets f_n turn attractive at the end of the contact, so
    J_t / (mu J_n) = int|f_n| / int f_n = 1.0918 (closed form with m', small-small), 9 % above 1.
    Tolerance of the momentum-based ratio: the separation-step error of both impulses,
    gamma_n dt e / (m_ij (1 + e)) each way (0.3 %), plus (omega dt)^2, plus the rotation phi of
    the contact normal during the contact (tangential and normal impulses mix by phi/mu).
    """
    u_n, v_t = 1e-3, 3e-3  # small speeds keep the normal rotation ~3e-4 rad
    res = oblique(d1, u_n, v_t)
    steps = res["steps"]
    assert len(steps) > 60
    assert all(s["branch"] == COULOMB for s in steps)
    assert res["law_err"] <= 1e-12 * res["fmax"]
    cap_err = max(abs(abs(s["ft"]) - MU * abs(s["fn"])) for s in steps)
    assert cap_err <= 1e-12 * res["fmax"]
    # friction opposes sliding: v_t > 0 (disk 1 moves +y relative to disk 0) -> f_t < 0
    assert all(s["ft"] < 0 for s in steps if s["fn"] != 0)
    # tangential impulse = mu x impulse of |f_n|, in the instantaneous frame
    assert abs(res["j_t"]) == pytest.approx(MU * res["j_abs_n"], rel=1e-12)
    # and from the momentum change of the disk (lab frame, normal ~ x)
    dt = MODEL.dt
    m_ij = res["m_ij"]
    omega, _, _, e = oscillator(m_ij)
    phi = res["rotation"]
    assert phi < 1e-3
    ratio = abs(res["dp"][1]) / (MU * res["dp"][0])
    tol = GN * dt * e / (m_ij * (1 + e)) + (omega * dt) ** 2 + phi / MU
    assert ratio == pytest.approx(abs_normal_impulse_ratio(m_ij - 0.5 * GN * dt), rel=tol)
    assert ratio > 1.05  # the attractive tail makes J_t exceed mu J_n (by 9 %)
    # the normal impulse itself is m_ij u (1 + e') within the separation-step bound
    e_mod = oscillator(m_ij - 0.5 * GN * dt)[3]
    assert res["dp"][0] == pytest.approx(m_ij * u_n * (1 + e_mod), rel=GN * dt / (2 * m_ij) + phi)


@pytest.mark.parametrize("d1", [D_S, D_L], ids=["small-small", "small-large"])
def test_oblique_viscous_branch(d1):
    """Tangential speed 0.1x the normal one: f_t = -gamma_t v_t at every step of the contact
    except the few around the zero of f_n, where the cap mu|f_n| -> 0 must take over; the
    tangential impulse stays far below mu x the normal impulse."""
    u_n, v_t = 1e-3, 1e-4
    res = oblique(d1, u_n, v_t)
    steps = res["steps"]
    viscous = [s for s in steps if s["branch"] == VISCOUS]
    coulomb = [s for s in steps if s["branch"] == COULOMB]
    assert len(viscous) >= 0.9 * len(steps) and len(steps) > 60
    assert res["law_err"] <= 1e-12 * res["fmax"]
    scale = GT * max(abs(s["vt"]) for s in steps)
    for s in viscous:
        assert abs(s["ft"] + GT * s["vt"]) <= 1e-12 * scale
        assert GT * abs(s["vt"]) <= MU * abs(s["fn"])
    for s in coulomb:  # near f_n = 0 only
        assert abs(abs(s["ft"]) - MU * abs(s["fn"])) <= 1e-12 * res["fmax"]
        assert abs(s["fn"]) < 0.2 * res["fmax"]
    assert abs(res["dp"][1]) < 0.5 * MU * res["dp"][0]
    assert abs(res["j_t"]) < MU * res["j_abs_n"]


# ---------------------------------------------------------------------------------------------
# Newton's third law and the NumPy reference on random dense configurations
# ---------------------------------------------------------------------------------------------

ARGS = (KN, GN, GT, MU)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_newton_third_law_random_dense(seed):
    x, v, d, w = random_dense(seed)
    f = contact_forces(x, v, d, is_wall=w)
    assert np.abs(f).max() > 0 and np.abs(f[w]).max() > 0  # walls take part
    assert np.abs(f.sum(axis=0)).max() <= 1e-12 * np.abs(f).max()


def test_newton_third_law_drum(flowing):
    s = flowing.state
    f = contact_forces(s.pos, s.vel, s.diam, is_wall=s.is_wall)
    assert np.abs(f.sum(axis=0)).max() <= 1e-12 * np.abs(f).max()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_contact_forces_match_reference_random_dense(seed):
    x, v, d, w = random_dense(seed)
    counts = ref.tangential_branch_counts(x, v, d, w, *ARGS)
    assert counts["viscous"] >= 10 and counts["coulomb"] >= 10, counts
    assert counts["coulomb_opposed"] >= 1, counts
    fr = ref.reference_forces(x, v, d, w, *ARGS)
    fe = contact_forces(x, v, d, is_wall=w, params=ContactParams(*ARGS))
    assert np.abs(fe - fr).max() <= 1e-12 * np.abs(fr).max()


def test_contact_forces_match_reference_flowing_drum(flowing):
    s = flowing.state
    counts = ref.tangential_branch_counts(s.pos, s.vel, s.diam, s.is_wall, *ARGS)
    assert counts["viscous"] > 1000 and counts["coulomb"] >= 10, counts
    fr = ref.reference_forces(s.pos, s.vel, s.diam, s.is_wall, *ARGS)
    fe = contact_forces(s.pos, s.vel, s.diam, is_wall=s.is_wall)
    assert np.abs(fe - fr).max() <= 1e-12 * np.abs(fr).max()


def test_contact_forces_defaults_are_table1():
    x, v, d, w = random_dense(5)
    np.testing.assert_array_equal(contact_forces(x, v, d, is_wall=w),
                                  contact_forces(x, v, d, is_wall=w, params=params_dict(MODEL)))
    assert ContactParams.table1().as_tuple() == pytest.approx((565.97, 8.7308, 6.8927, 0.44),
                                                              rel=5e-5)


# ---------------------------------------------------------------------------------------------
# contact_forces against LAMMPS on drum configurations
# ---------------------------------------------------------------------------------------------


def _masses(state):
    return np.where(state.is_wall == 1, state.diam**2, 1.0 / np.maximum(state.inv_mass, 1e-300))


def _rotating_settled(settled, rng_seed=None):
    """The settled drum with the walls moving at the Table 1 rotation (after 200 steps of it),
    optionally with random mobile velocities of 0.01..3 so that both branches occur."""
    s = settled.state
    advance(s, settled.model, 200, settled.model.omega)
    if rng_seed is not None:
        rng = np.random.default_rng(rng_seed)
        n = s.n_mobile
        s.vel[:n] = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-2, 0.5, size=(n, 1))
    return s


@pytest.mark.lammps
@needs_lmp
@pytest.mark.parametrize("case", ["settled-rotating", "settled-random-velocities", "flowing"])
def test_contact_forces_match_lammps_drum(case, settled, flowing):
    from peers import lammps as lmp

    if case == "flowing":
        s = flowing.state
    else:
        s = _rotating_settled(settled, 7 if case == "settled-random-velocities" else None)
    wall = s.is_wall.astype(bool)
    assert np.abs(s.vel[wall]).min() > 0  # the walls move
    counts = ref.tangential_branch_counts(s.pos, s.vel, s.diam, wall, *ARGS)
    if case != "settled-rotating":
        assert counts["viscous"] > 0 and counts["coulomb"] > 0, counts
    fe = contact_forces(s.pos, s.vel, s.diam, is_wall=wall)
    fl = lmp.lammps_forces(s.pos, s.vel, s.diam, _masses(s), wall, *ARGS)
    assert np.abs(fe[wall]).max() > 0
    assert np.abs(fe - fl).max() <= 1e-12 * np.abs(fl).max()
