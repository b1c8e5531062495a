"""Helpers the ``granchaos`` sub-commands share: output checks, the analysis options and their
conversion, the printed summary, the protocol kinds, Ctrl-C during a streamed run.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..argtypes import nonneg_float, nonneg_int
from ..errors import GranchaosError


def _check_out(path: str, force: bool, option: str = "--out", create: bool = True) -> Path:
    """The output file `path` of `option`, checked before any work: not empty, not a directory,
    not an existing file unless `force`, its folder a folder (created when missing, if
    `create`)."""
    out = _output_path(path, option)
    if out.is_dir():
        raise GranchaosError(f"{option} {out} is a directory; give a file name")
    if out.exists() and not force:
        raise GranchaosError(f"{out} exists; pass --force to overwrite")
    if create:
        _make_parent(out, option)
    else:
        _blocking_file(out, option)
    return out


def _check_out_dir(path: str, command: str, option: str = "--out") -> Path:
    """The output directory `path` of `option` of `command` (analyses, studies, reports),
    checked before any work: not empty, not an existing file, not below a file.  It is not
    created here."""
    out = _output_path(path, option)
    if out.exists() and not out.is_dir():
        raise GranchaosError(f"{option} {out} is a file; {command} writes a directory")
    _blocking_file(out, option)
    return out


def _check_slurm_log_dir(args, command: str) -> None:
    """--slurm-log-dir DIR, checked like an output directory before any job is submitted."""
    if getattr(args, "slurm", False) and getattr(args, "slurm_log_dir", None) is not None:
        _check_out_dir(args.slurm_log_dir, command, "--slurm-log-dir")


def _check_markdown(markdown, out_dir: Path) -> Path:
    """The markdown file of a study or report (--markdown FILE, default OUT.md beside the
    directory OUT), checked like an output file that may be overwritten."""
    if markdown is None:
        return _check_out(str(out_dir.parent / (out_dir.name + ".md")), True, "--out", False)
    return _check_out(markdown, True, "--markdown", False)


def _check_distinct(**paths) -> None:
    """One line when two output options name the same file (the second would overwrite the
    first after the work): paths is {option: path or None}."""
    seen = {}
    for option, path in paths.items():
        if not path:
            continue
        key = Path(path).resolve()
        if key in seen:
            raise GranchaosError(f"{seen[key]} and {option} name the same file {path}")
        seen[key] = option


def _output_path(path: str, option: str) -> Path:
    if not str(path).strip():
        raise GranchaosError(f"{option}: empty path")
    return Path(path)


def _blocking_file(out: Path, option: str) -> None:
    """GranchaosError when a folder above `out` is an existing file (nothing could be written)."""
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise GranchaosError(f"{option} {out}: {parent} is a file, not a directory")
            return


def _make_parent(out: Path, option: str) -> None:
    _blocking_file(out, option)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise GranchaosError(f"{option} {out}: cannot create its directory: "
                             f"{exc.strerror or exc}") from None


def _check_image_out(path: str, option: str = "--out") -> Path:
    """An image to write with matplotlib (snapshot): a suffix matplotlib writes (none: PNG,
    which matplotlib appends), not a directory, its folder a folder (created)."""
    from matplotlib.figure import Figure

    out = _output_path(path, option)
    formats = Figure().canvas.get_supported_filetypes()
    ext = out.suffix[1:].lower()
    if ext and ext not in formats:
        raise GranchaosError(f"{option} {path}: '.{ext}' is not an image format "
                             f"({', '.join(sorted(formats))})")
    if not ext:
        out = out.with_name(out.name + ".png")  # what savefig writes for a name without suffix
    if out.is_dir():
        raise GranchaosError(f"{option} {out} is a directory; give a file name")
    _make_parent(out, option)
    return out


MOVIE_FORMATS = ("mp4", "m4v", "mov", "mkv")
"""Containers ffmpeg writes an H.264 stream into (the codecs of `granchaos movie`)."""

MAX_MOVIE_PIXELS = 16384
"""libx264's largest frame width or height."""


