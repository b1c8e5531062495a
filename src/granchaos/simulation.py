"""One drum, assembled from explicit operations: fill, settle, perturb, run (the Python API).

Example (SI in, SI out)::

    from granchaos import Config, Simulation
    sim = Simulation.from_seed(Config(), seed=1)     # random fill of Table 1's drum
    sim.settle()                                     # drum at rest until the pile is at rest
    sim.init_perturbation()                          # the paper's random tangent vector
    rec = sim.run(duration=2.0, rotating=True)       # 2 s of rotation: rec.V [m/s], rec.lam [1/s]

Everything random comes from one ``numpy.random.SeedSequence`` per run: child 0 draws the fill,
child 1 the perturbation, so a run is reproducible bit for bit from its seed.

A config with ``geometry.kind = "couette"`` gives a couette cell through the same operations
(docs/shear-cell.md): ``from_seed`` fills it, ``settle`` compresses the fill to phi
(:func:`granchaos.rings.compress`), ``run`` turns every ring on its schedule
(:func:`granchaos.rings.advance_schedule`), the recording holds the ring torques.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from . import drum
from .config import Config, growth_choice, growth_source, small_pair_contact_time
from .errors import ConfigError, SimulationError
from .rings import advance_on
from .stepping import (CHUNK_STEPS, State, Tangent, TangentSet, advance,
                        growth_selection, new_state, place_walls, refresh_forces,
                        state_from_fields)
from .lyapunov import random_perturbation, random_tangent_set
from .observables import observables_for, run_observables
from .seeds import as_seed_sequence, child_seed, seed_from_record
from .units import reduce_model


class Recording:
    """Per-step observables of a run, SI units, shapes (K,), one per declared observable of
    :func:`granchaos.observables.run_observables` (which owns their names, units and order;
    observables declared with :func:`granchaos.observables.register` included), read and set
    as attributes named by their ``attr``:

    t [s] (time since the start of this recording, at the end of each step), V [m/s] the global
    speed sqrt(sum_i |v_i|^2), lam [1/s] the local Lyapunov exponent (NaN without perturbation),
    rattlers [1] mobile disks with 0 or 1 contacts, contacts [1] touching pairs, max_overlap [1]
    the largest overlap of any pair as a fraction of its smaller diameter; pr [1] the
    participation ratio of the (first) tangent vector, lam_all [1/s] its growth rate over all
    mobile disks, lam_si [1/s] its growth rate in the SI metric (NaN without perturbation);
    V_drum [m/s] the global speed in the frame turning with the drum (V with the drum at rest;
    the lab-frame V with several rings); T_ring0, T_ring1 [N m] the z-torques about the centre
    exerted by the mobile disks on wall ring 0 (the drum's wall, a cell's inner ring) and ring 1
    (a cell's outer ring; NaN with one ring; with friction or rotation the contact forces at
    their points of application), NaN in the k-vector loop;
    local, running (K, k) [1/s]: with k > 1 tangent vectors the local exponents lambda_1..k from
    QR (NaN on steps without a QR) and their running time averages ((K, 0) otherwise);
    snapshots: list of dicts from :meth:`Simulation.snapshot`.  ``series`` holds the per-step
    observables as {attr: array} (the attributes read and write it).
    """

    def __init__(self, t: np.ndarray, series: dict | None = None, local=None, running=None,
                 snapshots=None, **by_attr):
        self.t = t
        self.series = {ob.attr: np.zeros(0, ob.dtype) for ob in run_observables()}
        self.series.update(series or {})
        self.series.update(by_attr)
        self.local = np.zeros((0, 0)) if local is None else local
        self.running = np.zeros((0, 0)) if running is None else running
        self.snapshots = [] if snapshots is None else snapshots

    def __getattr__(self, name):
        series = self.__dict__.get("series")
        if series is None or name not in series:
            raise AttributeError(name)
        return series[name]

    def __setattr__(self, name, value):
        series = self.__dict__.get("series")
        if series is not None and name in series:
            series[name] = value
        else:
            object.__setattr__(self, name, value)

    def __repr__(self):
        return f"Recording(K={len(self.t)}, series={list(self.series)}, k={self.k})"

    @staticmethod
    def units() -> dict[str, str]:
        """{"t": "s", attr: SI unit} of the declared observables."""
        return {"t": "s", **{ob.attr: ob.unit for ob in run_observables()}}

    @classmethod
    def empty(cls, n: int, k: int = 1) -> "Recording":
        """Uninitialised arrays for n steps and k tangent vectors (spectrum columns for k > 1)."""
        width = k if k > 1 else 0
        series = {ob.attr: np.empty(n, ob.dtype) for ob in run_observables()}
        return cls(t=np.empty(n), series=series, local=np.empty((n, width)),
                   running=np.empty((n, width)))

    @property
    def k(self) -> int:
        """Number of spectrum columns (0 when the run had one tangent vector)."""
        return self.local.shape[1]

    def observables(self):
        """The declared observables this recording carries (granchaos.observables)."""
        return observables_for(max(self.k, 1))

    @classmethod
    def concatenate(cls, parts: list["Recording"]) -> "Recording":
        """Join consecutive recordings, times continuing from the end of the previous part (a
        series a part lacks, e.g. one registered after it was recorded, is NaN there)."""
        out = cls.empty(0, max([p.k for p in parts] + [1]))
        offset = 0.0
        snaps = []
        for p in parts:
            out.t = np.concatenate([out.t, p.t + offset])
            for name in out.series:
                x = p.series.get(name, np.full(len(p.t), np.nan))
                out.series[name] = np.concatenate([out.series[name], x])
            for name in ("local", "running"):
                setattr(out, name, np.concatenate([getattr(out, name), getattr(p, name)]))
            snaps += p.snapshots
            if len(p.t):
                offset += p.t[-1]
        out.snapshots = snaps
        return out

    def fill(self, sl: slice, part, units, lam_source: str, sim) -> None:
        """Set the steps `sl` from one compiled call's StepRecord `part` (reduced units): every
        kernel observable converted to SI by its kind (lambda from `lam_source`, the
        lyapunov.growth_rate field of the record), then every derived one from its ``derive``
        (vectorised over the call's steps, :class:`granchaos.observables.Observable`)."""
        values = {}
        for ob in run_observables():
            if ob.kernel is None:
                x = ob.derive(values, sim)
            else:
                x = getattr(part, lam_source if ob.name == "lambda" else ob.kernel)
                x = x if ob.kind is None else units.to_si(x, ob.kind)
            self.series[ob.attr][sl] = x
            values[ob.name] = self.series[ob.attr][sl]


@dataclass
class SettleResult:
    """How settling went: simulated time [s], steps [1] and the final global speed V [m/s]."""

    time: float
    steps: int
    V: float


class Simulation:
    """A drum of the paper (Section II), or a couette cell (``geometry.kind = "couette"``,
    ``cell`` its :class:`granchaos.couette.CouetteCell`; None for the drum): state, optional
    tangent vector and the config that made it.

    All public inputs and outputs are SI; the state itself is kept in reduced units
    (:class:`granchaos.stepping.State`).  A cell's state must carry ring clocks
    (:func:`granchaos.rings.state_from_geometry`; ConfigError otherwise).
    """

    def __init__(self, config: Config, state: State, seed=None):
        self.config = config
        self.model = reduce_model(config.model)
        # geometry.kind = "couette": the cell (granchaos.couette), its rings on their schedules
        # (granchaos.rings); None for the drum, whose path is the one it always was
        self.cell = None
        self._targets: np.ndarray | None = None  # a fresh fill's target diameters [d_s]
        if config.geometry.kind != "drum":
            from .geometry import geometry_for

            self.cell = geometry_for(config)
            if state.ring_theta is None:
                raise ConfigError(f"geometry.kind = {config.geometry.kind!r}: the state has no "
                                  "ring clocks (build it with Simulation.from_seed or "
                                  "granchaos.rings.state_from_geometry)")
        self.state = state
        self.tangent: Tangent | None = None
        # k > 1 vectors (config lyapunov.vectors): the set, with self.tangent its vector 0 (a
        # view), and the running sums of the local exponents since it was initialised.
        self.tangents: TangentSet | None = None
        self._local_sum = np.zeros(0)
        self._local_count = np.zeros(0, np.int64)
        self.seed = None if seed is None else as_seed_sequence(seed)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_seed(cls, config: Config | None = None, seed=0) -> "Simulation":
        """A freshly filled drum at rest: N disks at random, without overlap (child 0 of seed)."""
        config = config or Config()
        seq = as_seed_sequence(seed)
        model = reduce_model(config.model)
        rng = np.random.default_rng(child_seed(seq, 0))
        if config.geometry.kind != "drum":
            return cls._cell_from_fill(config, model, rng, seq)
        pos, diam = drum.random_fill(model, rng)
        return cls(config, new_state(model, pos, diam), seq)

    @classmethod
    def _cell_from_fill(cls, config: Config, model, rng, seq) -> "Simulation":
        """A couette cell's random fill (``CouetteCell.fill``, child 0 of the seed): the disks
        at their fill diameters, masses those of their targets, the rings at t = 0; its
        :meth:`settle` is the compression to the targets (:func:`granchaos.rings.compress`)."""
        from .geometry import geometry_for
        from .rings import state_from_geometry

        cell = geometry_for(config)
        fill = cell.fill(rng)
        state = state_from_geometry(model, cell, fill.positions, fill.fill_diameters,
                                    masses_from=fill.diameters)
        sim = cls(config, state, seq)
        sim._targets = fill.diameters
        return sim

    @classmethod
    def from_arrays(cls, config: Config, positions, diameters, velocities=None, *,
                    angle: float = 0.0, omega: float = 0.0, step: int = 0, seed=None,
                    units: str = "si") -> "Simulation":
        """A drum holding the given mobile disks, its walls placed at drum angle `angle` [rad]
        turning at `omega` [rad/s] (forces computed from the positions and velocities).

        positions (N, 2) [m] about the drum centre, diameters (N,) [m], velocities (N, 2) [m/s]
        (default 0); N must be ``config.model.n_mobile``; step: the step count of the clock;
        seed: int, SeedSequence or None.  ``units="reduced"``: positions, diameters [d_s],
        velocities [sqrt(g d_s)] and omega [rad per sqrt(d_s/g)] in the kernels' units, as
        read from a reduced-unit file (no conversion, so a restart is bit for bit)."""
        if units not in ("si", "reduced"):
            raise ValueError(f"units = {units!r} must be 'si' or 'reduced'")
        model = reduce_model(config.model)
        convert = (lambda x, kind: np.asarray(x, float)) if units == "reduced" else \
            (lambda x, kind: np.asarray(model.units.to_reduced(np.asarray(x, float), kind)))
        pos = convert(positions, "length")
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] != config.model.n_mobile:
            raise ValueError(f"positions have shape {pos.shape}; expected "
                             f"({config.model.n_mobile}, 2) (model.n_mobile)")
        vel = None if velocities is None else convert(velocities, "velocity")
        state = new_state(model, pos, convert(diameters, "length"), vel, theta=angle)
        w = float(convert(omega, "angular_velocity"))
        if w != 0.0:
            state.omega = w
            place_walls(state, angle, w)
            refresh_forces(state, model)
        state.step = int(step)
        return cls(config, state, None if seed is None else as_seed_sequence(seed))

    @classmethod
    def from_fields(cls, config: Config, fields: dict, seed=None) -> "Simulation":
        """The simulation whose state was saved as `fields` (:func:`granchaos.stepping.
        saved_fields`, reduced units), continuing bit for bit; seed: int, SeedSequence, a
        :func:`granchaos.seeds.seed_record` dict, or None."""
        if isinstance(seed, dict):
            seed = seed_from_record(seed)
        return cls(config, state_from_fields(fields), seed)

    # -- clocks -------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time since the fill [s]."""
        return self.model.units.to_si(self.state.step * self.model.dt, "time")

    @property
    def angle_deg(self) -> float:
        """Drum angle [deg] (negative when turned clockwise)."""
        return math.degrees(self.state.theta)

    @property
    def omega_si(self) -> float:
        """Signed angular velocity of the drum when rotating [rad/s]."""
        return self.model.units.to_si(self.model.omega, "angular_velocity")

    def steps_for(self, seconds: float) -> int:
        """Number of time steps in a duration [s]."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"duration = {seconds!r} s must be a non-negative number")
        return self.model.steps(seconds)

    def contact_time(self) -> tuple[float, float]:
        """(tau [s], tau/dt [1]) for the stiffest pair, two small disks (Section II.2)."""
        tau = small_pair_contact_time(self.config.model)
        return tau, tau / self.config.model.dt

    # -- operations ---------------------------------------------------------------------------
    def settle(self, progress: bool = False) -> SettleResult:
        """Let the pile fall and come to rest with the drum at rest.

        Criterion: the global speed V stays below ``settle.speed`` [m/s] for ``settle.hold`` [s];
        a SimulationError is raised if this does not happen within ``settle.max_time`` [s].
        While the random fill falls, the blow-up check allows overlaps up to
        ``model.settle_overlap_limit`` (50 %) of a diameter: with the paper's soft k_n a disk
        dropped across the drum (~4 m/s) overlaps ~35 % of d_s on impact, physically and briefly.
        """
        if self.cell is not None:
            return self._compress()
        s = self.config.settle
        u = self.model.units
        threshold = u.to_reduced(s.speed, "velocity")
        hold = max(1, self.steps_for(s.hold))
        limit = self.steps_for(s.max_time)
        chunk = max(hold // 4, 1)
        calm = 0
        done = 0
        v_last = float("nan")
        bar = tqdm(total=limit, desc="settle", unit="step", disable=not progress, leave=False)
        try:
            while calm < hold:
                if done >= limit:
                    raise SimulationError(
                        f"the pile did not settle within settle.max_time = {s.max_time} s "
                        f"(V = {v_last:.3g} m/s > settle.speed = "
                        f"{s.speed} m/s)")
                rec = advance(self.state, self.model, min(chunk, limit - done), 0.0,
                              overlap_limit=self.config.model.settle_overlap_limit)
                done += len(rec.speed)
                above = np.nonzero(rec.speed >= threshold)[0]
                calm = calm + len(rec.speed) if len(above) == 0 else len(rec.speed) - 1 - above[-1]
                v_last = u.to_si(float(rec.speed[-1]), "velocity")
                bar.update(len(rec.speed))
        finally:
            bar.close()
        return SettleResult(u.to_si(done * self.model.dt, "time"), done, v_last)

    def _compress(self) -> SettleResult:
        """A couette cell's preparation (:func:`granchaos.rings.compress`, gravity 0, rings at
        rest): grow a fresh fill's disks to their targets in ``geometry.compress_stages``
        stages to ``geometry.compress_overlap`` and ``geometry.compress_kinetic`` [J per disk],
        at most ``geometry.compress_max_time`` [s] of quench per stage; the clock then restarts
        at t = 0 of the ring schedules.  Returns the quench time [s] and steps, and V [m/s]
        after it.  A state that is not a fresh fill (already compressed) is left as it is."""
        from .rings import COMPRESS_BLOCK, compress

        u = self.model.units
        if self._targets is None:
            return SettleResult(0.0, 0, u.to_si(float(np.sqrt(np.sum(
                self.state.vel[:self.state.n_mobile] ** 2))), "velocity"))
        geo = self.config.geometry
        blocks = max(1, self.steps_for(geo.compress_max_time) // COMPRESS_BLOCK)
        done = compress(self.state, self.model, self.cell, self._targets,
                        stages=geo.compress_stages, block=COMPRESS_BLOCK,
                        overlap_tol=geo.compress_overlap, stage_overlap=geo.compress_overlap,
                        kinetic_tol=u.to_reduced(geo.compress_kinetic, "energy"),
                        max_blocks=blocks)
        self._targets = None
        v = float(np.sqrt(np.sum(self.state.vel[:self.state.n_mobile] ** 2)))
        return SettleResult(u.to_si(done.steps * self.model.dt, "time"), done.steps,
                            u.to_si(v, "velocity"))

    def init_perturbation(self, fraction: float | None = None) -> Tangent:
        """Start the tangent vector as in Section II.3 (child 1 of the run's seed).

        With ``lyapunov.vectors = k > 1`` k orthonormal vectors are started
        (:func:`granchaos.lyapunov.random_tangent_set`: vector 0 from the same draw); the returned
        Tangent is then vector 0 (a view into :attr:`tangents`)."""
        if self.seed is None:
            raise ValueError("this simulation has no seed; pass one to Simulation(..., seed=)")
        frac = self.config.protocol.perturbation_fraction if fraction is None else fraction
        rng = np.random.default_rng(child_seed(self.seed, 1))
        k = self.config.lyapunov.vectors
        if k > 1:
            self.tangents = random_tangent_set(self.state, rng, k, frac)
            self.tangent = self.tangents.vector(0)
            self._local_sum = np.zeros(k)
            self._local_count = np.zeros(k, np.int64)
        else:
            self.tangents = None
            self.tangent = random_perturbation(self.state, rng, frac)
        return self.tangent

    def _advance(self, k: int, omega: float, limit: float):
        """One compiled call on the simulation's geometry (:func:`granchaos.rings.advance_on`):
        the one-vector loop, or the k-vector loop when tangents are set; limit is the blow-up
        overlap limit (a fraction of the smaller diameter)."""
        return advance_on(self.state, self.model, self.cell, k, omega, self.tangent,
                          overlap_limit=limit, growth=self._growth_selection(),
                          tangents=self.tangents, qr_every=self.config.lyapunov.qr_every)

    def _growth_selection(self) -> np.ndarray | None:
        """The compiled loop's growth argument for lyapunov.metric, .exclusion and
        .project_rattlers (None for the three growth_rate aliases without projection: the loop
        then runs exactly as it always has)."""
        ly = self.config.lyapunov
        selected = growth_source(ly) == "lam_sel"
        if not (selected or ly.project_rattlers):
            return None
        metric, exclusion = growth_choice(ly) if selected else (None, None)
        return growth_selection(self.model, metric, exclusion, ly.project_rattlers)

    def _running_average(self, local: np.ndarray) -> np.ndarray:
        """Running time averages (K, k) of the local exponents (reduced units) since the tangent
        set was initialised, continuing the sums kept on the simulation."""
        finite = np.isfinite(local)
        sums = self._local_sum + np.cumsum(np.where(finite, local, 0.0), axis=0)
        counts = self._local_count + np.cumsum(finite, axis=0)
        if len(local):
            self._local_sum, self._local_count = sums[-1].copy(), counts[-1].copy()
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)

    def run(self, duration: float | None = None, *, steps: int | None = None,
            rotating: bool = True, progress: bool = False, snapshot_every: float | None = None,
            desc: str = "run", writers=(), overlap_limit: float | None = None) -> Recording:
        """Advance by `duration` seconds (or `steps`), the drum turning or at rest.

        Starting or stopping the rotation relative to the previous call is abrupt, at this step.
        With a perturbation initialised, lambda(t) is computed every step.  snapshot_every [s]
        stores snapshots along the way (and at the end).  writers: objects with ``period_steps``
        (int) and ``write(sim)`` (e.g. :class:`granchaos.formats.h5md.H5MDWriter`), called at the
        chunk boundaries every period_steps steps of this run and at its end; they only read the
        state, so a run with writers is bitwise the run without.  overlap_limit [1]: the
        blow-up threshold of this call (default ``model.overlap_limit``; a freshly dropped fill
        needs ``model.settle_overlap_limit``).  Returns the per-step Recording (SI).
        """
        if (duration is None) == (steps is None):
            raise ValueError("give exactly one of duration (s) or steps")
        n = self.steps_for(duration) if steps is None else int(steps)
        if n < 0:
            raise ValueError(f"steps = {n} must be >= 0")
        if self.cell is not None and not rotating:
            raise SimulationError("a couette cell runs its rings on their schedules "
                                  "(geometry.*_omega, *_start, *_stop): rotating=False is "
                                  "not available; set a ring's stop time instead")
        omega = self.model.omega if rotating else 0.0
        limit = self.config.model.overlap_limit if overlap_limit is None else overlap_limit
        every = None if snapshot_every is None else max(1, self.steps_for(snapshot_every))
        rec = Recording.empty(n, 1 if self.tangents is None else self.tangents.k)
        u = self.model.units
        lam_source = growth_source(self.config.lyapunov)
        done = 0
        with tqdm(total=n, desc=desc, unit="step", disable=not progress, leave=False) as bar:
            while done < n:
                k = min(CHUNK_STEPS, n - done)
                for period in [every] + [w.period_steps for w in writers]:
                    if period is not None:
                        k = min(k, period - (done % period))
                part = self._advance(k, omega, limit)
                sl = slice(done, done + k)
                rec.fill(sl, part, u, lam_source, self)
                if rec.k:
                    rec.local[sl] = u.to_si(part.local, "rate")
                    rec.running[sl] = u.to_si(self._running_average(part.local), "rate")
                done += k
                if every is not None and (done % every == 0 or done == n):
                    rec.snapshots.append(self.snapshot())
                for w in writers:
                    if done % w.period_steps == 0 or done == n:
                        if hasattr(w, "observe"):  # per-frame lambda [1/s], V [m/s]
                            w.observe(rec.lam[done - 1], rec.V[done - 1])
                        w.write(self)
                bar.update(k)
        rec.t[:] = u.to_si((np.arange(1, n + 1)) * self.model.dt, "time")
        return rec

    def snapshot(self) -> dict:
        """Positions (M, 2) [m], velocities (M, 2) [m/s], diameters (M,) [m], is_wall (M,) and
        the time [s] and drum angle [deg] of the current state; with a perturbation also the
        per-disk weights w_i (N,) [1] of the (first) tangent vector and their Spearman
        correlations with the disk speed and contact count (granchaos.lyapunov.localisation)."""
        from .lyapunov import localisation

        u = self.model.units
        s = self.state
        snap = {
            "time": self.time,
            "angle_deg": self.angle_deg,
            "positions": u.to_si(s.pos.copy(), "length"),
            "velocities": u.to_si(s.vel.copy(), "velocity"),
            "diameters": u.to_si(s.diam.copy(), "length"),
            "is_wall": s.is_wall.copy(),
        }
        if self.tangent is not None and s.ncontact is not None:
            snap.update(localisation(s, self.tangent))
        return snap
