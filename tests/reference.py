"""Slow, obviously-correct pure-NumPy reference of the contact force, Eq. (1) of
Maghsoodi & Luijten (2016), plus small geometry helpers for tests.

Everything here is in reduced units (length = small-disk diameter d_s,
mass = small-disk mass m_s, energy = m_s g d_s, time = sqrt(d_s / g)).

Eq. (1): for disks i, j with r_ij = r_i - r_j, delta = |r_ij| - (d_i + d_j)/2,
a contact exists iff delta <= 0, and then the force on i by j is

    f_ij = (-k_n delta n - gamma_n v_n) - min(gamma_t |v_t|, mu |f_n|) v_t/|v_t|

with n = r_ij/|r_ij|, v = v_i - v_j, v_n = (v.n) n, v_t = v - v_n and
|f_n| = |-k_n delta - gamma_n (v.n)| (the whole normal force, not clamped).
Disks do not rotate, so there is no rotational contribution to v_t.

This module deliberately has no dependency on the granchaos package.
"""

from __future__ import annotations

import math

import numpy as np

# --------------------------------------------------------------------------
# Table 1 (SI) and its reduced-unit conversion
# --------------------------------------------------------------------------

#: SI values of Table 1.
TABLE1_SI = {
    "d_s": 1.2000e-2,  # m, small disk diameter
    "d_l": 1.4000e-2,  # m, large disk diameter
    "d_w": 1.6615e-2,  # m, wall disk diameter
    "h": 6.3500e-3,  # m, disk height
    "d_drum": 7.9339e-1,  # m, drum diameter
    "rho": 1060.0,  # kg/m^3
    "k_n": 352.1,  # N/m
    "gamma_n": 0.19,  # kg/s
    "gamma_t": 0.15,  # kg/s
    "mu": 0.44,
    "n_wall": 150,
    "n_mobile": 736,
}

#: Reduced values as printed in Table 1 (5 significant figures).
TABLE1_PRINTED_REDUCED = {
    "d_s": 1.0,
    "d_l": 1.1667,
    "d_w": 1.3846,
    "h": 0.52917,
    "d_drum": 66.115,
    "rho": 2.4061,
    "kn": 565.97,
    "gamma_n": 8.7308,
    "gamma_t": 6.8927,
}

#: Standard gravity; this value (not 9.81) reproduces Table 1's reduced
#: k_n, gamma_n, gamma_t to all printed digits.
G_SI = 9.80665


def table1_reduced(g: float = G_SI) -> dict:
    """Reduced-unit parameters computed exactly from the SI values of Table 1.

    m_s = rho * pi * (d_s/2)^2 * h, t0 = sqrt(d_s/g);
    k_n -> k_n d_s / (m_s g), gamma -> gamma t0 / m_s.
    Diameters are in units of d_s, masses in units of m_s ((d/d_s)^2, disk mass
    proportional to area), and ``dt`` is the paper's 4e-5 s time step.
    """
    si = TABLE1_SI
    d_s = si["d_s"]
    m_s = si["rho"] * math.pi * (d_s / 2.0) ** 2 * si["h"]
    t0 = math.sqrt(d_s / g)
    d_small = 1.0
    d_large = si["d_l"] / d_s
    d_wall = si["d_w"] / d_s
    return {
        "kn": si["k_n"] * d_s / (m_s * g),
        "gamma_n": si["gamma_n"] * t0 / m_s,
        "gamma_t": si["gamma_t"] * t0 / m_s,
        "mu": si["mu"],
        "d_small": d_small,
        "d_large": d_large,
        "d_wall": d_wall,
        "m_small": d_small**2,
        "m_large": d_large**2,
        "m_wall": d_wall**2,
        "h": si["h"] / d_s,
        "rho": si["rho"] * d_s**3 / m_s,
        "d_drum": si["d_drum"] / d_s,
        "n_wall": si["n_wall"],
        "n_mobile": si["n_mobile"],
        "dt": 4e-5 / t0,
        "g": 1.0,
        # drum period T = 900 s; positive omega = counterclockwise
        "omega_drum": 2.0 * math.pi / (900.0 / t0),
        "m_s_SI": m_s,
        "t0_SI": t0,
        "g_SI": g,
    }


