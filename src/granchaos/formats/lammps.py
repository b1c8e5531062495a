"""LAMMPS data and dump files and extended XYZ: configurations and trajectories for other codes.

Units.  LAMMPS files (data and dump) use LAMMPS ``units lj`` with granchaos's reduced units, the
mapping of the LAMMPS peer (tests/peers/lammps.py, docs/model.md): length d_s, mass m_s, time
sqrt(d_s/g), so g = 1 and the contact law is ``pair_coeff * * hooke k_n gamma_n tangential
linear_nohistory gamma_t/gamma_n mu damping velocity`` with Table 1's reduced values.  The title
line of a data file states the SI value of each unit.  XYZ files are SI (m, m/s, s).

Atom types (LAMMPS) and species (XYZ): 1 small, 2 large, 3 wall.  IDs 1..N are the mobile disks,
N+1..N+n the walls in drum order (wall k at angle 2 pi k/n + theta).

A data file (``atom_style sphere``: ``atom-ID type diameter density x y z``, plus a Velocities
section ``atom-ID vx vy vz wx wy wz``) written by granchaos carries, in ``# granchaos`` comment lines
of its header (LAMMPS ignores them), the drum angle theta [rad], its angular velocity omega
[rad per reduced time], the step count, the seed and every config field, so that
:func:`simulation_from_lammps_data` restores the state to the last bit of ``%.17g``.  Density is
mass / (4/3 pi r^3): LAMMPS's read_data (29 Sep 2021) computes the per-atom mass from it with the 3D
formula also in 2D, so the masses come out as (d/d_s)^2 m_s, granchaos's (walls too, though they
move rigidly and their mass never enters).  What a data file from elsewhere must satisfy is listed
in :func:`simulation_from_lammps_data`.

A data file holds no forces: a run continued from one starts, as LAMMPS does, by evaluating
Eq. (1) at the stored positions and velocities.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GranchaosError
from ..seeds import seed_from_record, seed_record
from .h5md import SPECIES, Trajectory, read_trajectory, species_codes

DATA_FORMAT = "granchaos-lammps-data/1"
WALL_TYPE = SPECIES["wall"] + 1
SPECIES_NAMES = {code: name for name, code in SPECIES.items()}
WALL_TOLERANCE = 1e-9
"""Largest deviation [d_s] of a wall of a foreign data file from the drum polygon."""
MASS_TOLERANCE = 1e-12
"""Largest relative deviation of a mass implied by a data file's density from (d/d_s)^2 m_s."""


def _f(x) -> str:
    return "%.17g" % float(x)


# ----------------------------------------------------------------------------------------------
# LAMMPS data files
# ----------------------------------------------------------------------------------------------


def box_half_width(model) -> float:
    """Half the edge [d_s] of the square box around the drum: R + d_w/2 (reduced)."""
    return model.radius + 0.5 * model.d_wall


def write_lammps_data(path, sim) -> None:
    """Write the current state of `sim` as a LAMMPS data file (atom_style sphere, units lj =
    granchaos reduced units), atomically.  See the module docstring for the layout."""
    from .run_file import atomic_path, provenance

    s, mod = sim.state, sim.model
    u = mod.units
    half = box_half_width(mod)
    types = species_codes(s.diam, s.is_wall, mod.d_small, mod.d_large) + 1
    radius = 0.5 * s.diam
    density = s.diam**2 / (4.0 / 3.0 * math.pi * radius**3)
    prov = provenance()
    lines = [
        f"granchaos {prov['package_version']} drum, LAMMPS units lj: length d_s = {_f(u.length)} m, "
        f"mass m_s = {_f(u.mass)} kg, time sqrt(d_s/g) = {_f(u.time)} s; timestep = {s.step}",
        "",
        f"# granchaos format = {json.dumps(DATA_FORMAT)}",
        f"# granchaos git_commit = {json.dumps(prov['git_commit'])}",
        f"# granchaos theta = {_f(s.theta)}",
        f"# granchaos omega = {_f(s.omega)}",
        f"# granchaos step = {int(s.step)}",
    ]
    if sim.seed is not None:
        lines.append(f"# granchaos seed = {json.dumps(seed_record(sim.seed))}")
    for section, values in sim.config.to_dict().items():
        for key, value in values.items():
            lines.append(f"# granchaos config.{section}.{key} = {json.dumps(value)}")
    lines += [
        "",
        f"{s.n_disks} atoms",
        "3 atom types",
        "",
        f"{_f(-half)} {_f(half)} xlo xhi",
        f"{_f(-half)} {_f(half)} ylo yhi",
        "-0.5 0.5 zlo zhi",
        "",
        "Atoms # sphere",
        "",
    ]
    for i in range(s.n_disks):
        lines.append(f"{i + 1} {types[i]} {_f(s.diam[i])} {_f(density[i])} "
                     f"{_f(s.pos[i, 0])} {_f(s.pos[i, 1])} 0")
    lines += ["", "Velocities", ""]
    for i in range(s.n_disks):
        lines.append(f"{i + 1} {_f(s.vel[i, 0])} {_f(s.vel[i, 1])} 0 0 0 0")
    tmp = atomic_path(path)
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(tmp, path)


