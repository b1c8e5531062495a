"""`granchaos movie`: a run's snapshots as a movie, each frame stamped with time and drum angle.

Frames are drawn by :func:`granchaos.plots.plot_snapshot_panels` (the figure `granchaos
snapshot --color ...` draws), on colour scales fixed over the whole movie (speed from 0 to the
largest speed of any snapshot; w_i on a log scale over the range of all snapshots), rendered with
matplotlib's Agg canvas to RGB pixels and piped to ffmpeg as raw frames.  The ffmpeg binary is the
one on PATH, else the one the ``imageio-ffmpeg`` wheel ships (a project dependency).

Codecs: ``h264`` (default; libx264, yuv420p, CRF 18: what players expect) or ``lossless``
(libx264rgb at qp 0: decoded frames equal the rendered pixels exactly, used by the tests).
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from .errors import GranchaosError

CODECS = {
    "h264": ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18"],
    "lossless": ["-c:v", "libx264rgb", "-qp", "0", "-pix_fmt", "rgb24"],
}


def ffmpeg_exe() -> str:
    """Path of an ffmpeg binary: PATH first, then imageio-ffmpeg's; GranchaosError if none."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        raise GranchaosError("granchaos movie needs ffmpeg: install Debian's ffmpeg or the "
                             "imageio-ffmpeg wheel (pip install imageio-ffmpeg)") from None
    return imageio_ffmpeg.get_ffmpeg_exe()


def color_ranges(snaps: list[dict]) -> dict:
    """Colour scales fixed over a movie: speed (0, max |v| of mobile disks) [m/s] and weights
    (max(min w, 1e-6 max w), max w) [1] over all snapshots that carry them."""
    from .analysis import disk_speeds

    vmax = max(float(disk_speeds(s["velocities"])[~s["is_wall"].astype(bool)].max()) for s in snaps)
    out = {"speed_range": (0.0, vmax if vmax > 0 else 1.0), "weight_range": None}
    ws = [np.asarray(s["weights"]) for s in snaps if "weights" in s]
    if ws:
        top = max(float(np.nanmax(w)) for w in ws)
        low = min(float(w[w > 0].min()) for w in ws if np.any(w > 0))
        low = max(low, 1e-6 * top)
        out["weight_range"] = (low, top if top > low else 10 * low)
    return out


def render_frame(snap: dict, colors, ranges: dict, dpi: int = 100) -> np.ndarray:
    """One movie frame (H, W, 3) uint8: the snapshot's panels with its time and drum angle, on
    the movie's colour `ranges`; H and W cropped to even numbers (what yuv420p needs)."""
    from .plots import plot_snapshot_panels, snapshot_title

    fig = plot_snapshot_panels(snap, colors, title=snapshot_title(snap),
                               speed_range=ranges["speed_range"],
                               weight_range=ranges["weight_range"])
    fig.set_dpi(dpi)
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    h, w = rgb.shape[:2]
    return np.ascontiguousarray(rgb[: h - h % 2, : w - w % 2])


def write_movie(run_file, out, colors=("speed",), fps: float = 10.0, dpi: int = 100,
                codec: str = "h264") -> dict:
    """Render every snapshot of `run_file` (``granchaos run --snapshot-every``) into the movie
    `out`; returns {"frames", "width", "height", "fps", "duration" [s]}."""
    from .formats.run_file import read_snapshots
    from .plots import COLOR_KEYS

    colors = tuple(colors)
    for key in colors:
        if key not in COLOR_KEYS:
            raise GranchaosError(f"--color {key}: expected a comma-separated list of "
                                 f"{', '.join(COLOR_KEYS)}")
    if codec not in CODECS:
        raise GranchaosError(f"--codec {codec}: expected one of {', '.join(CODECS)}")
    if not fps > 0:
        raise GranchaosError(f"--fps {fps} must be positive")
    snaps = read_snapshots(run_file)
    if "lyapunov" in colors and not all("weights" in s for s in snaps):
        raise GranchaosError(f"--color lyapunov: the snapshots of {run_file} carry no Lyapunov "
                             "weights (a run without perturbation, or a file written before "
                             "per-disk weights were stored)")
    ranges = color_ranges(snaps)
    first = render_frame(snaps[0], colors, ranges, dpi)
    h, w = first.shape[:2]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-", *CODECS[codec], "-r", f"{fps:g}",
           str(out)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for k, snap in enumerate(snaps):
            frame = first if k == 0 else render_frame(snap, colors, ranges, dpi)
            if frame.shape != first.shape:
                raise GranchaosError(f"snapshot {k} renders at {frame.shape[1]}x{frame.shape[0]}, "
                                     f"not {w}x{h}")
            try:
                proc.stdin.write(frame.tobytes())
            except BrokenPipeError:  # ffmpeg gave up (e.g. no format for --out): its error below
                break
        try:
            proc.stdin.close()
        except BrokenPipeError:
            pass
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            out.unlink(missing_ok=True)  # what ffmpeg began is no movie
            raise GranchaosError(f"ffmpeg failed writing {out}: {err.strip().splitlines()[-1:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"frames": len(snaps), "width": w, "height": h, "fps": fps,
            "duration": len(snaps) / fps}
