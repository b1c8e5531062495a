"""``granchaos run | settle | export | snapshot | movie``: one drum, its files and pictures.
"""
from __future__ import annotations

import sys
from pathlib import Path

from ..argtypes import (MAX_DPI, MAX_FPS, MIN_DPI, MIN_FPS, bin_width, dpi, fps, nonneg_float,
                        nonneg_int, pos_float, pos_int, run_index)
from ..errors import GranchaosError
from .common import (_StopOnSigint, _check_distinct, _check_image_out, _check_movie_out,
                     _check_out, ensemble_kinds)


def _settled_simulation(args):
    """Fill and settle from --config/--seed, or reload --from-state."""
    from ..config import load_config
    from ..formats.run_file import load_state
    from ..simulation import Simulation

    if getattr(args, "from_gsd", None):
        return _simulation_from_gsd(args)
    if getattr(args, "from_lammps_data", None):
        from ..config import load_config
        from ..formats.lammps import simulation_from_lammps_data

        if args.from_state:
            raise GranchaosError("--from-state and --from-lammps-data exclude each other")
        sim = simulation_from_lammps_data(args.from_lammps_data,
                                          load_config(args.config) if args.config else None,
                                          seed=args.seed)
        _print_contact_time(sim)
        print(f"loaded LAMMPS data file {args.from_lammps_data} (t = {sim.time:.3f} s)")
        from ..formats.lammps import zero_history_note

        note = zero_history_note(args.from_lammps_data, sim)
        if note:
            print(note)
        return sim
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


def _simulation_from_gsd(args):
    """The Simulation at frame FRAME of --from-gsd FILE[:FRAME] (bitwise, tangent included)."""
    from ..formats.gsd import parse_frame_spec, simulation_from_gsd

    for other in ("from_state", "from_lammps_data", "config"):
        if getattr(args, other, None):
            flag = "--" + other.replace("_", "-")
            raise GranchaosError(f"--from-gsd and {flag} exclude each other (a granchaos GSD "
                                 "file carries its config)")
    path, frame = parse_frame_spec(args.from_gsd)
    sim = simulation_from_gsd(path, frame)
    _print_contact_time(sim)
    print(f"loaded frame {frame} of {path} (t = {sim.time:.6g} s, step {sim.state.step})")
    return sim


def _inputs_of(args) -> dict:
    """{option: path} of the files a run or settle reads (--config, --from-*): an output naming
    one of them would replace it (or be read half-written)."""
    from ..formats.gsd import parse_frame_spec

    gsd = getattr(args, "from_gsd", None)
    return {"--config": args.config, "--from-state": getattr(args, "from_state", None),
            "--from-lammps-data": getattr(args, "from_lammps_data", None),
            "--from-gsd": parse_frame_spec(gsd)[0] if gsd else None}


def _print_contact_time(sim) -> None:
    tau, ratio = sim.contact_time()
    print(f"contact time tau = {tau:.6g} s (two small disks), tau/dt = {ratio:.2f}")


def cmd_settle(args) -> int:
    """``granchaos settle``: fill and settle one drum, write its state and/or a LAMMPS data file; 0 on success."""
    from ..formats.lammps import write_lammps_data
    from ..formats.run_file import save_state

    if not (args.out or args.lammps_data):
        raise GranchaosError("give --out STATE.h5 and/or --lammps-data FILE")
    _check_distinct(**_inputs_of(args), **{"--out": args.out, "--lammps-data": args.lammps_data})
    outs = [_check_out(p, args.force, option) if p else None
            for p, option in ((args.out, "--out"), (args.lammps_data, "--lammps-data"))]
    sim = _settled_simulation(args)
    for out, write in zip(outs, (save_state, write_lammps_data)):
        if out:
            write(out, sim)
            print(f"wrote {out}")
    if outs[1]:
        from ..formats.lammps import lost_history_note

        note = lost_history_note(outs[1], sim)
        if note:
            print(note)
    return 0


