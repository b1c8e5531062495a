"""LAMMPS as an independent peer for the Eq. (1) contact model.

All inputs/outputs are reduced units (LAMMPS ``units lj``), float64 arrays.

The LAMMPS model
----------------
``pair_style granular`` with::

    pair_coeff * * hooke KN GAMMA_N tangential linear_nohistory XGT MU damping velocity

with ``XGT = GAMMA_T / GAMMA_N``.  In pair_granular.cpp (29Sep2021 = Debian
20220106):

* hooke:      Fne = kn * (radsum - r)                     (elastic, along n = (x_i-x_j)/r)
* damping velocity: damp_normal = 1, so Fdamp = -GAMMA_N * (v_ij . n)  (constant coefficient;
  the *default* damping model is viscoelastic, so ``damping velocity`` is required)
* Fntot = Fne + Fdamp (limit_damping off by default, so it is not clamped)
* Fncrit = |Fntot|, Fscrit = MU * Fncrit
* linear_nohistory: damp_tangential = XGT * GAMMA_N = GAMMA_T,
  fs = -min(Fscrit, GAMMA_T |vtr|) vtr/|vtr| (0 if |vtr| = 0),
  vtr = v_t - (R_i w_i + R_j w_j) x n, and w = 0 here.

This is Eq. (1) term for term.  Only difference: LAMMPS treats a pair as touching
iff r^2 < radsum^2 (strict), Eq. (1) iff delta <= 0; exact touching is measure-zero.

Disks never rotate: mobile disks use plain ``fix nve`` (omega is never integrated
and stays 0), wall disks are moved with ``fix move variable`` (which sets x and v
only, never omega).  Wall-wall pairs are removed with ``neigh_modify exclude type 2 2``
(mobile disks are type 1, walls type 2).  Per-atom masses are set with
``set atom ID mass`` after read_data (read_data would otherwise compute
4/3 pi r^3 density).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile

import numpy as np

LMP = os.environ.get("GRANCHAOS_LMP", "lmp")

__all__ = [
    "lmp_available",
    "lammps_forces",
    "lammps_frictional_run",
    "pair_coeff_line_friction",
    "lammps_trajectory",
    "lammps_ring_trajectory",
    "lammps_time_per_step",
    "lammps_timing",
    "drum_initial",
    "build_lammps_settled_drum",
    "LammpsError",
    "pair_coeff_line",
    "lammps_continue_from_data",
    "lammps_read_data_dump",
]


class LammpsError(RuntimeError):
    """LAMMPS failed; the message carries the tail of its log."""


def lmp_available() -> bool:
    return shutil.which(LMP) is not None


def _f(x) -> str:
    return "%.17g" % float(x)


def pair_coeff_line(kn, gamma_n, gamma_t, mu) -> str:
    """The exact pair_coeff command that reproduces Eq. (1)."""
    if gamma_n == 0.0:
        raise ValueError("linear_nohistory sets gamma_t = xgammat * gamma_n; gamma_n must be nonzero")
    return (
        f"pair_coeff * * hooke {_f(kn)} {_f(gamma_n)} "
        f"tangential linear_nohistory {_f(gamma_t / gamma_n)} {_f(mu)} damping velocity"
    )


# --------------------------------------------------------------------------
# input preparation
# --------------------------------------------------------------------------


def _prep(positions, velocities, diameters, masses, is_wall):
    x = np.ascontiguousarray(positions, dtype=np.float64)
    m = x.shape[0]
    if x.shape != (m, 2):
        raise ValueError("positions must be (M, 2)")
    v = np.ascontiguousarray(velocities, dtype=np.float64)
    d = np.ascontiguousarray(diameters, dtype=np.float64)
    ms = np.ascontiguousarray(masses, dtype=np.float64)
    w = np.zeros(m, dtype=bool) if is_wall is None else np.asarray(is_wall, dtype=bool)
    if v.shape != (m, 2) or d.shape != (m,) or ms.shape != (m,) or w.shape != (m,):
        raise ValueError("inconsistent input shapes")
    if np.any(d <= 0) or np.any(ms <= 0):
        raise ValueError("diameters and masses must be positive")
    return x, v, d, ms, w


def _write_data(path, x, v, d, w, pad, spin=None):
    m = x.shape[0]
    lo = x.min(axis=0) - pad
    hi = x.max(axis=0) + pad
    lines = [
        "granchaos peer configuration",
        "",
        f"{m} atoms",
        "2 atom types",
        "",
        f"{_f(lo[0])} {_f(hi[0])} xlo xhi",
        f"{_f(lo[1])} {_f(hi[1])} ylo yhi",
        "-0.5 0.5 zlo zhi",
        "",
        "Atoms # sphere",
        "",
    ]
    # atom-ID atom-type diameter density x y z ; density is overwritten by set mass
    for i in range(m):
        lines.append(f"{i + 1} {2 if w[i] else 1} {_f(d[i])} 1 {_f(x[i, 0])} {_f(x[i, 1])} 0")
    lines += ["", "Velocities", ""]
    # atom-ID vx vy vz wx wy wz
    wz = np.zeros(m) if spin is None else np.asarray(spin, dtype=np.float64)
    for i in range(m):
        lines.append(f"{i + 1} {_f(v[i, 0])} {_f(v[i, 1])} 0 0 0 {_f(wz[i])}")
    lines.append("")
    with open(path, "w") as fh:
        fh.write("\n".join(lines))


def _header(kn, gamma_n, gamma_t, mu, masses, skin, pair_line=None):
    lines = [
        "units lj",
        "dimension 2",
        "atom_style sphere",
        "atom_modify map array sort 0 0",
        "boundary f f p",
        "comm_modify vel yes",
        "newton on",
        "read_data data.lmp",
        # per-atom masses AFTER read_data (which sets rmass from density)
    ]
    for i, mi in enumerate(masses):
        lines.append(f"set atom {i + 1} mass {_f(mi)}")
    lines += [
        "group mobile type 1",
        "group walls type 2",
        "pair_style granular",
        pair_line or pair_coeff_line(kn, gamma_n, gamma_t, mu),
        f"neighbor {_f(skin)} bin",
        "neigh_modify every 1 delay 0 check yes exclude type 2 2",
        "thermo 0",
    ]
    return lines


def _run_lmp(workdir, script_lines):
    with open(os.path.join(workdir, "in.lmp"), "w") as fh:
        fh.write("\n".join(script_lines) + "\n")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [LMP, "-in", "in.lmp", "-log", "log.lammps", "-screen", "none", "-nocite"],
        cwd=workdir,
        capture_output=True,
        text=True,
        env=env,
    )
    log = ""
    logpath = os.path.join(workdir, "log.lammps")
    if os.path.exists(logpath):
        with open(logpath) as fh:
            log = fh.read()
    if proc.returncode != 0 or "ERROR" in log:
        tail = "\n".join((log + "\n" + proc.stdout + "\n" + proc.stderr).strip().splitlines()[-40:])
        raise LammpsError(f"LAMMPS ({LMP}) failed with exit code {proc.returncode}; log tail:\n{tail}")
    return log


def _read_dump(path, m, cols):
    """Read a LAMMPS custom dump/write_dump with columns 'id' + cols, sorted by id."""
    with open(path) as fh:
        lines = fh.read().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    names = lines[k].split()[2:]
    data = np.array([[float(t) for t in ln.split()] for ln in lines[k + 1 : k + 1 + m]], dtype=np.float64)
    if data.shape[0] != m:
        raise LammpsError(f"dump {path} has {data.shape[0]} atoms, expected {m}")
    ids = data[:, names.index("id")].astype(np.int64)
    order = np.argsort(ids)
    if not np.array_equal(ids[order], np.arange(1, m + 1)):
        raise LammpsError("atom ids in dump are not 1..M (atoms lost?)")
    return np.stack([data[order, names.index(c)] for c in cols], axis=1)


class _Workdir:
    def __enter__(self):
        self.path = tempfile.mkdtemp(prefix="granchaos_lmp_")
        return self.path

    def __exit__(self, *exc):
        if os.environ.get("GRANCHAOS_KEEP_LMP"):
            return False
        shutil.rmtree(self.path, ignore_errors=True)
        return False


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------


def lammps_forces(positions, velocities, diameters, masses, is_wall, kn, gamma_n, gamma_t, mu):
    """Contact forces (M, 2) on all disks from LAMMPS ``run 0`` (no gravity), input order."""
    x, v, d, ms, w = _prep(positions, velocities, diameters, masses, is_wall)
    m = x.shape[0]
    with _Workdir() as wd:
        _write_data(os.path.join(wd, "data.lmp"), x, v, d, w, pad=2.0 + d.max())
        lines = _header(kn, gamma_n, gamma_t, mu, ms, skin=0.3)
        lines += [
            "run 0",
            "write_dump all custom forces.dump id fx fy fz mass radius omegaz "
            'modify sort id format float "%.17g"',
        ]
        _run_lmp(wd, lines)
        out = _read_dump(os.path.join(wd, "forces.dump"), m, ["fx", "fy", "fz", "mass", "radius", "omegaz"])
    if not np.allclose(out[:, 3], ms, rtol=1e-15, atol=0) or not np.allclose(out[:, 4], 0.5 * d, rtol=1e-15, atol=0):
        raise LammpsError("LAMMPS masses/radii differ from the inputs")
    return out[:, :2].copy()


def _rotating_wall_lines(dt, omega, center, have_walls):
    """fix move variable: exact rigid rotation of the walls about ``center``.

    X(t) = c + R(w t) (x0 - c), V(t) = w z x (X(t) - c), t = step*dt (the fix is
    defined at step 0, so in initial_integrate of step n+1 it uses t=(n+1)dt).
    x0 comes from fix store/state 0 (stored once when the fix is defined);
    fix move x = xoriginal + displacement.
    """
    if not have_walls:
        return []
    cx, cy = _f(center[0]), _f(center[1])
    w = _f(omega)
    return [
        "fix x0 walls store/state 0 x y",
        f"variable tt equal step*{_f(dt)}",
        f"variable cw equal cos({w}*v_tt)",
        f"variable sw equal sin({w}*v_tt)",
        # inlined (no atom-variable chains) to keep per-step evaluation cheap
        f"variable dx atom (f_x0[1]-({cx}))*v_cw-(f_x0[2]-({cy}))*v_sw-(f_x0[1]-({cx}))",
        f"variable dy atom (f_x0[1]-({cx}))*v_sw+(f_x0[2]-({cy}))*v_cw-(f_x0[2]-({cy}))",
        f"variable vx atom -({w})*((f_x0[1]-({cx}))*v_sw+(f_x0[2]-({cy}))*v_cw)",
        f"variable vy atom ({w})*((f_x0[1]-({cx}))*v_cw-(f_x0[2]-({cy}))*v_sw)",
        "fix rot walls move variable v_dx v_dy NULL v_vx v_vy NULL",
    ]


def _rigid_wall_velocities(x, v, w, center, omega):
    v = v.copy()
    c = np.asarray(center, dtype=np.float64)
    r = x[w] - c
    v[w, 0] = -omega * r[:, 1]
    v[w, 1] = omega * r[:, 0]
    return v


def _dynamics_lines(dt, g, skin, center, omega, have_walls, have_mobile):
    lines = [f"timestep {_f(dt)}"]
    lines += _rotating_wall_lines(dt, omega, center, have_walls)
    if have_mobile:
        lines.append("fix integ mobile nve")
        if g != 0.0:
            lines.append(f"fix grav mobile gravity {_f(g)} vector 0 -1 0")
    lines.append("fix 2d all enforce2d")
    return lines


def _run_final(wd, lines, m, nsteps):
    """Run ``lines`` plus ``nsteps`` steps in ``wd`` and return the final positions and
    velocities (m, 2) of the m atoms; a disk with a spin is an error (Eq. (1) has none)."""
    lines = lines + [
        f"run {int(nsteps)}",
        'write_dump all custom final.dump id x y vx vy omegaz modify sort id format float "%.17g"',
    ]
    _run_lmp(wd, lines)
    out = _read_dump(os.path.join(wd, "final.dump"), m, ["x", "y", "vx", "vy", "omegaz"])
    if np.any(out[:, 4] != 0.0):
        raise LammpsError("disks acquired angular velocity")
    return out[:, 0:2].copy(), out[:, 2:4].copy()


def lammps_trajectory(
    positions, velocities, diameters, masses, is_wall, kn, gamma_n, gamma_t, mu, dt, nsteps, g, center, omega, skin
):
    """Positions and velocities (M, 2) each after ``nsteps`` of velocity Verlet.

    Mobile disks: ``fix nve`` (half kick, drift, [walls placed at t+dt], force,
    half kick), gravity g along -y on mobile disks only.  Walls rotate rigidly
    about ``center`` at angular velocity ``omega`` (counterclockwise > 0) from
    their initial angle/radius; wall input velocities are replaced by the exact
    rigid-rotation velocities omega z x (r - center).  ``is_wall`` may be None
    or all False (no walls).
    """
    x, v, d, ms, w = _prep(positions, velocities, diameters, masses, is_wall)
    m = x.shape[0]
    v = _rigid_wall_velocities(x, v, w, center, omega)
    with _Workdir() as wd:
        _write_data(os.path.join(wd, "data.lmp"), x, v, d, w, pad=5.0 + 2 * d.max())
        lines = _header(kn, gamma_n, gamma_t, mu, ms, skin=skin)
        lines += _dynamics_lines(dt, g, skin, center, omega, bool(w.any()), bool((~w).any()))
        return _run_final(wd, lines, m, nsteps)


def _ring_lines(dt, rings, center):
    """One ``fix move variable`` per wall ring (the drum's rigid rotation of
    :func:`_rotating_wall_lines`, each ring g about ``center`` at its own omega_g from its
    initial positions): rings is a list of (1-based atom ids, omega).

    ``fix move rotate`` is not used: it also sets the moved atoms' angular velocity omega
    (atom_style sphere), which enters the tangential relative velocity of
    ``linear_nohistory``; Eq. (1) has no wall spin (LAMMPS 20220106: a wall under
    ``fix move rotate`` ends with omegaz = its ring's omega).
    """
    cx, cy = _f(center[0]), _f(center[1])
    lines = [f"variable tt equal step*{_f(dt)}"]
    for g, (ids, omega) in enumerate(rings):
        if len(ids) == 0:
            continue
        w = _f(omega)
        x1, x2 = f"f_x0r{g}[1]", f"f_x0r{g}[2]"
        lines += [
            f"group ring{g} id " + " ".join(str(int(i)) for i in ids),
            f"fix x0r{g} ring{g} store/state 0 x y",
            f"variable cw{g} equal cos({w}*v_tt)",
            f"variable sw{g} equal sin({w}*v_tt)",
            f"variable dx{g} atom ({x1}-({cx}))*v_cw{g}-({x2}-({cy}))*v_sw{g}-({x1}-({cx}))",
            f"variable dy{g} atom ({x1}-({cx}))*v_sw{g}+({x2}-({cy}))*v_cw{g}-({x2}-({cy}))",
            f"variable vx{g} atom -({w})*(({x1}-({cx}))*v_sw{g}+({x2}-({cy}))*v_cw{g})",
            f"variable vy{g} atom ({w})*(({x1}-({cx}))*v_cw{g}-({x2}-({cy}))*v_sw{g})",
            f"fix rot{g} ring{g} move variable v_dx{g} v_dy{g} NULL v_vx{g} v_vy{g} NULL",
        ]
    return lines


def lammps_ring_trajectory(positions, velocities, diameters, masses, wall_group, kn, gamma_n,
                           gamma_t, mu, dt, nsteps, g, center, omegas, skin):
    """As :func:`lammps_trajectory` with several wall rings, each turning rigidly about
    ``center`` at its own constant angular velocity: wall_group (M,) int, -1 for a mobile disk
    and the ring g (0..G-1) of each wall disk; omegas (G,).  The walls start where
    ``positions`` puts them (ring angle 0 of the rotation) with the rigid-rotation velocities
    omega_g z x (r - center).  Returns positions and velocities (M, 2) after nsteps."""
    grp = np.asarray(wall_group, dtype=np.int64)
    w = grp >= 0
    x, v, d, ms, w = _prep(positions, velocities, diameters, masses, w)
    m = x.shape[0]
    v = v.copy()
    rings = []
    for ring, omega in enumerate(omegas):
        sel = grp == ring
        v[sel] = _rigid_wall_velocities(x, v, sel, center, float(omega))[sel]
        rings.append((np.flatnonzero(sel) + 1, float(omega)))
    with _Workdir() as wd:
        _write_data(os.path.join(wd, "data.lmp"), x, v, d, w, pad=5.0 + 2 * d.max())
        lines = _header(kn, gamma_n, gamma_t, mu, ms, skin=skin)
        lines += [f"timestep {_f(dt)}"] + _ring_lines(dt, rings, center)
        if (~w).any():
            lines.append("fix integ mobile nve")
            if g != 0.0:
                lines.append(f"fix grav mobile gravity {_f(g)} vector 0 -1 0")
        lines.append("fix 2d all enforce2d")
        return _run_final(wd, lines, m, nsteps)


_LOOP_RE = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps")


def lammps_timing(
    positions,
    velocities,
    diameters,
    masses,
    is_wall,
    kn,
    gamma_n,
    gamma_t,
    mu,
    dt,
    nsteps,
    g,
    center,
    omega,
    skin,
    warmup=None,
    *,
    pair_line=None,
    rotation=False,
    spins=None,
):
    """Single-core LAMMPS timing (after a warm-up run of ``warmup`` steps).

    ``pair_line`` replaces the Eq. (1) pair_coeff (e.g. :func:`pair_coeff_line_friction`);
    ``rotation`` integrates mobile disks with ``fix nve/sphere disc``; ``spins`` (M,) initial
    angular velocities (walls: the drum's).

    Returns a dict: ``per_step`` (s/step, from the 'Loop time' line) and
    ``sections`` ({'Pair': s/step, 'Neigh': ..., 'Modify': ...}, from the MPI
    task timing breakdown).  'Modify' includes the per-step evaluation of the
    atom-style variables of ``fix move variable`` that rotate the walls.
    """
    x, v, d, ms, w = _prep(positions, velocities, diameters, masses, is_wall)
    v = _rigid_wall_velocities(x, v, w, center, omega)
    warmup = max(100, int(nsteps) // 5) if warmup is None else int(warmup)
    with _Workdir() as wd:
        _write_data(os.path.join(wd, "data.lmp"), x, v, d, w, pad=5.0 + 2 * d.max(), spin=spins)
        lines = _header(kn, gamma_n, gamma_t, mu, ms, skin=skin, pair_line=pair_line)
        lines += _dynamics_lines(dt, g, skin, center, omega, bool(w.any()), bool((~w).any()))
        if rotation:
            lines = [ln.replace("fix integ mobile nve", "fix integ mobile nve/sphere disc")
                     for ln in lines]
        lines += [f"run {warmup}", f"run {int(nsteps)}"]
        log = _run_lmp(wd, lines)
    loops = list(_LOOP_RE.finditer(log))
    if len(loops) < 2:
        raise LammpsError("no 'Loop time' line for the timed run in the LAMMPS log")
    last = loops[-1]
    t, nprocs, steps = float(last.group(1)), int(last.group(2)), int(last.group(3))
    if nprocs != 1:
        raise LammpsError(f"expected 1 proc, LAMMPS used {nprocs}")
    sections = {}
    for ln in log[last.end():].splitlines():
        parts = [p.strip() for p in ln.split("|")]
        if len(parts) == 6 and parts[0] in ("Pair", "Neigh", "Comm", "Output", "Modify", "Other"):
            try:
                sections[parts[0]] = float(parts[2]) / steps
            except ValueError:
                pass
        if ln.startswith("Nlocal"):
            break
    return {"per_step": t / steps, "sections": sections, "nsteps": steps}


def lammps_time_per_step(
    positions,
    velocities,
    diameters,
    masses,
    is_wall,
    kn,
    gamma_n,
    gamma_t,
    mu,
    dt,
    nsteps,
    g,
    center,
    omega,
    skin,
    warmup=None,
):
    """Seconds per step of a single-core LAMMPS run (after a warm-up run)."""
    return lammps_timing(
        positions, velocities, diameters, masses, is_wall, kn, gamma_n, gamma_t, mu, dt, nsteps, g, center, omega,
        skin, warmup=warmup,
    )["per_step"]


# --------------------------------------------------------------------------
# a settled drum, produced by LAMMPS itself
# --------------------------------------------------------------------------


def drum_initial(seed=0, n_mobile=736, n_wall=150, spacing=1.2, center=(0.0, 0.0)):
    """Unsettled drum: 150 wall disks on the 150-gon of side d_w and ``n_mobile``
    bidisperse (1:1, d = 1 and 14/12) disks on a hexagonal grid in the bottom
    of the drum, at rest.  Returns dict of arrays (walls last)."""
    rng = np.random.default_rng(seed)
    d_w = 16.615 / 12.0
    c = np.asarray(center, dtype=np.float64)
    phi = 2.0 * np.pi * np.arange(n_wall) / n_wall
    R = d_w / (2.0 * np.sin(np.pi / n_wall))
    xw = np.stack([c[0] + R * np.cos(phi), c[1] + R * np.sin(phi)], axis=1)
    r_in = R - 0.5 * d_w - 0.5 * spacing - 0.05
    dy = spacing * np.sqrt(3.0) / 2.0
    pts = []
    y, row = -r_in, 0
    while len(pts) < n_mobile:
        if y > r_in:
            raise ValueError("pile does not fit")
        half = np.sqrt(max(r_in**2 - y**2, 0.0))
        xs = np.arange(-half + (0.5 * spacing if row % 2 else 0.0), half + 1e-12, spacing)
        for xv in xs:
            if len(pts) < n_mobile:
                pts.append((xv, y))
        y += dy
        row += 1
    xm = np.asarray(pts) + c + rng.uniform(-0.02, 0.02, size=(n_mobile, 2))
    dm = np.where(np.arange(n_mobile) < n_mobile // 2, 1.0, 14.0 / 12.0)
    rng.shuffle(dm)
    x = np.concatenate([xm, xw])
    d = np.concatenate([dm, np.full(n_wall, d_w)])
    return {
        "positions": x,
        "velocities": np.zeros_like(x),
        "diameters": d,
        "masses": d**2,
        "is_wall": np.concatenate([np.zeros(n_mobile, bool), np.ones(n_wall, bool)]),
        "center": c,
    }


def build_lammps_settled_drum(seed=0, nsteps=20000, params=None, n_mobile=736, n_wall=150):
    """Drop the hexagonal pile of :func:`drum_initial` under gravity (g = 1,
    non-rotating drum) with LAMMPS for ``nsteps`` steps of the paper's dt.

    Returns the dict of :func:`drum_initial` with settled positions/velocities.
    ``params``: dict with kn, gamma_n, gamma_t, mu, dt (default: Table 1 reduced).
    """
    if params is None:
        import math

        g_si, d_s = 9.80665, 0.012
        m_s = 1060.0 * math.pi * (d_s / 2) ** 2 * 6.35e-3
        t0 = math.sqrt(d_s / g_si)
        params = {
            "kn": 352.1 * d_s / (m_s * g_si),
            "gamma_n": 0.19 * t0 / m_s,
            "gamma_t": 0.15 * t0 / m_s,
            "mu": 0.44,
            "dt": 4e-5 / t0,
        }
    cfg = drum_initial(seed=seed, n_mobile=n_mobile, n_wall=n_wall)
    x, v = lammps_trajectory(
        cfg["positions"],
        cfg["velocities"],
        cfg["diameters"],
        cfg["masses"],
        cfg["is_wall"],
        params["kn"],
        params["gamma_n"],
        params["gamma_t"],
        params["mu"],
        params["dt"],
        nsteps,
        1.0,
        cfg["center"],
        0.0,
        0.3,
    )
    cfg["positions"], cfg["velocities"] = x, v
    return cfg


# --------------------------------------------------------------------------
# static friction (linear_history) and rotation (fix nve/sphere disc)
# --------------------------------------------------------------------------


def pair_coeff_line_friction(kn, gamma_n, gamma_t, mu, friction="spring", kt=None) -> str:
    """pair_coeff for granchaos's frictional models (kernels/frictional.py).

    spring:  ``hooke KN GN tangential linear_history KT GT/GN MU damping velocity``
    viscous: as :func:`pair_coeff_line` (``linear_nohistory``; with rotation the tangential
    velocity includes spin).  LAMMPS's tangential damping is xgammat * gamma_n = gamma_t.
    """
    if friction == "viscous":
        return pair_coeff_line(kn, gamma_n, gamma_t, mu)
    if friction != "spring" or kt is None:
        raise ValueError("friction must be 'viscous' or 'spring' (with kt)")
    return (
        f"pair_coeff * * hooke {_f(kn)} {_f(gamma_n)} "
        f"tangential linear_history {_f(kt)} {_f(gamma_t / gamma_n)} {_f(mu)} damping velocity"
    )


def lammps_frictional_run(positions, velocities, spins, diameters, masses, is_wall, kn, gamma_n,
                          gamma_t, mu, kt, friction, rotation, dt, nsteps, g, center, omega,
                          skin):
    """Run ``nsteps`` of the frictional model; return dict of x, v (M, 2), spin, torque (M,),
    f (M, 2) (the last contact force; plus m g if g != 0) after the run.

    Mobile disks: ``fix nve/sphere disc`` (I = m r^2 / 2) when ``rotation`` else ``fix nve``.
    Walls: ``fix move variable`` (x and v only) as in :func:`lammps_trajectory`; their angular
    velocity is set in the data file (``spins``; granchaos: omega of the drum when rotation is on)
    and nothing changes it afterwards.  History starts at zero; the setup force call of the run
    does not advance it (update->setupflag), exactly as granchaos's refresh_forces.
    """
    x, v, d, ms, w = _prep(positions, velocities, diameters, masses, is_wall)
    m = x.shape[0]
    v = _rigid_wall_velocities(x, v, w, center, omega)
    spin = np.zeros(m) if spins is None else np.asarray(spins, dtype=np.float64)
    with _Workdir() as wd:
        _write_data(os.path.join(wd, "data.lmp"), x, v, d, w, pad=5.0 + 2 * d.max(), spin=spin)
        lines = _header(kn, gamma_n, gamma_t, mu, ms, skin=skin,
                        pair_line=pair_coeff_line_friction(kn, gamma_n, gamma_t, mu, friction, kt))
        lines += _dynamics_lines(dt, g, skin, center, omega, bool(w.any()), bool((~w).any()))
        if rotation:
            lines = [ln.replace("fix integ mobile nve", "fix integ mobile nve/sphere disc")
                     for ln in lines]
        lines += [
            f"run {int(nsteps)}",
            "write_dump all custom final.dump id x y vx vy omegaz fx fy tqz "
            'modify sort id format float "%.17g"',
        ]
        _run_lmp(wd, lines)
        out = _read_dump(os.path.join(wd, "final.dump"), m,
                         ["x", "y", "vx", "vy", "omegaz", "fx", "fy", "tqz"])
    return {"x": out[:, 0:2].copy(), "v": out[:, 2:4].copy(), "spin": out[:, 4].copy(),
            "f": out[:, 5:7].copy(), "torque": out[:, 7].copy()}

# --------------------------------------------------------------------------
# files written by granchaos (src/granchaos/formats/lammps.py): types 1 small, 2 large, 3 wall
# --------------------------------------------------------------------------


def _data_header(data_path, skin):
    return [
        "units lj",
        "dimension 2",
        "atom_style sphere",
        "atom_modify map array sort 0 0",
        "boundary f f p",
        "comm_modify vel yes",
        "newton on",
        f"read_data {os.path.abspath(data_path)}",  # masses from its densities, no 'set mass'
        "group mobile type 1 2",
        "group walls type 3",
        f"neighbor {_f(skin)} bin",
        "neigh_modify every 1 delay 0 check yes exclude type 3 3",
        "thermo 0",
    ]


_STATE_COLS = ["x", "y", "z", "vx", "vy", "vz", "radius", "mass", "type", "omegaz"]


def _state_dump_line(name):
    return (f"write_dump all custom {name} id {' '.join(_STATE_COLS)} "
            'modify sort id format float "%.17g"')


def lammps_read_data_dump(data_path, n_atoms, dump_path=None, dump_step=None, rewrite=None):
    """LAMMPS reads a data file (and, optionally, frame ``dump_step`` of a dump with
    ``read_dump ... x y vx vy box no``) and writes its atoms back: dict of arrays (M,) / (M, 2)
    sorted by id (x, v, radius, mass, type).  ``rewrite``: also ``write_data`` to that path."""
    with _Workdir() as wd:
        lines = _data_header(data_path, 0.3)
        if dump_path is not None:
            lines.append(f"read_dump {os.path.abspath(dump_path)} {int(dump_step)} x y vx vy box no")
        lines.append(_state_dump_line("state.dump"))
        if rewrite is not None:
            lines.append(f"write_data {os.path.abspath(rewrite)}")
        _run_lmp(wd, lines)
        out = _read_dump(os.path.join(wd, "state.dump"), n_atoms, _STATE_COLS)
    return {"x": out[:, 0:2].copy(), "z": out[:, 2].copy(), "v": out[:, 3:5].copy(),
            "vz": out[:, 5].copy(), "radius": out[:, 6].copy(), "mass": out[:, 7].copy(),
            "type": out[:, 8].astype(np.int64), "omegaz": out[:, 9].copy()}


def lammps_continue_from_data(data_path, n_atoms, kn, gamma_n, gamma_t, mu, dt, nsteps, g, omega,
                              skin):
    """Continue a granchaos LAMMPS data file for ``nsteps``: the model of
    :func:`lammps_trajectory` (fix nve, gravity on the mobile disks, walls rotating rigidly about
    the origin at ``omega`` from the file's wall positions).  Returns positions and velocities
    (M, 2), sorted by id."""
    with _Workdir() as wd:
        lines = _data_header(data_path, skin)
        lines.insert(lines.index("group walls type 3") + 1, "pair_style granular")
        lines.insert(lines.index("pair_style granular") + 1,
                     pair_coeff_line(kn, gamma_n, gamma_t, mu))
        lines += _dynamics_lines(dt, g, skin, (0.0, 0.0), omega, True, True)
        lines += [f"run {int(nsteps)}", _state_dump_line("final.dump")]
        _run_lmp(wd, lines)
        out = _read_dump(os.path.join(wd, "final.dump"), n_atoms, _STATE_COLS)
    if np.any(out[:, 9] != 0.0):
        raise LammpsError("disks acquired angular velocity")
    return out[:, 0:2].copy(), out[:, 3:5].copy()
