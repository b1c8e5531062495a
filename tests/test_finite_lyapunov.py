"""Finite perturbations (two trajectories, Benettin; issue 26 item 3).

* A disk resting on a fixed wall disk under gravity: while the contact stays closed Eq. (1) is
  linear in the normal coordinate, so the normal mode is the damped oscillation of the step map
  whose complex pair has modulus sqrt(1 - gamma_n dt / m) (tests/test_spectrum.py): the
  finite-perturbation rate converges to mu = ln(1 - gamma_n dt / m) / (2 dt) as eps -> 0, and
  departs from it once eps exceeds the resting overlap (the contact opens: the non-smooth jump).
* On a short run of a small rotating drum, eps = 1e-8 agrees with the tangent vector's growth
  over the same intervals.
* The reference trajectory is bitwise that of a plain run.
"""
from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from conftest import D_S, prepared_with_tangent, table1_model
from granchaos import Config, Simulation
from granchaos.finite_lyapunov import (check_finite_options, finite_perturbation, read_finite,
                                       write_finite)
from granchaos.stepping import advance, new_state, refresh_forces, zero_tangent


def resting_disk():
    """A small disk resting on one wall disk fixed at the origin, under gravity, at rest (its
    transient damped away), its vertical unit tangent vector (the contact normal) and the
    resting overlap [d_s]."""
    model = dataclasses.replace(table1_model(), n_wall=1, radius=0.0)
    cd = 0.5 * (D_S + model.d_wall)
    state = new_state(model, np.array([[0.0, cd - 1.0 / model.kn]]), np.array([D_S]))
    advance(state, model, 40_000, 0.0)
    sim = Simulation(Config(), state)
    sim.tangent = zero_tangent(state)
    sim.tangent.dpos[0, 1] = 1.0
    sim.tangent.dforce[0, 1] = -model.kn  # the stored force's derivative along it (at rest)
    overlap = cd - state.pos[0, 1]
    return sim, overlap


def normal_mode_condition(model) -> float:
    """Condition number of the eigenvectors of the one-step map of the normal mode, in the
    coordinates (x, v) of the tangent's norm: x the normal coordinate, w the half-kicked
    velocity, F = -k x - gamma w (m = 1), w' = w + dt F(x, w), x' = x + dt w', and the recorded
    velocity v = w + (dt/2) F (the second half kick).  A vector's norm stays within this factor
    of |v_0| modulus^k, so its mean log growth over T steps is within ln(cond) / T of
    ln(modulus) = ln(1 - gamma dt) / 2."""
    kn, gn, _, _ = model.contact_params
    dt = model.dt
    a = np.array([[1.0 - dt * dt * kn, dt * (1.0 - dt * gn)], [-dt * kn, 1.0 - dt * gn]])
    to_v = np.array([[1.0, 0.0], [-0.5 * dt * kn, 1.0 - 0.5 * dt * gn]])
    vals, vecs = np.linalg.eig(a)
    assert np.allclose(abs(vals), math.sqrt(1.0 - gn * dt), rtol=1e-12)
    return float(np.linalg.cond(to_v @ vecs))


def test_resting_disk_converges_to_the_damped_mode_as_eps_goes_to_zero():
    """The tangent's mean rate is mu within the oscillation's bound ln(cond)/T (the vector starts
    with its consistent stored-force perturbation, so the 2-d map holds from step 1).
    While eps stays below the resting overlap the copy's contact never opens and Eq. (1) is
    linear along the normal, so lambda_eps is the tangent's rate up to the rounding of a
    separation of eps between states of ~1 d_s (relative 1e-16/eps of D per interval): measured
    at most 3e-4 1/s at eps = 1e-10, held to 1e-4 |mu| (0.0125 1/s).  At eps = 10 overlaps
    the contact opens in the copy and its rate departs (measured by 17 1/s)."""
    sim, overlap = resting_disk()
    model = sim.model
    kn, gn, _, _ = model.contact_params
    to_si = lambda x: model.units.to_si(x, "rate")  # noqa: E731
    mu = to_si(math.log(1.0 - gn * model.dt) / (2.0 * model.dt))
    steps, every = 20_000, 10
    small = [1e-10, 1e-8, 1e-6, 1e-3 * overlap, 0.5 * overlap]
    (rec,) = finite_perturbation(sim, steps, small + [10.0 * overlap], every, rotating=False)
    mean = np.mean(rec.lam_eps, axis=1)
    tangent = np.mean(rec.lam_tangent_all)
    t_red = steps * model.dt
    bound = to_si(math.log(normal_mode_condition(model)) / t_red)
    assert abs(tangent - mu) <= bound, (tangent, mu, bound)
    for e, m in zip(small, mean[:-1]):
        assert abs(m - tangent) <= 1e-4 * abs(mu), (e, m, tangent)
    assert abs(mean[-1] - tangent) > 100 * 1e-4 * abs(mu)  # the contact opens