# --------------------------------------------------------------------------
# The reference force
# --------------------------------------------------------------------------


def reference_forces(positions, velocities, diameters, is_wall, kn, gamma_n, gamma_t, mu):
    """Contact forces of Eq. (1) on every disk (no gravity), shape (M, 2).

    O(M^2) explicit pair loop over i < j; pairs where both disks are walls are
    skipped.  ``is_wall`` may be None (no walls).
    """
    x = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    d = np.asarray(diameters, dtype=np.float64)
    m = x.shape[0]
    assert x.shape == (m, 2) and v.shape == (m, 2) and d.shape == (m,)
    if is_wall is None:
        wall = np.zeros(m, dtype=bool)
    else:
        wall = np.asarray(is_wall, dtype=bool)
        assert wall.shape == (m,)

    forces = np.zeros((m, 2), dtype=np.float64)
    for i in range(m):
        # cheap cull so the explicit loop only visits near pairs; the exact
        # contact test is still done below, pair by pair.
        js = np.arange(i + 1, m)
        near = np.sum((x[js] - x[i]) ** 2, axis=1) <= (0.5 * (d[js] + d[i])) ** 2 * 1.01
        for j in js[near]:
            if wall[i] and wall[j]:
                continue
            rx = x[i, 0] - x[j, 0]
            ry = x[i, 1] - x[j, 1]
            r = math.sqrt(rx * rx + ry * ry)
            delta = r - 0.5 * (d[i] + d[j])
            if delta > 0.0:
                continue
            nx = rx / r
            ny = ry / r
            vx = v[i, 0] - v[j, 0]
            vy = v[i, 1] - v[j, 1]
            vdotn = vx * nx + vy * ny
            vnx = vdotn * nx
            vny = vdotn * ny
            vtx = vx - vnx
            vty = vy - vny
            # normal force: elastic + viscous
            fnx = -kn * delta * nx - gamma_n * vnx
            fny = -kn * delta * ny - gamma_n * vny
            fn_mag = abs(-kn * delta - gamma_n * vdotn)
            # tangential force: viscous, capped by Coulomb
            vt = math.sqrt(vtx * vtx + vty * vty)
            if vt == 0.0:
                ftx = 0.0
                fty = 0.0
            else:
                ft_mag = min(gamma_t * vt, mu * fn_mag)
                ftx = -ft_mag * vtx / vt
                fty = -ft_mag * vty / vt
            forces[i, 0] += fnx + ftx
            forces[i, 1] += fny + fty
            forces[j, 0] -= fnx + ftx
            forces[j, 1] -= fny + fty
    return forces


def tangential_branch_counts(positions, velocities, diameters, is_wall, kn, gamma_n, gamma_t, mu):
    """Classify the contacts of a configuration by tangential branch of Eq. (1).

    Returns a dict with
      ``contacts``: number of contacting pairs (wall-wall excluded),
      ``viscous``: gamma_t|v_t| < mu|f_n| (viscous branch),
      ``coulomb``: gamma_t|v_t| > mu|f_n| (Coulomb cap active),
      ``coulomb_opposed``: Coulomb contacts whose elastic (-k_n delta) and
        viscous (-gamma_n v.n) normal parts have opposite signs (v.n > 0);
        there the cap mu|elastic + viscous| differs most from mu|elastic| or
        mu(|elastic| + |viscous|), so these contacts pin down which one is used.
    """
    x = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    d = np.asarray(diameters, dtype=np.float64)
    m = x.shape[0]
    wall = np.zeros(m, dtype=bool) if is_wall is None else np.asarray(is_wall, dtype=bool)
    out = {"contacts": 0, "viscous": 0, "coulomb": 0, "coulomb_opposed": 0}
    for i in range(m):
        js = np.arange(i + 1, m)
        near = np.sum((x[js] - x[i]) ** 2, axis=1) <= (0.5 * (d[js] + d[i])) ** 2 * 1.01
        for j in js[near]:
            if wall[i] and wall[j]:
                continue
            rij = x[i] - x[j]
            r = math.hypot(rij[0], rij[1])
            delta = r - 0.5 * (d[i] + d[j])
            if delta > 0.0:
                continue
            out["contacts"] += 1
            n = rij / r
            vij = v[i] - v[j]
            vdotn = float(np.dot(vij, n))
            vt = float(np.linalg.norm(vij - vdotn * n))
            fn = abs(-kn * delta - gamma_n * vdotn)
            if gamma_t * vt < mu * fn:
                out["viscous"] += 1
            elif gamma_t * vt > mu * fn:
                out["coulomb"] += 1
                if vdotn > 0.0:  # separating: viscous part opposes elastic part
                    out["coulomb_opposed"] += 1
    return out