def _check_movie_out(path: str, force: bool, panels: int, dpi: int, option: str = "--out") -> Path:
    """A movie to write with ffmpeg: a container of MOVIE_FORMATS, frames that libx264 can
    encode, then the checks of :func:`_check_out`."""
    import inspect

    from ..plots import plot_snapshot_panels  # a frame is its figure, at its default size

    out = _output_path(path, option)
    ext = out.suffix[1:].lower()
    if ext not in MOVIE_FORMATS:
        raise GranchaosError(f"{option} {path}: a movie needs the suffix "
                             f"{', '.join('.' + f for f in MOVIE_FORMATS)} (got "
                             f"{'.' + ext if ext else 'none'})")
    sizes = inspect.signature(plot_snapshot_panels).parameters
    width_in = sizes["width_in"].default * panels
    height_in = sizes["height_in"].default
    if max(width_in, height_in) * dpi > MAX_MOVIE_PIXELS:
        raise GranchaosError(f"--dpi {dpi}: {panels} panel(s) would be "
                             f"{round(width_in * dpi)}x{round(height_in * dpi)} pixels, more than "
                             f"the {MAX_MOVIE_PIXELS} H.264 encodes (at most --dpi "
                             f"{int(MAX_MOVIE_PIXELS // max(width_in, height_in))})")
    return _check_out(path, force, option)


class _StopOnSigint:
    """A run writer that turns the first SIGINT into a KeyboardInterrupt at the next chunk
    boundary (after the other writers), never in the middle of writing a frame; a second
    SIGINT interrupts at once."""

    def __init__(self):
        from ..stepping import CHUNK_STEPS

        self.period_steps = CHUNK_STEPS
        self.requested = False

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def write(self, sim) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def __enter__(self):
        import signal

        self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> bool:
        import signal

        signal.signal(signal.SIGINT, self._previous)
        return False


def _study_params(args, **extra):
    """StudyParams from the analysis options of a study command, plus `extra` fields."""
    from ..study import StudyParams

    o = _analysis_options(args)
    return StudyParams(**o, **extra)


def ensemble_kinds() -> tuple[str, ...]:
    """The protocols ``granchaos ensemble`` and ``run --kind`` offer: the registered ones
    (:func:`granchaos.protocols.protocol_names`), read when the parser is built."""
    from ..protocols import protocol_names

    return protocol_names()


def _check_bootstrap(n: int) -> int:
    """--bootstrap N of any command: 2..MAX_BOOTSTRAP replicates (a 20-digit count would run for
    days or overflow the replicate arrays)."""
    from ..analysis import MAX_BOOTSTRAP

    if not 2 <= n <= MAX_BOOTSTRAP:
        raise GranchaosError(f"--bootstrap {n} must lie between 2 and {MAX_BOOTSTRAP:.0e} "
                             "replicates")
    return n


def _analysis_options(args) -> dict:
    _check_bootstrap(args.bootstrap)
    return {"window_s": args.window, "narrow_window_s": args.narrow_window,
            "keep_fraction": args.keep_fraction, "onset_fit": tuple(args.onset_fit),
            "decay_fit": tuple(args.decay_fit), "onset_V_fit": tuple(args.onset_V_fit),
            "n_boot": args.bootstrap, "seed": args.bootstrap_seed,
            "fit_bin_s": args.fit_bin or None, **_window_options(args)}


def _window_options(args) -> dict:
    """{"windows": {option: (t0, t1)}} from the --fit-window OPTION T0 T1 options ({} if none)."""
    pairs = getattr(args, "fit_window", None) or []
    windows = {}
    known = _declared_windows() if pairs else ()
    for option, t0, t1 in pairs:
        if option not in known:  # else silently unused: the analysis reads only declared ones
            raise GranchaosError(f"--fit-window {option}: no registered protocol's record "
                                 f"declares that window (declared: {', '.join(known)})")
        try:
            windows[option] = (float(t0), float(t1))
        except ValueError:
            raise GranchaosError(f"--fit-window {option} {t0} {t1}: T0 and T1 must be numbers (s)") from None
    return {"windows": windows} if windows else {}


