"""Composable growth-rate choices (issue 26, items 1-2): lyapunov.metric x lyapunov.exclusion and
lyapunov.project_rattlers.

* Tangent-only: every choice leaves the trajectory bitwise that of the default run.
* Each (metric, exclusion) is the growth of its norm: lam_sel equals a NumPy reference computed
  from the tangent vectors recorded before and after each step (rel 1e-10: the kernel and NumPy
  sum the same ~60 non-negative terms in different orders, an error of a few ulps of the sums).
* The projection keeps the rattlers' rows of (dr, dv, dF) exactly zero after every step, and its
  lambda is the growth of the projected vector's norm.
* The growth_rate aliases are bitwise the channels they always were.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.config import (GROWTH_ALIASES, GROWTH_EXCLUSIONS, GROWTH_METRICS, ConfigError,
                              LyapunovParams, growth_source)
from granchaos.stepping import advance, growth_selection, metric_weights

SMALL = Config.from_dict({"model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
                          "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0}})
STEPS = 300  # steps of the rotating small drum per comparison (0.04 s)
CHOICES = list(itertools.product(GROWTH_METRICS, GROWTH_EXCLUSIONS))


@pytest.fixture(scope="module")
def settled():
    sim = Simulation.from_seed(SMALL, 5)
    sim.settle()
    return sim


def perturbed(settled, **lyapunov) -> Simulation:
    """A copy of the settled small drum with the given [lyapunov] options, perturbed."""
    cfg = SMALL.replace(lyapunov=LyapunovParams(**lyapunov))
    sim = Simulation(cfg, settled.state.copy(), settled.seed)
    sim.init_perturbation()
    return sim


@pytest.fixture(scope="module")
def default_run(settled):
    sim = perturbed(settled)
    rec = sim.run(steps=STEPS)
    return sim, rec


TRAJECTORY = ("pos", "vel", "force", "ncontact", "pairs")
SERIES = ("V", "rattlers", "contacts", "max_overlap")
TANGENT_SERIES = ("lam", "pr", "lam_all", "lam_si")


def assert_same_trajectory(a, rec_a, b, rec_b):
    for name in TRAJECTORY:
        assert np.array_equal(getattr(a.state, name), getattr(b.state, name)), name
    for name in SERIES:
        assert np.array_equal(getattr(rec_a, name), getattr(rec_b, name)), name


@pytest.mark.parametrize("metric, exclusion", CHOICES)
def test_every_choice_leaves_the_trajectory_and_the_channels_bitwise(settled, default_run,
                                                                     metric, exclusion):
    base, rec0 = default_run
    sim = perturbed(settled, metric=metric, exclusion=exclusion)
    rec = sim.run(steps=STEPS)
    assert_same_trajectory(base, rec0, sim, rec)
    for name in ("pr", "lam_all", "lam_si"):
        assert np.array_equal(getattr(rec0, name), getattr(rec, name), equal_nan=True), name
    for name in ("dpos", "dvel", "dforce"):
        assert np.array_equal(getattr(base.tangent, name), getattr(sim.tangent, name)), name
    assert np.isfinite(rec.lam).mean() > 0.9  # the record lambda exists at (nearly) every step


@pytest.mark.parametrize("alias", sorted(GROWTH_ALIASES))
def test_aliases_are_the_channels_bit_for_bit(settled, default_run, alias):
    """growth_rate = alias and the (metric, exclusion) it names give the same record lambda,
    bitwise the default run's lam / lam_all / lam_si (the loop's three fixed channels)."""
    base, rec0 = default_run
    metric, exclusion = GROWTH_ALIASES[alias]
    by_alias = perturbed(settled, growth_rate=alias).run(steps=STEPS)
    by_options = perturbed(settled, metric=metric, exclusion=exclusion).run(steps=STEPS)
    channel = {"paper": "lambda", "all_disks": "lam_all", "si_metric": "lam_si"}[alias]
    expected = rec0.lam if channel == "lambda" else getattr(rec0, channel)
    assert np.array_equal(by_alias.lam, expected, equal_nan=True)
    assert np.array_equal(by_options.lam, expected, equal_nan=True)


def wall_contacts(state) -> np.ndarray:
    """Per mobile disk, the wall disks it touches (NumPy, brute force over all walls)."""
    n = state.n_mobile
    d = state.pos[:n, None, :] - state.pos[None, n:, :]
    dist = np.sqrt(np.sum(d * d, axis=2))
    reach = 0.5 * (state.diam[:n, None] + state.diam[None, n:])
    return np.sum(~(dist - reach > 0.0), axis=1)


def reference_norms(tangent, state, weights, exclusion) -> float:
    """The squared norm sum_i w_r |dr_i|^2 + w_v |dv_i|^2 over the exclusion's disks of this
    step (NumPy)."""
    n = state.n_mobile
    sq = (weights[0] * np.sum(tangent.dpos[:n] ** 2, axis=1)
          + weights[1] * np.sum(tangent.dvel[:n] ** 2, axis=1))
    nc = state.ncontact[:n]
    keep = {"non_rattlers": nc > 1, "none": np.ones(n, bool),
            "no_wall_contacts": nc - wall_contacts(state) > 1}[exclusion]
    return float(sq[keep].sum())


def step_by_step(sim, growth, steps, renormalize=False):
    """Advance one step a call, keeping the tangent before and after each step (by default not
    renormalised, so that `after` carries the step's growth)."""
    out = []
    for _ in range(steps):
        before = sim.tangent.copy()
        rec = advance(sim.state, sim.model, 1, sim.model.omega, sim.tangent, growth=growth,
                      renormalize=renormalize)
        out.append((before, sim.tangent.copy(), rec, sim.state.ncontact.copy(),
                    sim.state.copy()))
    return out


@pytest.mark.parametrize("metric", GROWTH_METRICS)
def test_each_metric_is_the_growth_of_its_norm(settled, metric):
    sim = perturbed(settled)
    sim.run(steps=100)  # let the vector align a little and the pile start to move
    dt = sim.model.dt
    w = metric_weights(sim.model, metric)
    differ = 0
    for exclusion in GROWTH_EXCLUSIONS:
        probe = Simulation(sim.config, sim.state.copy(), sim.seed)
        probe.tangent = sim.tangent.copy()
        for before, after, rec, _, state in step_by_step(
                probe, growth_selection(sim.model, metric, exclusion), 40):
            ref = 0.5 * math.log(reference_norms(after, state, w, exclusion)
                                 / reference_norms(before, state, w, exclusion)) / dt
            assert rec.lam_sel[0] == pytest.approx(ref, rel=1e-10, abs=1e-10)
            differ += rec.lam_sel[0] != rec.lam[0]
    assert differ > 0  # the choices are real changes of the record lambda


def test_no_wall_contacts_excludes_more_disks_than_non_rattlers(settled):
    """Counting only mobile-mobile contacts makes some disks on the wall rattlers."""
    sim = perturbed(settled)
    sim.run(steps=5)
    n = sim.state.n_mobile
    nc = sim.state.ncontact[:n]
    walls = wall_contacts(sim.state)
    assert np.any(walls > 0)
    assert np.sum(nc - walls > 1) < np.sum(nc > 1)


def test_chunking_does_not_change_the_selected_rate(settled):
    """lam_sel of 40 steps in one call is bitwise that of 40 one-step calls (the lazy
    renormalisation inside a call, applied at its end between calls)."""
    a = perturbed(settled)
    b = perturbed(settled)
    g = growth_selection(a.model, "positions", "no_wall_contacts", project_rattlers=True)
    whole = advance(a.state, a.model, 40, a.model.omega, a.tangent, growth=g).lam_sel
    parts = np.concatenate([r.lam_sel for _, _, r, _, _ in step_by_step(b, g, 40, renormalize=True)])
    assert np.array_equal(whole, parts)


def test_projection_keeps_rattler_components_zero_and_lambda_is_its_growth(settled, default_run):
    base, rec0 = default_run
    sim = perturbed(settled, project_rattlers=True)
    rec = sim.run(steps=STEPS)
    assert_same_trajectory(base, rec0, sim, rec)
    assert not np.allclose(rec.lam, rec0.lam, equal_nan=True)  # the vector's dynamics changed
    n = sim.state.n_mobile
    rattler = sim.state.ncontact[:n] <= 1
    assert np.all(sim.tangent.dpos[:n][rattler] == 0.0) and np.all(sim.tangent.dvel[:n][rattler] == 0.0)
    assert np.sum(sim.tangent.dpos[:n] ** 2 + sim.tangent.dvel[:n] ** 2) == pytest.approx(1.0, rel=1e-12)
    dt = sim.model.dt
    g = growth_selection(sim.model, project_rattlers=True)
    zeroed = 0
    sim = perturbed(settled, project_rattlers=True)
    for before, after, r, ncontact, _ in step_by_step(sim, g, STEPS):
        rattler = ncontact[:n] <= 1
        for a in (after.dpos, after.dvel, after.dforce):
            assert np.all(a[:n][rattler] == 0.0)
        zeroed += rattler.sum()
        keep = ~rattler
        sq = lambda t: np.sum(t.dpos[:n] ** 2 + t.dvel[:n] ** 2, axis=1)[keep].sum()  # noqa: E731
        assert r.lam[0] == pytest.approx(0.5 * math.log(sq(after) / sq(before)) / dt, rel=1e-10)
    assert zeroed > 0  # there were rattlers to project out


@pytest.mark.parametrize("lyapunov, needle", [
    ({"metric": "cgs"}, "lyapunov.metric = 'cgs' must be one of 'reduced'"),
    ({"exclusion": "walls"}, "lyapunov.exclusion = 'walls' must be one of 'non_rattlers'"),
    ({"growth_rate": "si_metric", "exclusion": "none"},
     "lyapunov.growth_rate = 'si_metric' is an alias"),
    ({"metric": "positions", "vectors": 2}, "needs lyapunov.vectors = 1"),
    ({"project_rattlers": True, "vectors": 2}, "needs lyapunov.vectors = 1"),
    ({"metric": "si", "exclusion": "none", "model": "spring"},
     "lyapunov.metric = 'si', lyapunov.exclusion = 'none' is available for Eq. (1) only"),
    ({"growth_rate": "si_metric", "model": "spring"},
     "lyapunov.growth_rate = 'si_metric' is available for Eq. (1)"),
    ({"project_rattlers": True, "model": "spring"},
     "lyapunov.project_rattlers = true is available for Eq. (1) only"),
])
def test_bad_growth_choice_names_the_field(lyapunov, needle):
    lyapunov = dict(lyapunov)
    model = {"friction": lyapunov.pop("model")} if "model" in lyapunov else {}
    with pytest.raises(ConfigError) as info:
        Config.from_dict({"lyapunov": lyapunov, "model": model})
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_bad_growth_choice_is_a_one_line_cli_error(tmp_path, capsys):
    from conftest import SMALL_ENSEMBLE, write_toml
    from granchaos.cli import main

    toml = write_toml(tmp_path / "bad.toml", {**SMALL_ENSEMBLE,
                                              "lyapunov": {"exclusion": "walls"}})
    out = tmp_path / "r.h5"
    assert main(["run", "--config", str(toml), "--duration", "0.01", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: lyapunov.exclusion = 'walls'") and "\n" not in err
    assert not out.exists()


def test_growth_source_of_each_choice():
    assert growth_source(LyapunovParams()) == "lam"
    assert growth_source(LyapunovParams(metric="si")) == "lam_si"
    assert growth_source(LyapunovParams(exclusion="none")) == "lam_all"
    assert growth_source(LyapunovParams(metric="si", exclusion="none")) == "lam_sel"
