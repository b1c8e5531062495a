"""
A GSD trajectory: run, read, restart
====================================

``granchaos run --trajectory traj.gsd`` (or :class:`granchaos.formats.gsd.GSDWriter` in Python)
writes HOOMD-blue's GSD format, which OVITO, freud, MDAnalysis and HOOMD read.  Positions and
velocities are float64 in granchaos's reduced units (length d_s); per-frame λ [1/s] and V [m/s]
are in ``log/granchaos/``.  Any frame restarts the run bit for bit.
"""
import tempfile
from pathlib import Path

import gsd.hoomd
import matplotlib.pyplot as plt
import numpy as np

from granchaos import Config, Simulation
from granchaos.config import ModelParams, SettleParams
from granchaos.formats.gsd import GSDWriter, simulation_from_gsd

config = Config(model=ModelParams(n_mobile=120, period=30.0),
                settle=SettleParams(speed=2e-3, hold=0.1))
sim = Simulation.from_seed(config, seed=2)
sim.settle()
sim.init_perturbation()
path = Path(tempfile.mkdtemp()) / "traj.gsd"
with GSDWriter(path, sim, every=0.05) as traj:   # a frame every 0.05 s
    traj.write(sim)
    sim.run(duration=0.3, writers=[traj])

# %%
# Read it with the gsd package (what OVITO's and HOOMD's readers are built on).
with gsd.hoomd.open(str(path)) as frames:
    t = np.array([f.log["granchaos/time"][0] for f in frames])
    lam = np.array([f.log["granchaos/lambda"][0] for f in frames])
    last = frames[-1]
print(f"{len(t)} frames, types {last.particles.types}, positions {last.particles.position.dtype}")
mobile = last.particles.typeid != 2
fig, (ax_d, ax_l) = plt.subplots(1, 2, figsize=(10, 4.5))
xy = last.particles.position[:, :2]
ax_d.scatter(xy[~mobile, 0], xy[~mobile, 1], s=4, c="0.6")
dots = ax_d.scatter(xy[mobile, 0], xy[mobile, 1], s=14,
                    c=np.log10(np.maximum(last.log["particles/lyapunov_weight"][mobile], 1e-12)))
fig.colorbar(dots, ax=ax_d, label="log10 w_i")
ax_d.set_aspect("equal")
ax_d.set_title("last frame, positions [d_s]")
ax_l.plot(t[1:], lam[1:], "o-")
ax_l.set_xlabel("t [s]")
ax_l.set_ylabel("λ at the frame's step [1/s]")
fig.tight_layout()

# %%
# Restart from frame 2 and check that it continues the run bit for bit.
again = simulation_from_gsd(path, 2)
again.run(steps=sim.state.step - again.state.step)
print("bitwise identical:", np.array_equal(again.state.pos, sim.state.pos)
      and np.array_equal(again.state.vel, sim.state.vel))