@pytest.fixture(scope="module")
def drum_start():
    """A small settled drum turned 300 steps with its tangent (tests take deep copies)."""
    cfg = Config.from_dict({"model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
                            "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0}})
    return prepared_with_tangent(cfg, 5, steps=300)


@pytest.fixture(scope="module")
def drum_run(drum_start):
    sim, plain = copy.deepcopy(drum_start), copy.deepcopy(drum_start)
    recs = finite_perturbation(sim, 2000, [1e-8, 1e-4], [10, 100])
    return sim, plain, recs


def test_reference_trajectory_is_bitwise_a_plain_run(drum_run):
    sim, plain, _ = drum_run
    plain.run(steps=2000)
    for name in ("pos", "vel", "force", "ncontact"):
        assert np.array_equal(getattr(sim.state, name), getattr(plain.state, name)), name
    for name in ("dpos", "dvel", "dforce"):
        assert np.array_equal(getattr(sim.tangent, name), getattr(plain.tangent, name)), name


def test_small_eps_agrees_with_the_tangent_on_a_short_drum_run(drum_run):
    """eps = 1e-8: per interval, lambda_eps - lambda_tangent is second order, O(eps) relative
    to the interval's growth, except in an interval where a contact of the copy opens or closes
    at a different step than the reference's (the damping jump the derivative leaves out; at
    eps = 1e-8 rare): the median difference is below 1e-4 of the typical |lambda| and the run
    means agree to 1 %."""
    _, _, recs = drum_run
    for rec in recs:
        diff = np.abs(rec.lam_eps[0] - rec.lam_tangent_all)
        scale = np.median(np.abs(rec.lam_tangent_all))
        assert np.median(diff) <= 1e-4 * scale, rec.every
        assert abs(np.mean(rec.lam_eps[0]) - np.mean(rec.lam_tangent_all)) <= 1e-2 * scale
        assert rec.lam_eps.shape == (2, 2000 // rec.every)


@pytest.fixture(scope="module", params=[("spring", True), ("spring", False)],
                ids=["spring+rotation", "spring"])
def frictional_drum_run(request):
    """The small drum of drum_run with static friction (and rotating disks): settled with
    Eq. (1), switched to the model, turned 300 steps, then 2000 steps with copies at 1e-8."""
    friction, rotation = request.param
    base = {"n_mobile": 60, "n_wall": 40, "period": 36.0}
    cfg = Config.from_dict({"model": base,
                            "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0}})
    settled = Simulation.from_seed(cfg, 5)
    settled.settle()
    fcfg = Config.from_dict({"model": {**base, "friction": friction, "rotation": rotation},
                             "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0}})
    state = settled.state.copy()
    state.spin = state.torque = state.history = None
    sim = Simulation(fcfg, state, settled.seed)
    refresh_forces(sim.state, sim.model)
    sim.init_perturbation()
    sim.run(steps=300)
    plain = Simulation(fcfg, sim.state.copy(), sim.seed)
    plain.tangent = sim.tangent.copy()
    recs = finite_perturbation(sim, 2000, [1e-8, 1e-3], [10])
    return sim, plain, recs


def test_frictional_copies_agree_with_the_tangent_and_ride_on_a_plain_run(frictional_drum_run):
    """The spring (and rotation) model: the copies carry spins, torques and every contact's xi
    (the reference's xi taken onto each copy's own pair list by pair key when they are
    rescaled), measured in the model's own norm (with (d/2)^2 domega^2 when disks rotate).
    The reference stays bitwise a plain run (history and spins too); at eps = 1e-8 the median
    per-interval difference from the tangent's lambda_all (now computed by the frictional loop)
    is below 1e-4 of the typical |lambda| (measured 4e-5 and 5e-5: rounding, 5e-7 at 1e-6) and
    the run means agree to 1 %; at eps = 1e-3 they do not (median 0.17 and 0.22 of |lambda|:
    the slip/stick and contact switches a finite copy feels)."""
    sim, plain, (rec,) = frictional_drum_run
    plain.run(steps=2000)
    for name in ("pos", "vel", "force", "spin", "torque", "ncontact"):
        assert np.array_equal(getattr(sim.state, name), getattr(plain.state, name)), name
    n = sim.state.npairs
    assert np.array_equal(sim.state.history[:n], plain.state.history[:n])
    for name in ("dpos", "dvel", "dspin"):
        assert np.array_equal(getattr(sim.tangent, name), getattr(plain.tangent, name)), name
    assert np.all(np.isfinite(rec.lam_tangent_all))
    scale = np.median(np.abs(rec.lam_tangent_all))
    diff = np.abs(rec.lam_eps[0] - rec.lam_tangent_all)
    assert np.median(diff) <= 1e-4 * scale
    assert abs(np.mean(rec.lam_eps[0]) - np.mean(rec.lam_tangent_all)) <= 1e-2 * scale
    assert np.median(np.abs(rec.lam_eps[1] - rec.lam_tangent_all)) > 1e-2 * scale


def test_a_group_of_copies_is_bitwise_the_same_alone(drum_start, drum_run):
    """On the drum the copies of interval n follow the reference in calls up to their own
    renormalisations, and a split of a call changes no bit: the n = 100 record ridden beside
    n = 10 (the reference then advanced 10 steps a call) is bitwise the one ridden alone in
    its copies' rates; the reference's interval means are sums of 10 sums of 10 there, and
    agree to rounding."""
    _, _, recs = drum_run
    alone = copy.deepcopy(drum_start)
    (rec,) = finite_perturbation(alone, 2000, [1e-8, 1e-4], [100])
    together = next(r for r in recs if r.every == 100)
    for k in ("t", "lam_eps", "lam_eps_nr"):
        assert np.array_equal(getattr(rec, k), getattr(together, k), equal_nan=True), k
    for k in ("lam_tangent_all", "lam_tangent", "V"):
        np.testing.assert_allclose(getattr(rec, k), getattr(together, k), rtol=1e-12,
                                   atol=1e-12 * np.abs(getattr(rec, k)).max())


def test_write_read_round_trip(drum_run, tmp_path):
    _, _, recs = drum_run
    path = tmp_path / "f.h5"
    write_finite(path, Config(), 5, recs)
    attrs, back = read_finite(path)
    assert attrs["seed"] == "5" and "git_commit" in attrs and "config" in attrs
    for a, b in zip(recs, back):
        assert a.every == b.every and np.array_equal(a.lam_eps, b.lam_eps)
        assert np.array_equal(a.t, b.t)


@pytest.mark.parametrize("eps, every, needle", [
    ([0.0], 10, "epsilon = 0.0 must lie in (0, 1)"),
    ([float("nan")], 10, "epsilon = nan"),
    ([1e-8], 0, "every = 0 must be an integer >= 1"),
])
def test_bad_options_name_the_field(eps, every, needle):
    with pytest.raises(ValueError) as info:
        check_finite_options(eps, every)
    assert needle in str(info.value)


@pytest.mark.parametrize("args, needle", [
    (["--epsilon", "0"], "epsilon = 0.0 must lie in (0, 1)"),
    (["--every", "0"], "every = 0 must be an integer >= 1"),
])
def test_cli_bad_option_is_a_one_line_error(args, needle, tmp_path, capsys):
    from granchaos.cli import main

    out = tmp_path / "f.h5"
    assert main(["finite", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not out.exists()


# ------------------------------------------------ copies on a protocol's records, the runs file

PAIR_EVERY = [10, 25]


@pytest.fixture(scope="module")
def pair_finite():
    """A pair run of the small drum (conftest.SMALL_ENSEMBLE) with copies on both records, and
    the plain pair run of the same seed."""
    from conftest import SMALL_ENSEMBLE
    from granchaos.finite_lyapunov import finite_protocol_run
    from granchaos.protocols import RunResult, run_protocol

    cfg = Config.from_dict(SMALL_ENSEMBLE)
    result = RunResult()
    recs = finite_protocol_run(cfg, 7, [1e-8, 1e-3], PAIR_EVERY, "pair", result=result)
    return cfg, recs, result, run_protocol("pair", cfg, 7)


def test_pair_copies_ride_on_the_plain_pair_trajectory(pair_finite):
    """The reference of the copies is the plain pair run, bitwise: the avalanche snapshot at the
    drum's stop (after the onset record and the rotating part of the decay) is equal, and each
    interval's record lambda is the mean of the plain run's lambda over the same steps (to
    rounding of the two sums' orders); the decay record runs through the stop."""
    cfg, recs, result, plain = pair_finite
    for key in ("positions", "velocities"):
        assert np.array_equal(result.snapshots["avalanche"][key], plain.snapshots["avalanche"][key])
    assert result.stop_times == plain.stop_times and not result.records
    for name in ("onset", "decay"):
        lam = plain.records[name].lam
        for rec in recs[name]:
            k = rec.t.size
            assert k == lam.size // rec.every and np.allclose(rec.t[-1], k * rec.every * rec.dt)
            mean = lam[: k * rec.every].reshape(k, rec.every).mean(axis=1)
            np.testing.assert_allclose(rec.lam_tangent, mean, rtol=1e-12, atol=1e-12)


def test_small_eps_agrees_with_the_tangent_through_the_stop(pair_finite):
    """eps = 1e-8 on the decay record (the drum stops in it) agrees with the tangent's rate per
    interval as on a turning drum (median relative difference below 1e-4), and eps = 1e-3 does
    not (contacts of the copy switch at other steps: a median difference above 1e-4)."""
    _, recs, _, _ = pair_finite
    for rec in recs["decay"]:
        scale = np.median(np.abs(rec.lam_tangent_all))
        small = np.median(np.abs(rec.lam_eps[0] - rec.lam_tangent_all))
        large = np.median(np.abs(rec.lam_eps[1] - rec.lam_tangent_all))
        assert small <= 1e-4 * scale < large, (rec.every, small, large, scale)


def test_binned_record_is_the_mean_of_its_intervals(pair_finite):
    _, recs, _, _ = pair_finite
    rec = recs["onset"][0]  # n = 10 steps = 0.4 ms; bins of 0.01 s hold 25 intervals
    b = rec.binned(0.01)
    per = 25
    nb = rec.t.size // per
    assert b.t.size == nb and np.allclose(b.t, (np.arange(nb) + 0.5) * 0.01)
    np.testing.assert_allclose(b.lam_eps, rec.lam_eps[:, : nb * per].reshape(2, nb, per).mean(-1),
                               rtol=1e-13)
    np.testing.assert_allclose(b.V, rec.V[: nb * per].reshape(nb, per).mean(-1), rtol=1e-13)
    with pytest.raises(ValueError, match="not a whole number of intervals"):
        rec.binned(0.0101)


def test_runs_file_inserts_runs_in_order_and_refuses_mismatches(pair_finite, tmp_path):
    from granchaos.errors import GranchaosError
    from granchaos.formats.finite_runs import add_run, read_runs

    cfg, recs, _, _ = pair_finite
    ident = {"config": cfg.to_json(), "protocol": "pair", "ensemble_seed": 0, "bin": 0.01}
    binned = {name: [r.binned(0.01) for r in rs] for name, rs in recs.items()}
    shifted = {name: [dataclasses.replace(r, lam_eps=r.lam_eps + 1.0) for r in rs]
               for name, rs in binned.items()}
    path = tmp_path / "runs.h5"
    add_run(path, ident, 5, binned, "cmd")
    add_run(path, ident, 2, shifted, "cmd")
    attrs, back = read_runs(path)
    assert attrs["runs"].tolist() == [2, 5] and attrs["format"] == "granchaos-finite-runs/1"
    for name in ("onset", "decay"):
        for r, s in zip(binned[name], shifted[name]):
            got = back[name][r.every]
            assert got.lam_eps.shape == (2, 2, r.t.size)
            assert np.array_equal(got.lam_eps[1], r.lam_eps)
            assert np.array_equal(got.lam_eps[0], s.lam_eps)
            assert np.array_equal(got.t, r.t)
    before = path.read_bytes()
    with pytest.raises(GranchaosError, match="holds run 5 already"):
        add_run(path, ident, 5, binned, "cmd")
    with pytest.raises(GranchaosError, match="its bin differs"):
        add_run(path, {**ident, "bin": 0.02}, 6, binned, "cmd")
    with pytest.raises(GranchaosError, match="records and intervals differ"):
        add_run(path, ident, 6, {"onset": binned["onset"]}, "cmd")
    assert path.read_bytes() == before


def test_runs_files_of_one_study_read_together_in_run_order(pair_finite, tmp_path):
    """read_many: the runs of several files as one file would hold them (bitwise), and a run in
    two files or a file of another bin refused in one line."""
    from granchaos.errors import GranchaosError
    from granchaos.formats.finite_runs import add_run, read_many, read_runs

    cfg, recs, _, _ = pair_finite
    ident = {"config": cfg.to_json(), "protocol": "pair", "ensemble_seed": 0, "bin": 0.01}
    runs = {i: {name: [dataclasses.replace(r.binned(0.01), lam_eps=r.binned(0.01).lam_eps + i)
                       for r in rs] for name, rs in recs.items()} for i in (1, 4, 7)}
    one, a, b = tmp_path / "one.h5", tmp_path / "a.h5", tmp_path / "b.h5"
    for i in (1, 4, 7):
        add_run(one, ident, i, runs[i], "cmd")
    add_run(a, ident, 4, runs[4], "cmd")
    add_run(b, ident, 7, runs[7], "cmd")
    add_run(b, ident, 1, runs[1], "cmd")
    attrs, together = read_many([a, b])
    want_attrs, want = read_runs(one)
    assert attrs["runs"].tolist() == [1, 4, 7] == want_attrs["runs"].tolist()
    for name, by_n in want.items():
        for n, rec in by_n.items():
            for k in ("epsilons", "t", "lam_eps", "lam_eps_nr", "lam_tangent_all",
                      "lam_tangent", "V"):
                assert np.array_equal(getattr(together[name][n], k), getattr(rec, k)), (name, k)
    with pytest.raises(GranchaosError, match="run 1 is in an earlier file too"):
        read_many([a, b, one])
    other = tmp_path / "other.h5"
    add_run(other, {**ident, "bin": 0.02}, 9,
            {name: [r.binned(0.01) for r in rs] for name, rs in recs.items()}, "cmd")
    with pytest.raises(GranchaosError, match="its bin differs"):
        read_many([a, other])
    with pytest.raises(GranchaosError, match="no runs file"):
        read_many([])


def test_cli_into_resumes_and_the_summary_pairs_the_runs(tmp_path, capsys):
    """`granchaos finite --into` adds runs i..i+N-1, skipping those the file holds; the summary
    pairs them: at eps = 1e-8 every window difference lambda_eps - lambda_tangent is below
    1e-3 of |lambda| and the fitted roots agree to 1e-3 s, with a bootstrap error."""
    from conftest import SMALL_ENSEMBLE, write_toml
    from granchaos.cli import main
    from granchaos.finite_study import finite_summary
    from granchaos.formats.finite_runs import run_indices

    toml = write_toml(tmp_path / "small.toml", SMALL_ENSEMBLE)
    path = tmp_path / "runs.h5"
    args = ["finite", "--config", str(toml), "--protocol", "pair", "--into", str(path),
            "--epsilon", "1e-8", "--every", "10", "--bin", "0.01", "--quiet"]
    assert main([*args, "--index", "0", "--runs", "2"]) == 0
    assert main([*args, "--index", "0", "--runs", "4"]) == 0
    assert "4 runs (2 computed now)" in capsys.readouterr().out
    assert run_indices(path).tolist() == [0, 1, 2, 3]
    s = finite_summary(path, n_boot=200, window_s=0.05,
                       fits={"onset": (0.0, 0.1), "decay": (0.0, 0.1)})
    assert s["runs"] == 4 and s["epsilons"] == [1e-8]
    for name in ("onset", "decay"):
        rows = s["records"][name]["every"][10]
        scale = max(abs(m) for m in rows["tangent_means"])
        (d,) = rows["tangent"]
        for w in d["windows"]:
            assert abs(w["difference"]) <= 1e-3 * scale, (name, w)
        sc = d["sign_change"]
        assert abs(sc["value"]) <= 1e-3 and sc["err"] is not None and len(sc["roots_s"]) == 2


@pytest.mark.parametrize("args, needle", [
    (["--out", "x.h5", "--protocol", "pair"], "--out holds one record; protocol 'pair' has 2"),
    (["--out", "x.h5", "--runs", "3"], "--out writes one run"),
    (["--into", "x.h5", "--bin", "0.0101"], "--bin 0.0101 s is not a whole number of intervals"),
    ([], "give exactly one of --out FILE"),
])
def test_cli_finite_usage_errors_are_one_line(args, needle, tmp_path, capsys, monkeypatch):
    from granchaos.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["finite", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not (tmp_path / "x.h5").exists()


def test_epsilon_law_recovers_a_known_offset_and_slope(tmp_path):
    """finite_study.epsilon_law on a runs file whose lambda_eps - lambda_tangent_all is, in the
    fit window, exactly a_r + b_r (log10 eps - mean) for each run r: the mean offset and slope
    per decade over runs are recovered to rounding, with the standard errors of a_r and b_r;
    outside the window the series differ and must not count."""
    import json

    from granchaos.finite_study import epsilon_law
    from granchaos.formats.finite_records import FiniteRecord
    from granchaos.formats.finite_runs import write_runs

    rng = np.random.default_rng(5)
    eps = np.array([1e-10, 1e-8, 1e-6, 1e-4])
    x = np.log10(eps) - np.log10(eps).mean()
    R, B = 6, 250
    t = (np.arange(B) + 0.5) * 0.1  # 25 s of 0.1 s bins
    a = rng.normal(0.3, 0.05, R)
    b = rng.normal(-0.02, 0.01, R)
    tangent = rng.normal(-1.0, 0.2, (R, B))
    inside = (t >= 10.0) & (t < 20.0)
    lam_eps = tangent[:, None, :] + rng.normal(0.0, 1.0, (R, eps.size, B))  # off-window noise
    lam_eps[:, :, inside] = (tangent[:, None, inside]
                             + (a[:, None] + b[:, None] * x[None, :])[:, :, None])
    rec = FiniteRecord(10, 4.1e-5, eps, t, lam_eps, lam_eps.copy(), tangent, tangent.copy(),
                       np.ones((R, B)))
    identity = {"config": json.dumps({}), "protocol": "onset", "ensemble_seed": "0", "bin": 0.1}
    path = tmp_path / "law.h5"
    write_runs(path, identity, np.arange(R), {"onset": {10: rec}}, "synthetic")
    law = epsilon_law(path, fits={"onset": (10.0, 20.0)})["onset"][10]
    assert law["runs"] == R and law["fit_window_s"] == [10.0, 20.0]
    assert law["offset"]["value"] == pytest.approx(a.mean(), abs=1e-12)
    assert law["offset"]["err"] == pytest.approx(a.std(ddof=1) / np.sqrt(R), rel=1e-9)
    assert law["per_decade"]["value"] == pytest.approx(b.mean(), abs=1e-12)
    assert law["per_decade"]["err"] == pytest.approx(b.std(ddof=1) / np.sqrt(R), rel=1e-9)
