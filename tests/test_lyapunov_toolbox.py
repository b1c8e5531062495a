"""Issue 11 beyond the spectrum kernel: config/CLI [lyapunov] vectors and qr_every, the
localisation observables (participation ratio, per-disk weights, Spearman correlations), the
lambda variants lambda_all and lambda_si, and the one declared list of observables."""
from __future__ import annotations

import dataclasses
import math

import h5py
import numpy as np
import pytest

from granchaos import Config, Simulation
from granchaos.config import ConfigError, LyapunovParams
from granchaos.stepping import advance, si_metric
from granchaos.formats.run_file import read_record, read_snapshots
from granchaos.kernels.integrate import participation_ratio as kernel_pr
from granchaos.lyapunov import disk_weights, localisation, participation_ratio
from granchaos.observables import BY_NAME, RUN_OBSERVABLES, observables_for, spectrum_width

from test_cli import FAST_TOML, assert_one_line_error, granchaos_cmd

SMALL = Config.from_dict({"model": {"n_mobile": 60, "n_wall": 40, "period": 36.0},
                          "settle": {"speed": 5e-3, "hold": 0.05, "max_time": 10.0}})


@pytest.fixture(scope="module")
def small_settled():
    sim = Simulation.from_seed(SMALL, 5)
    sim.settle()
    return sim


def fresh(sim, k=1, qr_every=1):
    """A copy of the settled small drum with lyapunov.vectors = k, perturbed."""
    cfg = SMALL.replace(lyapunov=LyapunovParams(vectors=k, qr_every=qr_every))
    out = Simulation(cfg, sim.state.copy(), sim.seed)
    out.init_perturbation()
    return out


# ----------------------------------------------------------------------------- localisation

def test_participation_ratio_limits():
    n = 37
    uniform = np.full(n, 1.0 / n)
    one = np.zeros(n)
    one[5] = 1.0
    assert participation_ratio(uniform) == pytest.approx(1.0, rel=1e-14)
    assert participation_ratio(one) == pytest.approx(1.0 / n, rel=1e-14)
    # the kernel form from sum sq and sum sq^2 (scale free)
    sq = 3.7 * np.ones(n)
    assert kernel_pr(sq.sum(), np.sum(sq * sq), n) == pytest.approx(1.0, rel=1e-14)
    assert kernel_pr(2.5, 2.5 ** 2, n) == pytest.approx(1.0 / n, rel=1e-14)
    assert math.isnan(kernel_pr(0.0, 0.0, n))


def test_weights_sum_to_one_and_kernel_pr_matches_them(small_settled):
    sim = fresh(small_settled)
    n = sim.state.n_mobile
    w0 = disk_weights(sim.tangent, n)
    assert w0.sum() == pytest.approx(1.0, rel=1e-14) and np.all(w0 >= 0)
    rec = advance(sim.state, sim.model, 1, sim.model.omega, sim.tangent, renormalize=False)
    w = disk_weights(sim.tangent, n)
    assert w.sum() == pytest.approx(1.0, rel=1e-14)
    assert rec.pr[0] == pytest.approx(participation_ratio(w), rel=1e-12)
    assert 1.0 / n <= rec.pr[0] <= 1.0


def test_lambda_all_and_lambda_si_are_the_growth_of_their_norms(small_settled):
    """One unrenormalised step: lam_all = ln(|du'|/|du|)/dt over all mobile disks; lam_si the
    same over the non-rattlers with |dr| in m and |dv| in m/s; lam the paper's (reduced)."""
    sim = fresh(small_settled)
    n = sim.state.n_mobile
    t0 = sim.tangent.copy()
    rec = advance(sim.state, sim.model, 1, sim.model.omega, sim.tangent, renormalize=False)
    t1 = sim.tangent
    dt = sim.model.dt
    keep = sim.state.ncontact[:n] > 1
    r2 = lambda t: np.sum(t.dpos[:n] ** 2, axis=1)  # noqa: E731
    v2 = lambda t: np.sum(t.dvel[:n] ** 2, axis=1)  # noqa: E731
    full = lambda t: r2(t) + v2(t)  # noqa: E731
    assert rec.lam_all[0] == pytest.approx(0.5 * math.log(full(t1).sum() / full(t0).sum()) / dt,
                                           rel=1e-10)
    L2, U2 = si_metric(sim.model)
    assert L2 == pytest.approx(SMALL.model.d_small ** 2, rel=1e-14)
    assert U2 == pytest.approx(SMALL.model.g * SMALL.model.d_small, rel=1e-14)
    si = lambda t: (L2 * r2(t) + U2 * v2(t))[keep].sum()  # noqa: E731
    assert rec.lam_si[0] == pytest.approx(0.5 * math.log(si(t1) / si(t0)) / dt, rel=1e-10)
    assert rec.lam[0] == pytest.approx(0.5 * math.log(full(t1)[keep].sum() / full(t0)[keep].sum())
                                       / dt, rel=1e-10)