def cmd_run(args) -> int:
    """``granchaos run``: settle (or load) one drum and rotate it, streaming its record; 0, or 130 after Ctrl-C."""
    from ..config import load_config
    from ..ensemble_file import steps_per_bin
    from ..formats.run_stream import check_storable, stream_run

    _check_distinct(**_inputs_of(args), **{"--out": args.out, "--trajectory": args.trajectory})
    out = _check_out(args.out, args.force)
    if args.ensemble_seed is not None or args.index is not None:
        return _run_ensemble_member(args, out)
    if args.every is not None and not args.trajectory:
        raise GranchaosError("--every needs --trajectory FILE")
    traj_out = _check_out(args.trajectory, args.force, "--trajectory") if args.trajectory else None
    # Everything that can refuse the request is checked before the pile is filled and settled.
    if args.from_state:
        from ..formats.run_file import load_state

        config = load_state(args.from_state).config
    elif args.from_gsd:
        from ..formats.gsd import parse_frame_spec, simulation_from_gsd

        config = simulation_from_gsd(*parse_frame_spec(args.from_gsd)).config
    else:
        config = load_config(args.config)
    config = _with_lyapunov_options(config, args)
    bin_steps = None if args.bin is None else steps_per_bin(args.bin, config.model.dt)
    check_storable(out, args.duration, config.model.dt, bin_steps,
                   vectors=config.lyapunov.vectors)
    sim = _settled_simulation(args)
    sim.config = _with_lyapunov_options(sim.config, args)
    if not _continues_tangent(sim, args):
        sim.init_perturbation()
    res = _rotate(args, sim, out, traj_out, bin_steps)
    if res is None:
        return 130
    what = "steps" if bin_steps is None else f"bins of {bin_steps} steps"
    print(f"wrote {out}: {res['samples']} {what} ({res['steps']} steps), V(end) = {res['V_end']:.4g} m/s, "
          f"mean lambda = {res['lambda_mean']:.4g} 1/s")
    return 0


def _continues_tangent(sim, args) -> bool:
    """True when --from-gsd restored the tangent vector(s) of the run it continues (lambda(t)
    then continues bit for bit); refuses --vectors/--qr-every that contradict them."""
    if not getattr(args, "from_gsd", None) or sim.tangent is None:
        return False
    k = 1 if sim.tangents is None else sim.tangents.k
    if k != sim.config.lyapunov.vectors:
        raise GranchaosError(f"--vectors {sim.config.lyapunov.vectors}: the GSD frame continues "
                             f"{k} tangent vector(s)")
    return True


def _with_lyapunov_options(config, args):
    """config with [lyapunov] vectors / qr_every replaced by --vectors / --qr-every if given
    (validated: a bad value is a one-line ConfigError)."""
    import dataclasses

    changes = {key: getattr(args, key) for key in ("vectors", "qr_every")
               if getattr(args, key, None) is not None}
    if not changes:
        return config
    return config.replace(lyapunov=dataclasses.replace(config.lyapunov, **changes))


def _rotate(args, sim, out, traj_out, bin_steps):
    """The rotation of `granchaos run`, its record streamed to `out`
    (:func:`granchaos.formats.run_stream.stream_run`) and an H5MD trajectory to `traj_out` when asked;
    None after Ctrl-C, which ends the run at the next chunk boundary (the trajectory then holds
    every frame up to there; no run file is written)."""
    from contextlib import nullcontext

    from ..formats.run_stream import stream_run

    every = args.every or args.duration or 1.0
    with _trajectory_writer(traj_out, sim, every) if traj_out else nullcontext() as traj, \
            _StopOnSigint() as stop:
        writers = [traj, stop] if traj else [stop]
        if traj:
            traj.write(sim)
        try:
            return stream_run(sim, out, args.duration, seed=args.seed, bin_steps=bin_steps,
                              snapshot_every_s=args.snapshot_every, progress=not args.quiet,
                              first_snapshot=sim.snapshot(), writers=writers)
        except KeyboardInterrupt:
            frames = f"; {traj_out} holds {traj.n_frames} complete frames" if traj else ""
            print(f"interrupted at t = {sim.time:.4f} s{frames}; no run file written",
                  file=sys.stderr)
            return None


def _trajectory_writer(path: Path, sim, every: float):
    """GSDWriter for a ``.gsd`` path, else H5MDWriter (every [s] between frames)."""
    if path.suffix.lower() == ".gsd":
        from ..formats.gsd import GSDWriter

        return GSDWriter(path, sim, every)
    from ..formats.h5md import H5MDWriter

    return H5MDWriter(path, sim, every)


def cmd_export(args) -> int:
    """``granchaos export``: convert a GSD or H5MD trajectory to another format; 0 on success."""
    from ..formats.lammps import export_trajectory

    _check_distinct(FILE=args.file, **{"--out": args.out})
    out = _check_out(args.out, args.force)
    n = export_trajectory(args.file, args.format, out)
    print(f"wrote {out}: {n} frames ({args.format})")
    return 0