def lost_history_note(path, sim) -> str | None:
    """One line saying what a LAMMPS data file of `sim` cannot hold, or None: with the spring
    model (``model.friction = "spring"``) the per-contact tangential spring xi [d_s] of every
    touching pair (and with ``model.rotation`` the spins), which LAMMPS data files have no
    section for.  LAMMPS itself keeps contact history only in its binary restart files
    (write_restart / read_restart), which granchaos does not write; docs/formats.md."""
    m = sim.config.model
    if m.friction != "spring":
        return None
    pairs = 0 if sim.state.history is None else int(
        np.count_nonzero(np.any(sim.state.history[: sim.state.npairs] != 0, axis=1)))
    spins = " and the disk spins" if m.rotation else ""
    return (f"note: {path} holds no contact history: the tangential springs xi of the {pairs} "
            f"loaded contacts{spins} are lost, and a continuation from it (in LAMMPS or "
            "granchaos) starts with xi = 0 and lets the pile slip; keep them with "
            "`granchaos settle --out STATE.h5` (run --from-state) or a GSD frame (run "
            "--from-gsd); for LAMMPS re-create them by settling there first (docs/formats.md)")


def zero_history_note(path, sim) -> str | None:
    """One line for a run started from a LAMMPS data file with the spring model: it starts
    with ξ = 0 at every contact (the file cannot carry the history), else None."""
    if sim.config.model.friction != "spring":
        return None
    return (f"note: {path} carries no contact history: the spring model starts with ξ = 0 at "
            "every contact (continue from a state file or a GSD frame to keep it; "
            "docs/formats.md)")


@dataclass
class LammpsData:
    """The atoms of a LAMMPS data file (atom_style sphere), sorted by ID, in its own units.

    ids, types (M,); diameter, density (M,); pos, vel (M, 3); omega (M, 3) angular velocities;
    granchaos: the ``# granchaos key = value`` header entries (JSON-decoded), empty for a file
    written elsewhere.
    """

    ids: np.ndarray
    types: np.ndarray
    diameter: np.ndarray
    density: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    granchaos: dict = field(default_factory=dict)


_HEADER_KEYWORDS = ("atom types", "xlo xhi", "ylo yhi", "zlo zhi", "xy xz yz")
_IGNORED_SECTIONS = ("Masses",)