def test_no_tangent_gives_nan_observables(small_settled):
    sim = Simulation(SMALL, small_settled.state.copy(), small_settled.seed)
    rec = sim.run(steps=20)
    for attr in ("lam", "pr", "lam_all", "lam_si"):
        assert np.all(np.isnan(getattr(rec, attr)))


def test_snapshot_carries_weights_and_spearman(small_settled):
    sim = fresh(small_settled)
    sim.run(steps=200)
    snap = sim.snapshot()
    w = snap["weights"]
    assert w.shape == (sim.state.n_mobile,) and w.sum() == pytest.approx(1.0, rel=1e-13)
    from scipy.stats import spearmanr
    n = sim.state.n_mobile
    speed = np.hypot(*sim.state.vel[:n].T)
    assert snap["spearman_speed"] == pytest.approx(spearmanr(w, speed).statistic, abs=1e-15)
    assert -1 <= snap["spearman_contacts"] <= 1
    loc = localisation(sim.state, sim.tangent)
    assert np.array_equal(loc["weights"], w)


# ------------------------------------------------------------------------ config and records

@pytest.mark.parametrize("bad, needle", [({"vectors": 0}, "lyapunov.vectors"),
                                         ({"qr_every": 0}, "lyapunov.qr_every"),
                                         ({"vectors": 1000}, "4N"),
                                         ({"vectors": 2.5}, "integer")])
def test_lyapunov_config_is_validated(bad, needle):
    with pytest.raises(ConfigError, match=needle):
        Config.from_dict({"model": {"n_mobile": 60}, "lyapunov": bad})


def test_k1_record_is_todays_lambda_bit_for_bit(small_settled):
    """vectors = 1 (the default) is the one-vector engine: the record's lambda equals a direct
    loop over granchaos.stepping.advance with the paper's perturbation, bit for bit."""
    sim = fresh(small_settled, k=1)
    direct = Simulation(SMALL, small_settled.state.copy(), small_settled.seed)
    tangent = direct.init_perturbation()
    rec = sim.run(steps=3000)
    ref = advance(direct.state, direct.model, 3000, direct.model.omega, tangent)
    u = sim.model.units
    assert np.array_equal(rec.lam, u.to_si(ref.lam, "rate"))
    assert np.array_equal(rec.V, u.to_si(ref.speed, "velocity"))
    assert rec.k == 0 and rec.local.shape == (3000, 0)


def test_k_vectors_record_spectrum_and_keep_vector_zero(small_settled):
    one = fresh(small_settled, k=1).run(steps=2000)
    sim = fresh(small_settled, k=3, qr_every=1)
    rec = sim.run(steps=2000)
    assert rec.local.shape == (2000, 3) and np.all(np.isfinite(rec.local))
    # vector 0 of the set is the paper's vector: lambda, PR, lambda_all as with one vector
    np.testing.assert_allclose(rec.lam, one.lam, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rec.pr, one.pr, rtol=1e-9)
    # lambda_1 (QR every step) is the full-norm growth of vector 0: lambda_all
    np.testing.assert_allclose(rec.local[:, 0], rec.lam_all, rtol=1e-9, atol=1e-9)
    # the running averages are the cumulative means of the local exponents
    np.testing.assert_allclose(rec.running[-1], rec.local.mean(axis=0), rtol=1e-12)
    # QR orders the exponents on average
    assert rec.running[-1, 0] >= rec.running[-1, 1] >= rec.running[-1, 2]
    # split runs continue the running average
    sim2 = fresh(small_settled, k=3)
    a, b = sim2.run(steps=1200), sim2.run(steps=800)
    np.testing.assert_allclose(b.running[-1], rec.running[-1], rtol=1e-12)
    assert np.array_equal(np.concatenate([a.local, b.local]), rec.local)