def _run_ensemble_member(args, out: Path) -> int:
    """Recompute run --index of the ensemble --ensemble-seed alone (bit for bit)."""
    from ..config import load_config
    from ..ensemble import run_single
    from ..formats.run_file import write_run

    if args.ensemble_seed is None or args.index is None:
        raise GranchaosError("--ensemble-seed and --index go together")
    if args.from_state or args.from_lammps_data or args.from_gsd or args.trajectory:
        raise GranchaosError("--from-state, --from-lammps-data, --from-gsd and --trajectory cannot "
                             "be combined "
                             "with --ensemble-seed/--index")
    cfg = _with_lyapunov_options(load_config(args.config), args)
    result = run_single(args.kind, cfg, args.ensemble_seed, args.index, progress=not args.quiet)
    write_run(out, cfg, result.records, seed=f"ensemble {args.ensemble_seed} run {args.index}",
              snapshots=list(result.snapshots.values()),
              extra_attrs={"ensemble_seed": str(args.ensemble_seed), "run_index": args.index,
                           "kind": args.kind, "settle_time_s": result.settle_time})
    for name, rec in result.records.items():
        print(f"{name}: {len(rec.t)} steps, mean lambda = {float(_nanmean(rec.lam)):.4g} 1/s")
    print(f"wrote {out}")
    return 0


def _nanmean(a):
    import numpy as np

    return np.nanmean(a) if len(a) and np.any(np.isfinite(a)) else float("nan")


def _colors(text: str) -> tuple[str, ...]:
    from ..plots import COLOR_KEYS

    keys = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in keys if k not in COLOR_KEYS]
    if bad or not keys:
        raise GranchaosError(f"--color {text}: expected a comma-separated list of "
                             f"{', '.join(COLOR_KEYS)}")
    return keys


def cmd_snapshot(args) -> int:
    """``granchaos snapshot``: draw one snapshot of a run file to PNG/PDF; 0 on success."""
    from ..analysis import disk_speeds
    from ..formats.run_file import read_snapshots
    from ..plots import plot_snapshot, plot_snapshot_panels

    out = _check_image_out(args.out)
    colors = _colors(args.color)
    snaps = read_snapshots(args.file)
    if not -len(snaps) <= args.index < len(snaps):
        raise GranchaosError(f"--index {args.index}: {args.file} has {len(snaps)} snapshots")
    snap = snaps[args.index]
    title = f"t = {snap['time']:.2f} s, drum angle {snap['angle_deg']:.2f} deg"
    if "lyapunov" in colors and "weights" not in snap:
        raise GranchaosError(f"--color lyapunov: snapshot {args.index} of {args.file} carries no "
                             "Lyapunov weights (a run without perturbation, or an older file)")
    if colors == ("speed",):
        fig = plot_snapshot(None, snap["positions"], snap["diameters"],
                            disk_speeds(snap["velocities"]), snap["is_wall"].astype(bool),
                            title=title)
    else:
        fig = plot_snapshot_panels(snap, colors, title=title)
    fig.savefig(out, dpi=args.dpi)
    print(f"wrote {out}")
    return 0


def cmd_movie(args) -> int:
    """``granchaos movie``: render a run file's snapshots as a movie; 0 on success."""
    from ..movie import write_movie

    colors = _colors(args.color)
    out = _check_movie_out(args.out, args.force, len(colors), args.dpi)
    res = write_movie(args.file, out, colors, fps=args.fps, dpi=args.dpi,
                      codec=args.codec)
    print(f"wrote {out}: {res['frames']} frames of {res['width']}x{res['height']} at "
          f"{res['fps']:g} fps ({res['duration']:.3g} s)")
    return 0


