"""The ``granchaos`` command: thin sub-commands over the Python API.

    granchaos run --config FILE --seed S --duration SECONDS --out FILE.h5
    granchaos snapshot FILE.h5 --out PNG

A user's mistake (bad config, missing file, impossible request) prints one line ``error: ...`` on
stderr and exits with status 2; no traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import GranchaosError


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def _check_out(path: str, force: bool) -> Path:
    out = Path(path)
    if out.exists() and not force:
        raise GranchaosError(f"{out} exists; pass --force to overwrite")
    if not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    return out


def _settled_simulation(args):
    """Fill and settle from --config/--seed, or reload --from-state."""
    from .config import load_config
    from .io import load_state
    from .simulation import Simulation

    if getattr(args, "from_state", None):
        if args.config:
            raise GranchaosError("--config and --from-state exclude each other "
                                 "(a saved state carries its config)")
        sim = load_state(args.from_state)
        _print_contact_time(sim)
        print(f"loaded settled state {args.from_state} (t = {sim.time:.3f} s)")
        return sim
    sim = Simulation.from_seed(load_config(args.config), args.seed)
    _print_contact_time(sim)
    settled = sim.settle(progress=not args.quiet)
    print(f"settled after {settled.time:.3f} s (V = {settled.V:.3g} m/s)")
    return sim


def _print_contact_time(sim) -> None:
    tau, ratio = sim.contact_time()
    print(f"contact time tau = {tau:.6g} s (two small disks), tau/dt = {ratio:.2f}")


def cmd_settle(args) -> int:
    from .io import save_state

    out = _check_out(args.out, args.force)
    sim = _settled_simulation(args)
    save_state(out, sim)
    print(f"wrote {out}")
    return 0


def cmd_run(args) -> int:
    from .io import write_run

    out = _check_out(args.out, args.force)
    sim = _settled_simulation(args)
    sim.init_perturbation()
    first = sim.snapshot()
    rec = sim.run(args.duration, rotating=True, progress=not args.quiet,
                  snapshot_every=args.snapshot_every or args.duration or None, desc="rotate")
    rec.snapshots.insert(0, first)
    write_run(out, sim.config, rec, seed=args.seed, state=sim.state)
    print(f"wrote {out}: {len(rec.t)} steps, V(end) = {rec.V[-1]:.4g} m/s, "
          f"mean lambda = {float(_nanmean(rec.lam)):.4g} 1/s")
    return 0


def _nanmean(a):
    import numpy as np

    return np.nanmean(a) if len(a) and np.any(np.isfinite(a)) else float("nan")


def cmd_snapshot(args) -> int:
    from .analysis import disk_speeds
    from .io import read_snapshots
    from .plots import plot_snapshot, save_figure

    snaps = read_snapshots(args.file)
    if not -len(snaps) <= args.index < len(snaps):
        raise GranchaosError(f"--index {args.index}: {args.file} has {len(snaps)} snapshots")
    snap = snaps[args.index]
    fig = plot_snapshot(None, snap["positions"], snap["diameters"],
                        disk_speeds(snap["velocities"]), snap["is_wall"].astype(bool),
                        title=f"t = {snap['time']:.2f} s, drum angle {snap['angle_deg']:.2f} deg")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=args.dpi)
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="granchaos", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"granchaos {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="fill, settle and rotate one drum; record V(t) and lambda(t)")
    r.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    r.add_argument("--seed", type=_seed, default=0, help="run seed (SeedSequence entropy)")
    r.add_argument("--duration", type=_positive_float, default=2.0,
                   help="seconds of rotation to record after settling (default 2)")
    r.add_argument("--snapshot-every", type=_positive_float, default=None,
                   help="seconds between snapshots (default: only at start and end)")
    r.add_argument("--from-state", help="start from a settled state written by `granchaos settle`")
    r.add_argument("--out", required=True, help="output HDF5 file")
    r.add_argument("--force", action="store_true", help="overwrite an existing output")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(func=cmd_run)

    st = sub.add_parser("settle", help="fill and settle one drum; save the settled state")
    st.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    st.add_argument("--seed", type=_seed, default=0, help="run seed (SeedSequence entropy)")
    st.add_argument("--out", required=True, help="state file (HDF5) to write")
    st.add_argument("--force", action="store_true", help="overwrite an existing output")
    st.add_argument("--quiet", action="store_true", help="no progress bars")
    st.set_defaults(func=cmd_settle)

    s = sub.add_parser("snapshot", help="draw a snapshot of a run file, disks coloured by speed")
    s.add_argument("file", help="run file written by `granchaos run`")
    s.add_argument("--out", required=True, help="PNG (or PDF) to write")
    s.add_argument("--index", type=int, default=-1, help="which snapshot (default: the last)")
    s.add_argument("--dpi", type=int, default=150)
    s.set_defaults(func=cmd_snapshot)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except GranchaosError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