def test_qr_every_gives_nan_between_qrs(small_settled):
    rec = fresh(small_settled, k=2, qr_every=5).run(steps=100)
    finite = np.isfinite(rec.local[:, 0])
    assert np.array_equal(np.nonzero(finite)[0], np.arange(4, 100, 5))


def test_declared_observables_cover_recording_and_files():
    names = [ob.name for ob in RUN_OBSERVABLES]
    assert names[:5] == ["V", "lambda", "rattlers", "contacts", "max_overlap"]
    assert {"PR", "lambda_all", "lambda_si"} <= set(BY_NAME)
    spec = [ob.name for ob in observables_for(3)][len(RUN_OBSERVABLES):]
    assert spec == ["lambda_1", "lambda_2", "lambda_3", "lambda_1_running", "lambda_2_running",
                    "lambda_3_running"]
    assert spectrum_width(spec) == 3 and spectrum_width(names) == 0


# ------------------------------------------------------------------------------------- CLI

def test_cli_vectors_and_qr_every(tmp_path):
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST_TOML)
    out1 = tmp_path / "k1.h5"
    proc = granchaos_cmd("run", "--config", cfg, "--seed", 3, "--duration", 0.02,
                         "--snapshot-every", 0.01, "--out", out1, "--quiet")
    assert proc.returncode == 0, proc.stderr
    cfg1 = tmp_path / "fast-k1.toml"
    cfg1.write_text(FAST_TOML + "\n[lyapunov]\nvectors = 1\nqr_every = 1\n")
    out1b = tmp_path / "k1b.h5"
    proc = granchaos_cmd("run", "--config", cfg1, "--seed", 3, "--duration", 0.02, "--out", out1b,
                         "--quiet")
    assert proc.returncode == 0, proc.stderr
    a, b = read_record(out1), read_record(out1b)
    assert np.array_equal(a["lambda"], b["lambda"]) and np.array_equal(a["V"], b["V"])
    assert {"PR", "lambda_all", "lambda_si"} <= set(a) and "lambda_1" not in a
    out4 = tmp_path / "k4.h5"
    proc = granchaos_cmd("run", "--config", cfg, "--seed", 3, "--duration", 0.02, "--vectors", 4,
                         "--qr-every", 2, "--out", out4, "--quiet")
    assert proc.returncode == 0, proc.stderr
    c = read_record(out4)
    for q in range(1, 5):
        assert np.isfinite(c[f"lambda_{q}"][1::2]).all() and np.isnan(c[f"lambda_{q}"][::2]).all()
        assert np.isfinite(c[f"lambda_{q}_running"][1:]).all()
    with h5py.File(out4) as f:
        assert f["record"]["lambda_1"].attrs["units"] == "1/s"
        assert Config.from_json(f.attrs["config"]).lyapunov.vectors == 4
    snaps = read_snapshots(out1)
    assert all(s["weights"].sum() == pytest.approx(1.0, rel=1e-12) for s in snaps)
    assert all(-1 <= s["spearman_speed"] <= 1 for s in snaps)
    bad = granchaos_cmd("run", "--config", cfg, "--vectors", 100000, "--duration", 0.01,
                        "--out", tmp_path / "bad.h5")
    assert_one_line_error(bad, "lyapunov.vectors")


# ------------------------------------------------------------------------------- pictures