def _add_run_parser(sub) -> None:
    """`granchaos run`: one drum, filled, settled and rotated, its record streamed to a file."""
    r = sub.add_parser("run", help="fill, settle and rotate one drum; record V(t) and lambda(t)")
    r.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    r.add_argument("--seed", type=nonneg_int, default=0, help="run seed (SeedSequence entropy)")
    r.add_argument("--duration", type=nonneg_float, default=2.0,
                   help="seconds of rotation to record after settling (default 2)")
    r.add_argument("--bin", type=bin_width, default=None, metavar="SECONDS",
                   help="store bin averages over bins of SECONDS (a whole number of model.dt) "
                        "instead of every step")
    r.add_argument("--snapshot-every", type=nonneg_float, default=None,
                   help="seconds between snapshots (default: only at start and end)")
    r.add_argument("--from-state", help="start from a settled state written by `granchaos settle`")
    r.add_argument("--from-lammps-data", metavar="FILE",
                   help="start from a LAMMPS data file (atom_style sphere, units lj = reduced; "
                        "docs/formats.md)")
    r.add_argument("--from-gsd", metavar="FILE[:FRAME]",
                   help="continue bit for bit from frame FRAME (default -1, the last) of a GSD "
                        "trajectory written by granchaos run --trajectory FILE.gsd")
    r.add_argument("--trajectory", metavar="FILE.gsd|FILE.h5md",
                   help="stream a trajectory of the rotation: GSD if the name ends in .gsd "
                        "(OVITO, HOOMD, freud; restartable), else H5MD (docs/formats.md)")
    r.add_argument("--every", type=pos_float, default=None, metavar="SECONDS",
                   help="seconds between trajectory frames (default: start and end only)")
    r.add_argument("--ensemble-seed", type=nonneg_int, default=None,
                   help="recompute one run of an ensemble alone: the ensemble seed S")
    r.add_argument("--index", type=run_index, default=None, help="... and the run index i")
    r.add_argument("--kind", choices=ensemble_kinds(), default="pair",
                   help="protocol of the ensemble run (with --ensemble-seed; default pair)")
    r.add_argument("--vectors", type=pos_int, default=None, metavar="K",
                   help="tangent vectors (config lyapunov.vectors; K > 1 records lambda_1..K)")
    r.add_argument("--qr-every", type=pos_int, default=None, metavar="M",
                   help="steps between QR re-orthonormalisations (config lyapunov.qr_every)")
    r.add_argument("--out", required=True, help="output HDF5 file")
    r.add_argument("--force", action="store_true", help="overwrite an existing output")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(func=cmd_run)


def _add_settle_parser(sub) -> None:
    """`granchaos settle`: fill and settle one drum, save the state."""
    st = sub.add_parser("settle", help="fill and settle one drum; save the settled state")
    st.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    st.add_argument("--seed", type=nonneg_int, default=0, help="run seed (SeedSequence entropy)")
    st.add_argument("--out", help="state file (HDF5) to write")
    st.add_argument("--lammps-data", metavar="FILE",
                    help="also (or instead) write the settled pile as a LAMMPS data file")
    st.add_argument("--force", action="store_true", help="overwrite an existing output")
    st.add_argument("--quiet", action="store_true", help="no progress bars")
    st.set_defaults(func=cmd_settle)


def _add_snapshot_parser(sub) -> None:
    """`granchaos snapshot`: draw a snapshot of a run file."""
    s = sub.add_parser("snapshot", help="draw a snapshot of a run file, disks coloured by speed")
    s.add_argument("file", help="run file written by `granchaos run`")
    s.add_argument("--out", required=True, help="PNG (or PDF) to write")
    s.add_argument("--index", type=int, default=-1, help="which snapshot (default: the last)")
    s.add_argument("--dpi", type=dpi, default=150,
                   help=f"resolution in dots per inch, {MIN_DPI}..{MAX_DPI} (default 150)")
    s.add_argument("--color", default="speed", metavar="KEYS",
                   help="comma-separated panels: speed, lyapunov (w_i, log scale); default speed")
    s.set_defaults(func=cmd_snapshot)


def _add_movie_parser(sub) -> None:
    """`granchaos movie`: a run's snapshots as a movie."""
    mv = sub.add_parser("movie", help="render a run's snapshots as a movie (time, angle stamped)")
    mv.add_argument("file", help="run file written by `granchaos run --snapshot-every`")
    mv.add_argument("--out", required=True, help="movie to write (e.g. avalanche.mp4)")
    mv.add_argument("--color", default="speed", metavar="KEYS",
                    help="comma-separated panels: speed, lyapunov (default speed)")
    mv.add_argument("--fps", type=fps, default=10.0,
                    help=f"frames per second, {MIN_FPS:g}..{MAX_FPS:g} (default 10)")
    mv.add_argument("--dpi", type=dpi, default=100,
                    help="frame resolution in dots per inch (default 100; at most what keeps a "
                         "frame within H.264's 16384 pixels)")
    mv.add_argument("--codec", choices=("h264", "lossless"), default="h264",
                    help="h264 (yuv420p, default) or lossless (libx264rgb, qp 0)")
    mv.add_argument("--force", action="store_true", help="overwrite an existing output")
    mv.set_defaults(func=cmd_movie)


def _add_export_parser(sub) -> None:
    """`granchaos export`: convert a trajectory between formats."""
    ex = sub.add_parser("export", help="convert a GSD or H5MD trajectory to GSD, H5MD, a LAMMPS "
                        "dump or XYZ")
    ex.add_argument("file", help="GSD or H5MD trajectory written by `granchaos run --trajectory`")
    ex.add_argument("--format", required=True, choices=("gsd", "h5md", "lammps-dump", "xyz"))
    ex.add_argument("--out", required=True, help="file to write")
    ex.add_argument("--force", action="store_true", help="overwrite an existing output")
    ex.set_defaults(func=cmd_export)