def read_lammps_data(path) -> LammpsData:
    """Parse a LAMMPS data file of atom_style sphere (Atoms and Velocities sections)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise GranchaosError(f"cannot read LAMMPS data file {path}: {exc}") from None
    except UnicodeDecodeError:  # e.g. an HDF5 file given for a data file
        raise GranchaosError(f"cannot read LAMMPS data file {path}: not a text file") from None
    lines = text.splitlines()[1:]  # the title line is free text
    meta, n_atoms, k = {}, None, 0
    while k < len(lines):
        raw = lines[k]
        body = raw.split("#", 1)[0].strip()
        if raw.strip().startswith("# granchaos ") and "=" in raw:
            key, value = raw.strip()[len("# granchaos "):].split("=", 1)
            try:
                meta[key.strip()] = json.loads(value)
            except json.JSONDecodeError:
                raise GranchaosError(f"{path}: line {k + 2}: unreadable value {value.strip()!r}") from None
        elif body:
            if body.endswith(" atoms"):
                n_atoms = int(body.split()[0])
            elif not (body.endswith(_HEADER_KEYWORDS) or _is_count(body)):
                break  # the first section keyword ("Atoms", "Velocities", ...) ends the header
        k += 1
    if n_atoms is None:
        raise GranchaosError(f"{path}: no 'N atoms' line in the header of the data file")
    sections = _sections(path, lines[k:], n_atoms)
    if "Atoms" not in sections:
        raise GranchaosError(f"{path}: no Atoms section")
    atoms = sections["Atoms"]
    if atoms.shape[1] not in (7, 10):
        raise GranchaosError(f"{path}: Atoms lines have {atoms.shape[1]} columns; atom_style "
                             "sphere expects 'atom-ID type diameter density x y z' (+ 3 image flags)")
    order = np.argsort(atoms[:, 0])
    atoms = atoms[order]
    ids = atoms[:, 0].astype(np.int64)
    vel = np.zeros((n_atoms, 3))
    spin = np.zeros((n_atoms, 3))
    if "Velocities" in sections:
        v = sections["Velocities"]
        v = v[np.argsort(v[:, 0])]
        if v.shape[1] != 7 or not np.array_equal(v[:, 0].astype(np.int64), ids):
            raise GranchaosError(f"{path}: Velocities must list 'atom-ID vx vy vz wx wy wz' for "
                                 "every atom of the Atoms section")
        vel, spin = v[:, 1:4], v[:, 4:7]
    return LammpsData(ids=ids, types=atoms[:, 1].astype(np.int64), diameter=atoms[:, 2],
                      density=atoms[:, 3], pos=atoms[:, 4:7], vel=vel, omega=spin,
                      granchaos=meta)


def _is_count(body: str) -> bool:
    """Other header lines: a count then words, such as '0 bonds' or '2 extra bond per atom'."""
    parts = body.split()
    return len(parts) >= 2 and parts[0].isdigit()


def _sections(path, lines: list[str], n_atoms: int) -> dict[str, np.ndarray]:
    """Body sections of a data file: name -> float array of its lines."""
    out, k = {}, 0
    while k < len(lines):
        name = lines[k].split("#", 1)[0].strip()
        k += 1
        if not name:
            continue
        rows = []
        while k < len(lines) and not lines[k].strip():
            k += 1
        while k < len(lines) and lines[k].split("#", 1)[0].strip():
            rows.append(lines[k].split("#", 1)[0].split())
            k += 1
        if name in _IGNORED_SECTIONS:
            continue
        if name not in ("Atoms", "Velocities"):
            raise GranchaosError(f"{path}: section {name!r} is not supported (granchaos reads "
                                 "Atoms and Velocities of atom_style sphere)")
        try:
            arr = np.array(rows, dtype=np.float64)
        except ValueError:
            raise GranchaosError(f"{path}: section {name} has rows of different lengths or "
                                 "non-numbers") from None
        if arr.shape[0] != n_atoms:
            raise GranchaosError(f"{path}: section {name} has {arr.shape[0]} lines, the header "
                                 f"says {n_atoms} atoms")
        out[name] = arr
    return out


def config_from_lammps_data(data: LammpsData):
    """The Config recorded in a granchaos data file's header, or None for a foreign file."""
    from ..config import Config

    sections: dict[str, dict] = {}
    for key, value in data.granchaos.items():
        if key.startswith("config."):
            _, section, name = key.split(".", 2)
            sections.setdefault(section, {})[name] = value
    return Config.from_dict(sections) if sections else None


def simulation_from_lammps_data(path, config=None, seed=None):
    """A Simulation holding the disks of a LAMMPS data file (atom_style sphere, units lj in
    granchaos's reduced units).

    A file written by granchaos brings its config, drum angle, step and seed (giving `config`
    too is an error).  For a file written elsewhere, `config` (default: Table 1, with n_mobile
    set to the file's count) says what the drum is, and the file must satisfy:

    * types 1 and 2 are mobile disks, type 3 the walls, exactly ``model.n_wall`` of them;
    * z = 0, v_z = 0 and no angular velocity (the model's disks do not rotate);
    * diameters d_s/d_s = 1 and d_l/d_s for mobile disks, d_w/d_s for walls (to 1e-12), and
      densities giving masses (d/d_s)^2 (LAMMPS's 3D formula, to 1e-12);
    * the walls, in ID order, on the drum polygon about the origin: wall k at angle
      2 pi k / n + theta, to 1e-9 d_s; theta is taken from the first wall and the drum's angular
      velocity from the wall velocities.

    The mobile disks keep their ID order.  Forces are computed from positions and velocities.
    """
    from ..config import Config
    from ..simulation import Simulation
    from ..units import reduce_model

    data = read_lammps_data(path)
    stored = config_from_lammps_data(data)
    if stored is not None and config is not None:
        raise GranchaosError(f"{path} was written by granchaos and carries its config; "
                             "drop --config")
    wall = data.types == WALL_TYPE
    if not np.all(np.isin(data.types, [1, 2, WALL_TYPE])):
        raise GranchaosError(f"{path}: atom types must be 1 (small), 2 (large) or 3 (wall); "
                             f"found {sorted(set(data.types.tolist()))}")
    n_mobile = int((~wall).sum())
    if stored is None:
        base = config or Config()
        config = base.replace(model=dataclasses.replace(base.model, n_mobile=n_mobile))
    else:
        config = stored
    model = reduce_model(config.model)
    _check_disks(path, data, wall, model)
    mobile = np.nonzero(~wall)[0]
    theta, omega = _drum_angle(path, data, np.nonzero(wall)[0], model)
    seed_info = data.granchaos.get("seed")
    return Simulation.from_arrays(config, data.pos[mobile, :2], data.diameter[mobile],
                                  data.vel[mobile, :2], angle=theta, omega=omega,
                                  step=int(data.granchaos.get("step", 0)),
                                  seed=seed_from_record(seed_info) if seed_info else seed,
                                  units="reduced")