@pytest.fixture(scope="module")
def snapshot_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("movie")
    cfg = d / "fast.toml"
    cfg.write_text(FAST_TOML)
    out = d / "run.h5"
    proc = granchaos_cmd("run", "--config", cfg, "--seed", 3, "--duration", 0.05,
                         "--snapshot-every", 0.01, "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


def test_snapshot_colours_side_by_side(snapshot_run, tmp_path):
    png = tmp_path / "both.png"
    proc = granchaos_cmd("snapshot", snapshot_run, "--color", "speed,lyapunov", "--out", png)
    assert proc.returncode == 0, proc.stderr
    from matplotlib.image import imread
    both = imread(png)
    one = tmp_path / "one.png"
    assert granchaos_cmd("snapshot", snapshot_run, "--out", one).returncode == 0
    assert both.shape[1] > 1.5 * imread(one).shape[1]  # two panels
    bad = granchaos_cmd("snapshot", snapshot_run, "--color", "speed,colour", "--out", png)
    assert_one_line_error(bad, "--color")


def _probe(path):
    """(frames, width, height, duration [s]) of a movie: ffprobe when installed, else the ffmpeg
    of imageio-ffmpeg (count_frames_and_secs decodes every frame)."""
    import shutil
    import subprocess
    if shutil.which("ffprobe"):
        out = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
                              "-show_entries", "stream=nb_read_frames,width,height:format=duration",
                              "-of", "json", str(path)], capture_output=True, text=True, check=True)
        import json
        info = json.loads(out.stdout)
        s = info["streams"][0]
        return int(s["nb_read_frames"]), int(s["width"]), int(s["height"]), float(info["format"]["duration"])
    import imageio_ffmpeg
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(path))
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    reader.close()
    return frames, meta["size"][0], meta["size"][1], secs


def test_movie_frames_size_duration_and_pixels(snapshot_run, tmp_path):
    from granchaos.formats.run_file import read_snapshots
    from granchaos.movie import color_ranges, render_frame
    import imageio_ffmpeg

    snaps = read_snapshots(snapshot_run)
    n = len(snaps)
    assert n == 6  # the start of the rotation and every 0.01 s of 0.05 s
    mp4 = tmp_path / "avalanche.mp4"
    proc = granchaos_cmd("movie", snapshot_run, "--out", mp4, "--color", "speed,lyapunov",
                         "--fps", 5, "--dpi", 60)
    assert proc.returncode == 0, proc.stderr
    ranges = color_ranges(snaps)
    frame2 = render_frame(snaps[2], ("speed", "lyapunov"), ranges, dpi=60)
    frames, w, h, secs = _probe(mp4)
    assert (frames, w, h) == (n, frame2.shape[1], frame2.shape[0])
    assert secs == pytest.approx(n / 5, abs=0.05)  # frames / fps, to the container's rounding
    # lossless: a decoded frame equals the rendered snapshot figure exactly (h264 yuv420p would
    # differ by chroma subsampling and quantisation; libx264rgb at qp 0 loses nothing)
    mkv = tmp_path / "lossless.mkv"
    proc = granchaos_cmd("movie", snapshot_run, "--out", mkv, "--color", "speed,lyapunov",
                         "--fps", 5, "--dpi", 60, "--codec", "lossless")
    assert proc.returncode == 0, proc.stderr
    reader = imageio_ffmpeg.read_frames(str(mkv), pix_fmt="rgb24")
    meta = next(reader)
    decoded = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3)
               for f in reader]
    assert len(decoded) == n
    assert np.array_equal(decoded[2], frame2)
    # ... and the same figure saved as PNG (lossless) by matplotlib has the same pixels
    from granchaos.plots import plot_snapshot_panels, snapshot_title
    from matplotlib.image import imread
    fig = plot_snapshot_panels(snaps[2], ("speed", "lyapunov"), title=snapshot_title(snaps[2]),
                               **ranges)
    png = tmp_path / "frame2.png"
    fig.savefig(png, dpi=60)
    pix = (imread(png)[..., :3] * 255).round().astype(np.uint8)[: frame2.shape[0], : frame2.shape[1]]
    assert np.array_equal(pix, frame2)
    # h264: close to the rendered frame (mean absolute error of a few levels of 255)
    reader = imageio_ffmpeg.read_frames(str(mp4), pix_fmt="rgb24")
    meta = next(reader)
    lossy = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader]
    assert np.mean(np.abs(lossy[2].astype(int) - frame2)) < 3.0
    bad = granchaos_cmd("movie", snapshot_run, "--out", tmp_path / "x.mp4", "--color", "spin")
    assert_one_line_error(bad, "--color")


