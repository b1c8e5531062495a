"""argparse value types shared by every sub-command: one-line messages for bad numbers."""
from __future__ import annotations

import argparse


def _number(text: str, kind: type, what: str):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None


def nonneg_int(text: str) -> int:
    """An integer >= 0 (seeds, indices)."""
    value = _number(text, int, "an integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def pos_int(text: str) -> int:
    """An integer >= 1 (counts)."""
    value = _number(text, int, "an integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


MAX_RUNS = 10_000_000
"""Most runs one command may ask for (the paper's ensemble is 70,000): a larger count is a typo,
and its per-run bookkeeping would not fit in memory."""

MAX_RUN_INDEX = 10**12


def run_count(text: str) -> int:
    """A number of runs: an integer 1..MAX_RUNS."""
    value = pos_int(text)
    if value > MAX_RUNS:
        raise argparse.ArgumentTypeError(f"{text!r} runs is more than the {MAX_RUNS:,} one "
                                         "command can ask for")
    return value


def run_index(text: str) -> int:
    """A run index: an integer 0..MAX_RUN_INDEX."""
    value = nonneg_int(text)
    if value > MAX_RUN_INDEX:
        raise argparse.ArgumentTypeError(f"{text!r} is beyond the largest run index "
                                         f"{MAX_RUN_INDEX:,}")
    return value


def nonneg_float(text: str) -> float:
    """A number >= 0 (durations that may be zero)."""
    value = _number(text, float, "a number")
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def pos_float(text: str) -> float:
    """A number > 0."""
    value = _number(text, float, "a number")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


MIN_DPI, MAX_DPI = 10, 2400
"""Resolutions a figure may be drawn at: matplotlib's font code rejects a few dots per inch
(--dpi 1: FT_Set_Char_Size fails), and beyond 2400 a figure is gigapixels."""


def dpi(text: str) -> int:
    """A figure resolution in dots per inch: an integer MIN_DPI..MAX_DPI."""
    value = _number(text, int, "an integer")
    if not MIN_DPI <= value <= MAX_DPI:
        raise argparse.ArgumentTypeError(f"{text!r} must lie between {MIN_DPI} and {MAX_DPI} "
                                         "dots per inch")
    return value


MIN_FPS, MAX_FPS = 0.01, 1000.0
"""Frame rates of a movie: ffmpeg refuses rates it cannot write as a rational (1e-300, inf)."""


def fps(text: str) -> float:
    """A movie frame rate in frames per second: a number MIN_FPS..MAX_FPS."""
    value = _number(text, float, "a number")
    if not MIN_FPS <= value <= MAX_FPS:
        raise argparse.ArgumentTypeError(f"{text!r} must lie between {MIN_FPS:g} and "
                                         f"{MAX_FPS:g} frames per second")
    return value


MAX_WORKERS = 1024
"""Most worker processes of a local Dask cluster one command may start (each is a Python process
with numba; more than this on one machine is a typo, and would exhaust it)."""


def worker_count(text: str) -> int:
    """Worker processes of a local cluster: an integer 1..MAX_WORKERS."""
    value = pos_int(text)
    if value > MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"{text!r} worker processes is more than the "
                                         f"{MAX_WORKERS} one machine can start")
    return value


MAX_BIN_S = 1e6
"""Widest bin of stored statistics [s] (11.6 days: wider than any record); beyond it the count of
time steps per bin overflows (--bin 1e308: an OverflowError in steps_per_bin)."""


def bin_width(text: str) -> float:
    """A bin width in s: a number > 0 and <= MAX_BIN_S (whether it is a whole number of
    model.dt is checked against the config)."""
    value = pos_float(text)
    if not value <= MAX_BIN_S:
        raise argparse.ArgumentTypeError(f"{text!r} s is wider than the {MAX_BIN_S:g} s a bin "
                                         "may be")
    return value