def reference_trajectory(
    positions, velocities, diameters, masses, is_wall, kn, gamma_n, gamma_t, mu, dt, nsteps, g, center, omega
):
    """Velocity Verlet in the LAMMPS ``fix nve`` form with Eq. (1) forces:
    half kick, drift, walls placed at t+dt (exact rigid rotation about
    ``center`` at angular velocity ``omega``, counterclockwise > 0), force,
    half kick.  Gravity g along -y acts on mobile disks only.  Wall input
    velocities are replaced by omega z x (r - center).  Returns (x, v).
    """
    x = np.array(positions, dtype=np.float64)
    v = np.array(velocities, dtype=np.float64)
    d = np.asarray(diameters, dtype=np.float64)
    ms = np.asarray(masses, dtype=np.float64)
    m = x.shape[0]
    wall = np.zeros(m, dtype=bool) if is_wall is None else np.asarray(is_wall, dtype=bool)
    mob = ~wall
    c = np.asarray(center, dtype=np.float64)
    r0 = x[wall] - c

    def place_walls(t):
        ca, sa = math.cos(omega * t), math.sin(omega * t)
        rx = r0[:, 0] * ca - r0[:, 1] * sa
        ry = r0[:, 0] * sa + r0[:, 1] * ca
        x[wall, 0] = c[0] + rx
        x[wall, 1] = c[1] + ry
        v[wall, 0] = -omega * ry
        v[wall, 1] = omega * rx

    def accel():
        f = reference_forces(x, v, d, wall, kn, gamma_n, gamma_t, mu)
        a = f[mob] / ms[mob, None]
        a[:, 1] -= g
        return a

    place_walls(0.0)
    a = accel()
    for step in range(int(nsteps)):
        v[mob] += 0.5 * dt * a
        x[mob] += dt * v[mob]
        place_walls((step + 1) * dt)
        a = accel()
        v[mob] += 0.5 * dt * a
    return x, v


# --------------------------------------------------------------------------
# Drum geometry helpers
# --------------------------------------------------------------------------


def drum_walls(n_wall: int = 150, d_wall: float = 16.615 / 12.0, center=(0.0, 0.0)):
    """Wall-disk centres on a regular n-gon of side d_wall about ``center``.

    Returns (positions (n, 2), circumradius R = d_wall / (2 sin(pi/n))).
    """
    R = d_wall / (2.0 * math.sin(math.pi / n_wall))
    phi = 2.0 * math.pi * np.arange(n_wall) / n_wall
    c = np.asarray(center, dtype=np.float64)
    pos = np.stack([c[0] + R * np.cos(phi), c[1] + R * np.sin(phi)], axis=1)
    return pos, R


def hex_pile(n_mobile, spacing, r_max, rng=None, center=(0.0, 0.0), jitter=0.0):
    """Centres of ``n_mobile`` disks on a hexagonal grid filling the bottom of a
    disk of radius ``r_max`` (centres within r_max of ``center``), lowest rows
    first.  Optional uniform jitter of amplitude ``jitter`` per coordinate.
    """
    c = np.asarray(center, dtype=np.float64)
    dy = spacing * math.sqrt(3.0) / 2.0
    pts = []
    row = 0
    y = -r_max
    while len(pts) < n_mobile and y <= r_max:
        half = math.sqrt(max(r_max**2 - y**2, 0.0))
        off = 0.5 * spacing if row % 2 else 0.0
        xs = np.arange(-half + off, half + 1e-12, spacing)
        for xv in xs:
            if xv * xv + y * y <= r_max * r_max and len(pts) < n_mobile:
                pts.append((xv, y))
        row += 1
        y += dy
    if len(pts) < n_mobile:
        raise ValueError("pile does not fit in the drum")
    pts = np.asarray(pts, dtype=np.float64)
    if jitter > 0.0:
        rng = np.random.default_rng(rng)
        pts = pts + rng.uniform(-jitter, jitter, size=pts.shape)
    return pts + c