def _check_disks(path, data: LammpsData, wall: np.ndarray, model) -> None:
    if int(wall.sum()) != model.n_wall:
        raise GranchaosError(f"{path}: {int(wall.sum())} walls (type 3), the config's drum has "
                             f"model.n_wall = {model.n_wall}")
    if np.any(data.pos[:, 2] != 0) or np.any(data.vel[:, 2] != 0):
        raise GranchaosError(f"{path}: disks must lie in the plane z = 0 with v_z = 0")
    if np.any(data.omega != 0):
        raise GranchaosError(f"{path}: disks have angular velocities; granchaos's disks do not "
                             "rotate (docs/model.md)")
    want = np.where(wall, model.d_wall, np.where(data.types == 2, model.d_large, model.d_small))
    bad = np.nonzero(np.abs(data.diameter - want) > 1e-12 * want)[0]
    if len(bad):
        i = bad[0]
        raise GranchaosError(f"{path}: atom {data.ids[i]} (type {data.types[i]}) has diameter "
                             f"{data.diameter[i]:.17g}, the config's is {want[i]:.17g} (units lj "
                             "= d_s)")
    r = 0.5 * data.diameter
    mass = data.density * (4.0 / 3.0 * math.pi * r**3)
    bad = np.nonzero(np.abs(mass - data.diameter**2) > MASS_TOLERANCE * data.diameter**2)[0]
    if len(bad):
        i = bad[0]
        raise GranchaosError(f"{path}: atom {data.ids[i]}: density {data.density[i]:.17g} gives "
                             f"mass {mass[i]:.17g}, not (d/d_s)^2 = {data.diameter[i] ** 2:.17g} "
                             "(density = mass / (4/3 pi r^3))")


def _drum_angle(path, data: LammpsData, walls: np.ndarray, model) -> tuple[float, float]:
    """(theta, omega) of the walls: from the granchaos header if present, else from wall 0 and the
    wall velocities; checks every wall against the polygon."""
    from .. import drum

    xw, vw = data.pos[walls, :2], data.vel[walls, :2]
    if "theta" in data.granchaos:
        theta, omega = float(data.granchaos["theta"]), float(data.granchaos.get("omega", 0.0))
    else:
        theta = math.atan2(xw[0, 1], xw[0, 0])
        r2 = np.sum(xw**2, axis=1)
        omega = float(np.mean((xw[:, 0] * vw[:, 1] - xw[:, 1] * vw[:, 0]) / r2))
    expect = drum.wall_positions(model, theta)
    dev = float(np.abs(xw - expect).max())
    if dev > WALL_TOLERANCE:
        raise GranchaosError(f"{path}: the type-3 atoms are not the config's drum (150-gon of "
                             f"radius {model.radius:.6g} d_s about the origin, in ID order): a wall "
                             f"is {dev:.3g} d_s off")
    vdev = float(np.abs(vw - drum.wall_velocities(model, theta, omega)).max())
    if vdev > WALL_TOLERANCE * max(1.0, abs(omega) * model.radius):
        raise GranchaosError(f"{path}: the wall velocities are not a rigid rotation about the "
                             f"origin (off by {vdev:.3g})")
    return theta, omega


# ----------------------------------------------------------------------------------------------
# trajectories: LAMMPS dump and extended XYZ
# ----------------------------------------------------------------------------------------------


