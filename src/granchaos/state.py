"""The state of a drum in reduced units and its saved form: :class:`State` (every array the
compiled loops need, mobile disks first, then the walls), the tangent vectors :class:`Tangent`
and :class:`TangentSet`, and :func:`saved_fields` / :func:`state_from_fields`, the one form a
state takes in files (run files, GSD frames, saved states).  The loops that advance a State are
in :mod:`granchaos.stepping`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass
class Tangent:
    """Tangent vector of the engine's state, reduced units, shapes (M, 2) (wall rows stay zero).

    dpos, dvel are the perturbation du = ({dr_i}, {dv_i}) of Section II.3 (mobile rows); dforce is
    the perturbation of the stored contact forces, which the velocity-Verlet map carries.
    """

    dpos: np.ndarray
    dvel: np.ndarray
    dforce: np.ndarray
    # Spring/rotation model only (None otherwise): dspin, dtorque (M,) perturbations of the
    # angular velocities and stored torques; dhistory (P, 2) of the per-pair xi, rows aligned with
    # the state's pair list (see granchaos.kernels.frictional).
    dspin: np.ndarray | None = None
    dtorque: np.ndarray | None = None
    dhistory: np.ndarray | None = None

    def copy(self) -> "Tangent":
        extra = [None if a is None else a.copy() for a in (self.dspin, self.dtorque, self.dhistory)]
        return Tangent(self.dpos.copy(), self.dvel.copy(), self.dforce.copy(), *extra)


@dataclass
class State:
    """Everything the compiled loop advances, reduced units.

    pos, vel, force: (M, 2) positions [d_s], velocities [sqrt(g d_s)], contact forces [m_s g];
    diam (M,) [d_s]; inv_mass (M,) [1/m_s] (0 for walls); is_wall (M,) uint8; walls are rows
    n_mobile..M-1.  theta [rad] is the drum angle, omega [rad per sqrt(d_s/g)] its angular
    velocity, time [sqrt(d_s/g)] and step count the clock.

    Several rings (a geometry with G > 1 wall groups, e.g. the couette cell; docs/geometry.md):
    wall_group (n_wall,) int64 gives each wall disk's ring (None: every wall in ring 0, the
    drum), and the ring clocks are the (G,) arrays ring_theta [rad], ring_omega
    [rad per sqrt(d_s/g)] and ring_segment_theta [rad] (the angles where the current segment
    of constant angular velocities began, segment_step steps ago); theta, omega and
    segment_theta are then unused (0).  None for the drum.
    """

    pos: np.ndarray
    vel: np.ndarray
    force: np.ndarray
    diam: np.ndarray
    inv_mass: np.ndarray
    is_wall: np.ndarray
    n_mobile: int
    wall_radius: np.ndarray
    wall_phase: np.ndarray
    center: np.ndarray
    theta: float = 0.0
    omega: float = 0.0
    step: int = 0
    segment_theta: float = 0.0
    segment_step: int = 0
    pairs: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2), np.int64))
    npairs: int = 0
    pos_at_build: np.ndarray | None = None
    ncontact: np.ndarray | None = None
    n_rebuilds: int = 0
    # Spring/rotation model only (None for Eq. (1)): spin (M,) angular velocities
    # [rad per sqrt(d_s/g)], torque (M,) stored z torques [m_s g d_s], history (P, 2) the per-pair
    # tangential displacement xi [d_s], row k belonging to pairs[k].
    spin: np.ndarray | None = None
    torque: np.ndarray | None = None
    history: np.ndarray | None = None
    wall_group: np.ndarray | None = None
    ring_theta: np.ndarray | None = None
    ring_omega: np.ndarray | None = None
    ring_segment_theta: np.ndarray | None = None

    @property
    def n_disks(self) -> int:
        return self.pos.shape[0]

    @property
    def n_groups(self) -> int:
        """Number G of wall rings, each with its own angle and angular velocity (1: the drum)."""
        return 1 if self.ring_theta is None else int(self.ring_theta.shape[0])

    def copy(self) -> "State":
        out = dataclasses.replace(self)
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                setattr(out, f.name, value.copy())
        return out


STATE_ARRAYS = ("pos", "vel", "force", "diam", "inv_mass", "is_wall", "wall_radius", "wall_phase",
                "center")
"""The per-disk (and wall-placement) arrays every saved State holds (reduced units)."""
STATE_OPTIONAL = ("pos_at_build", "ncontact", "spin", "torque", "wall_group", "ring_theta",
                  "ring_omega", "ring_segment_theta")
"""Arrays a saved State holds when they exist (Verlet reference, contact counts; spins
and torques of the spring/rotation model; the wall groups and ring clocks of a geometry with
several rings).  A drum has none of the ring arrays, so its saved fields are unchanged."""
STATE_CLOCKS = {"n_mobile": int, "theta": float, "omega": float, "step": int,
                "segment_theta": float, "segment_step": int, "n_rebuilds": int}
"""The scalar fields of a State and their types."""
_DTYPES = {"is_wall": np.uint8, "pairs": np.int64, "ncontact": np.int64,
           "wall_group": np.int64}


def saved_fields(state: State) -> dict:
    """Everything needed to rebuild `state` bit for bit, as plain data: the arrays of
    STATE_ARRAYS and STATE_OPTIONAL (those that exist), the clocks of STATE_CLOCKS, the Verlet
    pairs (npairs, 2) and, for the spring model, the history (npairs, 2) aligned with them.
    The inverse is :func:`state_from_fields`; every format module stores these fields."""
    out = {name: getattr(state, name) for name in STATE_ARRAYS}
    out.update({name: getattr(state, name) for name in STATE_OPTIONAL
                if getattr(state, name) is not None})
    out.update({name: kind(getattr(state, name)) for name, kind in STATE_CLOCKS.items()})
    out["pairs"] = state.pairs[: state.npairs]
    if state.history is not None:
        out["history"] = state.history[: state.npairs]
    return out


def pair_capacity(npairs: int, n_disks: int) -> int:
    """Rows allocated for a Verlet list of npairs pairs among n_disks disks (room to grow)."""
    return max(2 * npairs, 8 * n_disks)


def state_from_fields(fields: dict) -> State:
    """The State of :func:`saved_fields`'s dict (arrays copied; n_rebuilds 0 when absent, as in
    files written before it was stored).  A restart from it continues bit for bit: the same
    Verlet list, reference positions, history and clocks."""
    def array(name):
        return np.array(fields[name], dtype=_DTYPES.get(name))
    clocks = {name: kind(fields[name]) for name, kind in STATE_CLOCKS.items()
              if name in fields}
    state = State(**{name: array(name) for name in STATE_ARRAYS}, **clocks)
    for name in STATE_OPTIONAL:
        if name in fields:
            setattr(state, name, array(name))
    pairs = array("pairs").reshape(-1, 2)
    state.npairs = pairs.shape[0]
    state.pairs = np.zeros((pair_capacity(state.npairs, state.n_disks), 2), np.int64)
    state.pairs[: state.npairs] = pairs
    if "history" in fields:
        state.history = np.zeros((state.pairs.shape[0], 2))
        state.history[: state.npairs] = fields["history"]
    return state


@dataclass
class TangentSet:
    """K tangent vectors of the engine's state, reduced units, arrays (K, M, 2) (wall rows zero).

    Row q of dpos, dvel is vector q's ({dr_i}, {dv_i}); dforce its stored-force perturbation (see
    :class:`Tangent`).  qr_phase counts the steps since the last QR decomposition.
    """

    dpos: np.ndarray
    dvel: np.ndarray
    dforce: np.ndarray
    qr_phase: int = 0

    @property
    def k(self) -> int:
        return self.dpos.shape[0]

    def vector(self, q: int) -> Tangent:
        """Vector q as a :class:`Tangent` (views, not copies)."""
        return Tangent(self.dpos[q], self.dvel[q], self.dforce[q])

    def copy(self) -> "TangentSet":
        return TangentSet(self.dpos.copy(), self.dvel.copy(), self.dforce.copy(), self.qr_phase)