def bidisperse_diameters(n_mobile, rng=None, d_small=1.0, d_large=14.0 / 12.0):
    """1:1 bidisperse diameters in random order (first half small, shuffled)."""
    rng = np.random.default_rng(rng)
    d = np.where(np.arange(n_mobile) < n_mobile // 2, d_small, d_large).astype(np.float64)
    rng.shuffle(d)
    return d


# --------------------------------------------------------------------------
# Static friction (tangential spring with history) and rotation: one force call
# --------------------------------------------------------------------------


def reference_frictional_forces(positions, velocities, spins, diameters, is_wall, history,
                                kn, gamma_n, gamma_t, mu, kt, dt, spring=True, update=True):
    """Forces (M, 2), z torques (M,) and the new history {(i, j): xi (2,)} of one force call of
    granchaos's frictional model (docs/friction.md), by an explicit O(M^2) loop over i < j.

    ``history`` maps pairs (i, j), i < j, to their stored tangential displacement (absent = 0).
    spring=False is the viscous law with spin (LAMMPS linear_nohistory).  update=False is a setup
    call (xi not advanced by v_tr dt).
    """
    x = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    w = np.asarray(spins, dtype=np.float64)
    rad = 0.5 * np.asarray(diameters, dtype=np.float64)
    m = x.shape[0]
    wall = np.zeros(m, bool) if is_wall is None else np.asarray(is_wall, bool)
    forces = np.zeros((m, 2))
    torques = np.zeros(m)
    new_history = {}
    for i in range(m):
        for j in range(i + 1, m):
            if wall[i] and wall[j]:
                continue
            rij = x[i] - x[j]
            radsum = rad[i] + rad[j]
            if rij @ rij >= radsum * radsum:
                continue  # open: no force, history erased
            r = math.sqrt(rij @ rij)
            n = rij / r
            t_hat = np.array([-n[1], n[0]])
            delta = radsum - r
            vij = v[i] - v[j]
            v_t = vij - (vij @ n) * n
            # contact-point velocities: v_i - R_i w_i t_hat and v_j + R_j w_j t_hat
            v_tr = v_t - (rad[i] * w[i] + rad[j] * w[j]) * t_hat
            f_n = kn * delta - gamma_n * (vij @ n)
            f_c = mu * abs(f_n)
            if spring:
                xi = np.array(history.get((i, j), np.zeros(2)), dtype=np.float64)
                if update:
                    along_n = xi @ n
                    if abs(along_n) * kt > 1e-10 * f_c:
                        size = np.linalg.norm(xi)
                        proj = xi - along_n * n
                        pm = np.linalg.norm(proj)
                        xi = proj * (size / pm) if pm > 0 else np.zeros(2)
                    xi = xi + v_tr * dt
                f_t = -kt * xi - gamma_t * v_tr
                mag = np.linalg.norm(f_t)
                if mag > f_c:
                    if np.linalg.norm(xi) != 0.0:
                        xi = -(f_c * f_t / mag + gamma_t * v_tr) / kt
                        f_t = f_t * (f_c / mag)
                    else:
                        f_t = np.zeros(2)
                new_history[(i, j)] = xi
            else:
                vrel = np.linalg.norm(v_tr)
                f_t = np.zeros(2) if vrel == 0 else -min(f_c, gamma_t * vrel) * v_tr / vrel
            f = f_n * n + f_t
            forces[i] += f
            forces[j] -= f
            cross = n[0] * f_t[1] - n[1] * f_t[0]
            torques[i] -= (rad[i] - 0.5 * delta) * cross
            torques[j] -= (rad[j] - 0.5 * delta) * cross
    return forces, torques, new_history