def write_lammps_dump(traj: Trajectory, out) -> None:
    """All frames as a LAMMPS text dump (units lj = reduced): columns
    ``id type x y z vx vy vz radius`` (+ ``lyapunov_weight``), box bounds ``ff ff pp``."""
    L, T = traj.length_m, traj.time_s
    V = L / T
    types = traj.species + 1
    half = 0.5 * traj.edges[:, 0] / L
    cols = "id type x y z vx vy vz radius" + (" lyapunov_weight" if traj.weights is not None else "")
    ids = np.arange(1, len(types) + 1)
    with open(out, "w") as fh:
        for k in range(traj.n_frames):
            fh.write(f"ITEM: TIME\n{_f(traj.time[k] / T)}\nITEM: TIMESTEP\n{int(traj.step[k])}\n"
                     f"ITEM: NUMBER OF ATOMS\n{len(types)}\nITEM: BOX BOUNDS ff ff pp\n"
                     f"{_f(-half[k])} {_f(half[k])}\n{_f(-half[k])} {_f(half[k])}\n-0.5 0.5\n"
                     f"ITEM: ATOMS {cols}\n")
            x, v = traj.positions[k] / L, traj.velocities[k] / V
            columns = [ids, types, x[:, 0], x[:, 1], np.zeros(len(ids)), v[:, 0], v[:, 1],
                       np.zeros(len(ids)), traj.radius / L]
            if traj.weights is not None:
                columns.append(traj.weights[k])
            fmt = "%d %d " + " ".join(["%.17g"] * (len(columns) - 2))
            np.savetxt(fh, np.column_stack(columns), fmt=fmt)


def write_xyz(traj: Trajectory, out) -> None:
    """All frames as extended XYZ (OVITO, ASE), SI units: species name, position [m], velocity
    [m/s], radius [m] (+ lyapunov_weight [1]); Lattice/Origin give the box around the drum."""
    props = "species:S:1:pos:R:3:velo:R:3:radius:R:1"
    if traj.weights is not None:
        props += ":lyapunov_weight:R:1"
    names = np.array([SPECIES_NAMES[c] for c in traj.species], dtype=object)
    n = len(names)
    with open(out, "w") as fh:
        for k in range(traj.n_frames):
            e = traj.edges[k]
            fh.write(f"{n}\nLattice=\"{_f(e[0])} 0 0 0 {_f(e[1])} 0 0 0 {_f(e[2])}\" "
                     f"Origin=\"{_f(-e[0] / 2)} {_f(-e[1] / 2)} {_f(-e[2] / 2)}\" pbc=\"F F F\" "
                     f"Time={_f(traj.time[k])} Step={int(traj.step[k])} "
                     f"drum_angle={_f(traj.drum_angle[k])} units=\"m m/s s\" "
                     f"Properties={props}\n")
            x, v = traj.positions[k], traj.velocities[k]
            for i in range(n):
                row = f"{names[i]} {_f(x[i, 0])} {_f(x[i, 1])} 0 {_f(v[i, 0])} {_f(v[i, 1])} 0 " \
                      f"{_f(traj.radius[i])}"
                if traj.weights is not None:
                    row += f" {_f(traj.weights[k, i])}"
                fh.write(row + "\n")


def _write_gsd(traj: Trajectory, out) -> None:
    from .gsd import write_gsd_trajectory

    write_gsd_trajectory(traj, out)


def _write_h5md(traj: Trajectory, out) -> None:
    from .h5md import write_h5md_trajectory

    write_h5md_trajectory(traj, out)


EXPORTERS = {"gsd": _write_gsd, "h5md": _write_h5md, "lammps-dump": write_lammps_dump,
             "xyz": write_xyz}


def read_any_trajectory(path) -> Trajectory:
    """A GSD (by its magic number) or H5MD trajectory written by granchaos, SI units."""
    from .gsd import is_gsd, read_gsd_trajectory

    return read_gsd_trajectory(path) if is_gsd(path) else read_trajectory(path)


def export_trajectory(path, fmt: str, out) -> int:
    """Convert a GSD or H5MD trajectory to `fmt` ("gsd", "h5md", "lammps-dump" or "xyz");
    returns the frame count.  GSD from H5MD holds reduced values to rounding and no restart
    data; H5MD from GSD holds the same SI products as one written by the run."""
    from .gsd import is_gsd

    if fmt not in EXPORTERS:
        raise GranchaosError(f"--format {fmt!r}: choose one of {', '.join(EXPORTERS)}")
    if fmt == ("gsd" if is_gsd(path) else "h5md") and os.path.exists(path):
        raise GranchaosError(f"--format {fmt}: {path} is already {fmt}")
    traj = read_any_trajectory(path)
    if traj.n_frames == 0:
        raise GranchaosError(f"{path} holds no frames")
    EXPORTERS[fmt](traj, out)
    return traj.n_frames