# ----------------------------------------------------------------- tangent vs. real dynamics

def _mobile_difference(a, b, n):
    """(r, v) of state b minus state a over the mobile disks, and its norm (reduced metric)."""
    dr = b.pos[:n] - a.pos[:n]
    dv = b.vel[:n] - a.vel[:n]
    return dr, dv, math.sqrt(float(np.sum(dr * dr) + np.sum(dv * dv)))


@pytest.mark.slow
def test_lambda1_agrees_with_two_trajectory_estimate(flowing):
    """Steady rotation (the flowing Table 1 drum, T = 30 s): the time average of lambda_1 over
    2 s (one vector, QR = renormalisation every step, all mobile disks) agrees within its
    statistical error with the classic two-trajectory estimate from the real dynamics: a copy
    of the state displaced by eps = 1e-9 along the same initial vector, both advanced by the
    engine (no tangent), the separation (r, v, and the stored forces with it) renormalised to
    eps every 50 steps (2 ms), lambda = sum ln(d_k/eps) / T."""
    sim = flowing
    cfg = sim.config
    n, m = sim.state.n_mobile, sim.model
    omega = m.omega
    sim.seed = np.random.SeedSequence(11)
    tangent = sim.init_perturbation()
    ref = sim.state.copy()
    pert = sim.state.copy()
    eps, every, intervals = 1e-9, 50, 1000
    pert.pos[:n] += eps * tangent.dpos[:n]
    pert.vel[:n] += eps * tangent.dvel[:n]
    # the tangent run (lambda_1 = lambda_all)
    rec = advance(sim.state, m, every * intervals, omega, tangent,
                  overlap_limit=cfg.model.overlap_limit)
    lam1 = rec.lam_all.reshape(intervals, every).mean(axis=1)  # per-interval means [reduced]
    logs = np.empty(intervals)
    for k in range(intervals):
        advance(ref, m, every, omega, overlap_limit=cfg.model.overlap_limit)
        advance(pert, m, every, omega, overlap_limit=cfg.model.overlap_limit)
        dr, dv, d = _mobile_difference(ref, pert, n)
        logs[k] = math.log(d / eps)
        s = eps / d
        df = pert.force - ref.force
        pert.pos[:n] = ref.pos[:n] + s * dr
        pert.vel[:n] = ref.vel[:n] + s * dv
        pert.force[:] = ref.force + s * df
        # same pair list: both copies rebuild on the same steps (sums in the same order)
        pert.pairs, pert.npairs = ref.pairs.copy(), ref.npairs
        pert.pos_at_build = ref.pos_at_build.copy()
    dt = m.dt
    two = logs / (every * dt)  # per-interval growth rates [reduced]
    rate = m.units.to_si(1.0, "rate")
    lam_tangent = float(lam1.mean()) * rate
    lam_two = float(two.mean()) * rate
    blocks = (two.reshape(20, -1).mean(axis=1)) * rate
    err = float(blocks.std(ddof=1) / math.sqrt(blocks.size))
    print(f"lambda_1 = {lam_tangent:.5f} 1/s, two-trajectory {lam_two:.5f} 1/s, error {err:.3f}")
    assert abs(lam_tangent - lam_two) <= err, (lam_tangent, lam_two, err)
    # The same vector on the same trajectory: closer still.  Not to rounding: the map is only
    # piecewise smooth (contacts open and close, the Coulomb branch switches), and a finite
    # eps = 1e-9 displacement crosses those switches where the linearisation does not; measured
    # 1.7e-3 relative (2 s: 6.155 vs 6.144 1/s, error 1.55 1/s) -- 1 % leaves room for rounding.
    assert abs(lam_tangent - lam_two) <= 1e-2 * abs(lam_tangent), (lam_tangent, lam_two, err)
    assert lam_tangent > 0 and err > 0  # a chaotic flow; err ~ 1.4 1/s over 2 s (local rates swing)