def _declared_windows() -> tuple[str, ...]:
    """The analysis options of every fit window the registered protocols' records declare."""
    from ..protocols import get_protocol, protocol_names

    names = []
    for kind in protocol_names():
        names += [o for o in get_protocol(kind).window_defaults() if o not in names]
    return tuple(names)


def _print_summary(summary: dict, out_dir) -> None:
    """The comparison with the paper as a small table on stdout."""
    print(f"{'quantity':34s} {'granchaos':>20s} {'paper':>18s}")
    for row in summary.get("comparison", []):
        ours = "n/a" if row["ours"] is None else f"{row['ours']:.3f}"
        if row.get("ours_err") is not None:
            ours += f" +- {row['ours_err']:.3f}"
        paper = "" if row["paper"] is None else f"{row['paper']:.3f}"
        if row.get("paper_err"):
            paper += f" +- {row['paper_err']:.3f}"
        print(f"{row['quantity'] + ' [' + row['unit'] + ']':34s} {ours:>20s} {paper:>18s}")
    for name in summary.get("records", []):
        b = summary[name]
        if name not in {r.get("branch") for r in summary.get("comparison", [])} and b.get("present"):
            sc = b["sign_change"]
            text = "n/a" if sc["t_s"] is None else f"{sc['t_s']:.3f}"
            print(f"{name + ' sign change of lambda [s]':34s} {text:>20s}")
    print(f"figures and summary.json / summary.md in {out_dir}")


def _add_analysis_options(p: argparse.ArgumentParser) -> None:
    from ..analysis import AnalysisParams

    d = AnalysisParams()
    p.add_argument("--window", type=nonneg_float, default=d.window_s,
                   help=f"moving-average width (2q+1)dt of Eq. (2) in s (default {d.window_s:g})")
    p.add_argument("--narrow-window", type=nonneg_float, default=d.narrow_window_s,
                   help=f"the narrower window it is compared with, in s (default {d.narrow_window_s:g})")
    p.add_argument("--keep-fraction", type=float, default=d.keep_fraction,
                   help=f"low-pass: fraction of the frequencies kept (default {d.keep_fraction:g} = "
                        f"{100 * d.keep_fraction:g} %%)")
    for option, what in (("onset_fit", "window of the linear fit of lambda at onset"),
                         ("decay_fit", "window of the linear fit of lambda at decay"),
                         ("onset_V_fit", "window of the parabola fit of V at onset")):
        t0, t1 = getattr(d, option)
        p.add_argument("--" + option.replace("_", "-"), type=float, nargs=2, default=(t0, t1),
                       metavar=("T0", "T1"), help=f"{what}, s (default {t0:g} {t1:g})")
    p.add_argument("--fit-window", nargs=3, action="append", default=None,
                   metavar=("OPTION", "T0", "T1"),
                   help="the window named OPTION that a protocol's record declares, s (repeatable; "
                        "e.g. a registered protocol's own fit window)")
    p.add_argument("--fit-bin", type=nonneg_float, default=d.fit_bin_s, metavar="SECONDS",
                   help="time resolution of the fits in s: the run-averaged series is averaged over "
                        "bins of this width before lambda and V are fitted, so per-step and binned "
                        f"files agree (default {d.fit_bin_s:g}; 0 = fit the file's own samples)")
    p.add_argument("--bootstrap", type=int, default=d.n_boot,
                   help=f"bootstrap replicates (default {d.n_boot})")
    p.add_argument("--bootstrap-seed", type=nonneg_int, default=d.seed,
                   help=f"bootstrap seed (default {d.seed})")
