"""The protocol options of the reproduction study (issue 14): protocol.perturb_at and
protocol.start.  Tiny drums (conftest.SMALL_ENSEMBLE, 0.1 s records); each run takes ~0.2 s.

* The defaults are today's protocol bit for bit: a stored fixture of pair runs made with the
  code of commit d0301d6 (before the options existed), compared by sha256 of every series.
* perturb_at = "record_start" leaves the trajectory bitwise unchanged and only moves the draw of
  the tangent vector to t = 0.
* start = "drop_rotating" skips settling and starts t = 0 after the equilibration angle of
  rotation counted from the drop.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import SMALL_ENSEMBLE, write_toml
from granchaos import Config
from granchaos.cli import main
from granchaos.protocols import equilibration_time, run_protocol
from granchaos.simulation import Simulation
from ieee import ieee_digest

FIXTURE = Path(__file__).parent / "data" / "protocol_default_d0301d6.json"


def _config(**protocol) -> Config:
    return Config.from_dict({**SMALL_ENSEMBLE, "protocol": {**SMALL_ENSEMBLE["protocol"], **protocol}})


def _sha(a) -> str:
    return ieee_digest(a)


@pytest.mark.parametrize("explicit", [False, True])
def test_default_protocol_is_bitwise_that_of_d0301d6(explicit):
    stored = json.loads(FIXTURE.read_text())
    cfg = _config(start="settled", perturb_at="rotation_start") if explicit else _config()
    for seed in (3, 4):
        res = run_protocol("pair", cfg, seed)
        assert repr(res.settle_time) == stored[f"{seed}/settle_time"]
        for name, rec in res.records.items():
            for q in ("V", "lam", "rattlers"):
                key = f"{seed}/{name}/{q}"
                assert _sha(getattr(rec, q)) == stored[key]["sha256"], key


def test_record_start_moves_only_the_tangent_draw():
    base = run_protocol("pair", _config(), 5)
    late = run_protocol("pair", _config(perturb_at="record_start"), 5)
    assert late.settle_time == base.settle_time
    for name in ("onset", "decay"):
        a, b = base.records[name], late.records[name]
        for q in ("V", "rattlers", "contacts", "max_overlap"):
            assert np.array_equal(getattr(a, q), getattr(b, q)), (name, q)  # same trajectory
    # lambda differs: the perturbation was drawn 1 degree of rotation later
    assert not np.array_equal(base.records["onset"].lam, late.records["onset"].lam, equal_nan=True)
    # ... and it is exactly the draw of rotation_start applied to the state at t = 0
    cfg = _config(perturb_at="record_start")
    sim = Simulation.from_seed(cfg, 5)
    sim.settle()
    sim.run(equilibration_time(cfg), rotating=True)
    sim.init_perturbation()
    rec = sim.run(cfg.protocol.onset_duration, rotating=True)
    assert np.array_equal(rec.lam, late.records["onset"].lam, equal_nan=True)


def test_drop_rotating_starts_t0_after_the_angle_from_the_drop():
    cfg = _config(start="drop_rotating")
    res = run_protocol("pair", cfg, 6)
    assert res.settle_time == 0.0
    assert res.snapshots["settled"]["time"] == 0.0  # the drop: rotation starts at once
    # reproduce by hand: fill, perturb, rotate 1 degree (fill's overlap limit), record
    sim = Simulation.from_seed(cfg, 6)
    sim.init_perturbation()
    lead = sim.run(equilibration_time(cfg), rotating=True,
                   overlap_limit=cfg.model.settle_overlap_limit)
    assert abs(sim.angle_deg + cfg.protocol.equilibration_angle) < 1e-9  # clockwise, 1 degree
    rec = sim.run(cfg.protocol.onset_duration, rotating=True)
    assert np.array_equal(rec.V, res.records["onset"].V)
    assert np.array_equal(rec.lam, res.records["onset"].lam, equal_nan=True)
    # the fill is still falling at t = 0: far faster than any settled pile
    settled = run_protocol("onset", _config(), 6)
    assert lead.V[0] < lead.V[-1]  # dropped at rest, accelerating
    assert res.records["onset"].V.mean() > 10 * settled.records["onset"].V.mean()


def test_no_equilibration_angle_starts_the_record_with_the_rotation():
    res = run_protocol("onset", _config(equilibration_angle=0.0), 3)
    ref = run_protocol("onset", _config(), 3)
    assert res.settle_time == ref.settle_time  # same settled pile
    rec = res.records["onset"]
    assert rec.t[0] == pytest.approx(Config().model.dt) and rec.t.size == ref.records["onset"].t.size
    assert not np.array_equal(rec.V, ref.records["onset"].V)


@pytest.mark.parametrize("field, value, needle", [
    ("start", "dropped", "protocol.start = 'dropped' must be one of 'settled', 'drop_rotating'"),
    ("perturb_at", "t0", "protocol.perturb_at = 't0' must be one of"),
])
def test_bad_protocol_option_is_a_one_line_error(field, value, needle, tmp_path, capsys):
    toml = write_toml(tmp_path / "bad.toml", {**SMALL_ENSEMBLE, "protocol": {field: value}})
    assert main(["run", "--config", str(toml), "--duration", "0.01", "--out",
                 str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not (tmp_path / "r.h5").exists()


VARIANTS = Path(__file__).parent.parent / "studies" / "reproduction" / "variants"


def test_variant_configs_load_and_change_only_what_they_say():
    from granchaos.config import load_config, small_pair_contact_time
    from granchaos.ensemble_file import steps_per_bin

    default = Config().to_dict()
    expected = {"a-perturb-at-t0.toml": {("protocol", "perturb_at")},
                "b-strict-rest.toml": {("settle", "speed"), ("settle", "hold"), ("settle", "max_time")},
                "c-tau-over-dt-82.toml": {("model", "dt")},
                "d-no-equilibration.toml": {("protocol", "equilibration_angle")},
                "e-drop-rotating.toml": {("protocol", "start")},
                "f-si-metric.toml": {("lyapunov", "growth_rate")},
                "g-all-disks.toml": {("lyapunov", "growth_rate")},
                "h-elastic-cap.toml": {("model", "coulomb_cap")},
                "i-project-rattlers.toml": {("lyapunov", "project_rattlers")},
                "j-positions-metric.toml": {("lyapunov", "metric")},
                "k-velocities-metric.toml": {("lyapunov", "metric")},
                "l-no-wall-contacts.toml": {("lyapunov", "exclusion")}}
    assert sorted(p.name for p in VARIANTS.glob("*.toml")) == sorted(expected)
    for name, fields in expected.items():
        cfg = load_config(VARIANTS / name)
        got = cfg.to_dict()
        # .get: fields left out of a default config's dict (config.OMITTED_AT_DEFAULT)
        changed = {(s, k) for s in got for k in got[s] if got[s][k] != default[s].get(k)}
        assert changed == fields, name
        steps_per_bin(0.01, cfg.model.dt)  # --bin 0.01 must be whole steps
        steps_per_bin(cfg.protocol.block, cfg.model.dt)
    c = load_config(VARIANTS / "c-tau-over-dt-82.toml").model
    assert round(small_pair_contact_time(c) / c.dt) == 82
    assert load_config(VARIANTS / "b-strict-rest.toml").settle.speed == 1e-4


@pytest.mark.parametrize("growth_rate, observable", [("all_disks", "lam_all"), ("si_metric", "lam_si")])
def test_growth_rate_swaps_only_the_record_lambda(growth_rate, observable):
    """lyapunov.growth_rate (variants f, g): the trajectory and every other series are bitwise
    the default's; the record lambda is bitwise the default run's lambda_all / lambda_si."""
    base = run_protocol("pair", _config(), 6)
    cfg = Config.from_dict({**SMALL_ENSEMBLE, "lyapunov": {"growth_rate": growth_rate}})
    other = run_protocol("pair", cfg, 6)
    assert other.settle_time == base.settle_time
    for name in ("onset", "decay"):
        a, b = base.records[name], other.records[name]
        for q in ("V", "rattlers", "contacts", "max_overlap", "pr", "lam_all", "lam_si"):
            assert np.array_equal(getattr(a, q), getattr(b, q), equal_nan=True), (name, q)
        assert np.array_equal(b.lam, getattr(a, observable), equal_nan=True), name
        if growth_rate == "si_metric":
            assert not np.allclose(b.lam, a.lam, equal_nan=True), name  # a real change
        else:  # with no rattler at a step, both norms run over the same disks
            none = a.rattlers == 0
            assert np.allclose(b.lam[none], a.lam[none], rtol=1e-12, atol=0, equal_nan=True), name


@pytest.mark.parametrize("tables, needle", [
    ({"lyapunov": {"growth_rate": "full"}}, "lyapunov.growth_rate = 'full' must be one of 'paper'"),
    ({"lyapunov": {"growth_rate": "si_metric"}, "model": {"friction": "spring"}},
     "lyapunov.growth_rate = 'si_metric' is available for Eq. (1) only"),
])
def test_bad_growth_rate_is_a_one_line_error(tables, needle, tmp_path, capsys):
    toml = write_toml(tmp_path / "bad.toml", {**SMALL_ENSEMBLE, **tables,
                                              "model": {**SMALL_ENSEMBLE["model"], **tables.get("model", {})}})
    assert main(["run", "--config", str(toml), "--duration", "0.01", "--out",
                 str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not (tmp_path / "r.h5").exists()
