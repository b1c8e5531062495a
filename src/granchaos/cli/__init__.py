"""The ``granchaos`` command: thin sub-commands over the Python API.

    granchaos run --config FILE --seed S --duration SECONDS --out FILE.h5
    granchaos run --ensemble-seed S --index I [--kind pair] --out FILE.h5
    granchaos settle --seed S --out STATE.h5 [--lammps-data PILE.data]
    granchaos run --from-lammps-data PILE.data --trajectory TRAJ.h5md --every SECONDS --out FILE.h5
    granchaos run --from-gsd TRAJ.gsd[:FRAME] --duration SECONDS --out FILE.h5
    granchaos export TRAJ.gsd|TRAJ.h5md --format gsd|h5md|lammps-dump|xyz --out FILE
    granchaos snapshot FILE.h5 --out PNG [--color speed,lyapunov]
    granchaos movie FILE.h5 --out avalanche.mp4 [--color speed,lyapunov]
    granchaos ensemble onset|decay|pair --runs M --seed S --out FILE.h5 [--slurm ...]
    granchaos analyze FILE.h5 --out DIR
    granchaos sweep run|resume|status|report SPEC.toml
    granchaos reproduce --runs M --out DIR

A user's mistake (bad config, missing file, impossible request) prints one line ``error: ...`` on
stderr and exits with status 2; no traceback.
"""
from __future__ import annotations

import argparse
import sys

from ..errors import GranchaosError
from .analysis_commands import (_add_analyze_parser, _add_finite_parser, _add_reproduce_parser,
                                _add_study_parsers)
from .ensemble_commands import add_ensemble_commands
from .events_commands import add_events_commands
from .run_commands import (_add_export_parser, _add_movie_parser, _add_run_parser,
                           _add_settle_parser, _add_snapshot_parser)
from .sweep_commands import add_sweep_commands


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the ``granchaos`` command and all its sub-commands."""
    from .. import __version__

    p = argparse.ArgumentParser(prog="granchaos", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"granchaos {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    _add_run_parser(sub)
    _add_settle_parser(sub)
    _add_snapshot_parser(sub)
    _add_movie_parser(sub)
    _add_export_parser(sub)
    add_ensemble_commands(sub)
    add_sweep_commands(sub)
    add_events_commands(sub)
    _add_analyze_parser(sub)
    _add_study_parsers(sub)
    _add_finite_parser(sub)
    _add_reproduce_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``granchaos``: parse argv (default sys.argv[1:]), run the sub-command; returns its exit status (2 with a one-line ``error: ...`` for a user's mistake)."""
    import shlex

    try:
        parser = build_parser()  # its protocol choices import $GRANCHAOS_PROTOCOLS
    except GranchaosError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.command_line = shlex.join(["granchaos", *argv])  # provenance of the files written
    try:
        return args.func(args)
    except GranchaosError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)  # always one line
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (e.g. `| head`): not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
