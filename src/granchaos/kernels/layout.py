"""The structures the compiled run loops take (kernels/integrate.py :func:`run_steps`,
kernels/spectrum.py :func:`run_steps_k`, kernels/frictional.py :func:`run_steps_frictional`):
tuples of NumPy arrays whose fields are named here, in order.  The loops take plain tuples in
these orders and unpack them into named variables at their start: Numba types a plain tuple of
arrays on its fast C path when a call is dispatched, a named tuple through Python's ``typeof``
(measured: about 13 us more per call with the three named tuples of a one-vector call, 40 % of
the call overhead, which matters where a loop is called every few steps, as the copies of
granchaos.finite_lyapunov are).  The stepping layer builds them
(:func:`granchaos.stepping.disk_layout`, ``ring_layout``, ``output_layout``).

Every array is in reduced units (d_s, sqrt(d_s/g), m_s); M = all disks, the n_mobile mobile
disks first, then the walls; n_wall = M - n_mobile.  The loops read and write the arrays in
place; what a loop replaces (the Verlet pair list, a grown contact history) it returns.
"""
from __future__ import annotations

from collections import namedtuple

Disks = namedtuple("Disks", ["pos", "vel", "force", "diam", "is_wall", "inv_mass",
                             "pos_at_build", "ncontact"])
"""The disks: pos, vel, force (M, 2) float64 (force: the contact forces of the last step),
diam, inv_mass (M,) float64 (inv_mass 0 for walls), is_wall (M,) uint8, pos_at_build (M, 2)
the positions at the Verlet list's build, ncontact (M,) int64 the last step's contact counts."""

Rings = namedtuple("Rings", ["wall_radius", "wall_phase", "wall_group", "center",
                             "theta_start", "omega"])
"""The walls and their G >= 1 rings: wall_radius, wall_phase (n_wall,) float64 [d_s, rad],
wall_group (n_wall,) int64 (ring of each wall disk), center (2,) [d_s], theta_start, omega (G,)
[rad, rad per sqrt(d_s/g)]: ring g's angle at the end of step k of the segment is
theta_start[g] + omega[g] dt k (kernels/integrate.py :func:`place_rings`)."""

TangentRows = namedtuple("TangentRows", ["dpos", "dvel", "dforce"])
"""A tangent vector (dr, dv, dF): (M, 2) float64 for one vector; (M, 2, L) for the K vectors of
:func:`granchaos.kernels.spectrum.run_steps_k` (vector q of disk i at [i, :, q])."""

Spins = namedtuple("Spins", ["omg", "torque", "inv_inertia", "domg", "dtorque"])
"""The rotation of the frictional model: omg, torque (M,) float64 [rad per sqrt(d_s/g),
m_s g d_s], inv_inertia (M,) = 1/I (0 for walls), and the tangent's domg, dtorque (M,)."""

Outputs = namedtuple("Outputs", ["speed", "contacts", "lam", "rattlers", "max_overlap", "pr",
                                 "lam_all", "lam_si", "lam_sel", "local", "speed_drum",
                                 "torque_0", "torque_1"])
"""The per-step outputs (nsteps,) of a call, the fields of :class:`granchaos.stepping.StepRecord`
(local: (nsteps,) or empty for :func:`run_steps`, (nsteps, K) for :func:`run_steps_k`); each
loop writes those its docstring names and leaves the others as they are."""
