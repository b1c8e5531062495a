"""``granchaos sweep run | resume | status | fold | report``: parameter sweeps (docs/sweep.md).
"""
from __future__ import annotations

import sys
from pathlib import Path

from ..argtypes import pos_int, worker_count
from .common import _check_markdown, _check_out_dir, _check_slurm_log_dir


def cmd_sweep_run(args) -> int:
    """``granchaos sweep run|resume SPEC...``: 0 when every requested chunk is done, 130 when
    interrupted (rerun to continue)."""
    from ..slurm import scheduler_from_args
    from ..sweep import check_specs, load_spec, run_sweep

    specs = [load_spec(p) for p in args.specs]
    check_specs(specs)  # every refusal before any work
    _check_slurm_log_dir(args, f"sweep {args.sweep}")
    with scheduler_from_args(args, None) as address:
        for spec in specs:
            prog = run_sweep(spec, labels=args.value, max_chunks=args.chunks, scheduler=address,
                             n_workers=args.workers, batch_size=args.batch_size,
                             progress=not args.quiet, command=getattr(args, "command_line", ""))
            for line in prog.lines:
                print(line, flush=True)
            print(f"sweep {spec.name}: {prog.chunks_done} chunk(s) finished, {prog.chunks_skipped} "
                  f"already done, {prog.runs_new} runs in {prog.compute_s / 3600:.3g} core-hours")
            if prog.interrupted:
                print("interrupted: rerun the same command to continue", file=sys.stderr)
                return 130
    return 0


def cmd_sweep_status(args) -> int:
    """0 when every chunk of every value of every spec is done (each run done or failed), else 1."""
    from ..sweep import load_spec, sweep_status

    complete = True
    for path in args.specs:
        spec = load_spec(path)
        print(f"sweep {spec.name} ({spec.parameter}, seed {spec.seed}, bin {spec.bin_s:g} s) -> {spec.out}")
        for row in sweep_status(spec):
            where = f"reused {row['reused']}" if row["reused"] else ", ".join(
                f"{c['first']}-{c['last']} {c['state']}" + (f" ({c['runs_done']})" if c["state"] == "partial" else "")
                for c in row["chunks"])
            failed = f" ({row['runs_failed']} failed)" if row["runs_failed"] else ""
            print(f"  {spec.field_name} = {row['label']:>10s}: {row['runs_done']:5d} of {row['runs']} runs"
                  f"{failed}; {where}")
            complete &= row["complete"]
    return 0 if complete else 1


def cmd_sweep_fold(args) -> int:
    """``granchaos sweep fold SPEC...``: every value's finished chunks folded into its one file
    (docs/data.md); 0 on success, also when there was nothing to fold."""
    from ..formats.run_file import provenance
    from ..sweep import fold_sweep, load_spec

    specs = [load_spec(p) for p in args.specs]
    for spec in specs:
        labels = None if args.value is None else [spec.label_of(v) for v in args.value]
        lines = fold_sweep(spec, labels=labels, prov=provenance(),
                           command=getattr(args, "command_line", ""))
        for line in lines or [f"sweep {spec.name}: no finished chunk to fold"]:
            print(line)
    return 0


def cmd_sweep_report(args) -> int:
    """``granchaos sweep report SPEC --out DIR``: every value's chunks merged and analysed, the
    summary table (markdown, JSON) and figures; 0 on success."""
    from ..sweep import load_spec
    from ..sweep_report import sweep_report

    _check_markdown(args.markdown, _check_out_dir(args.out, "sweep report"))
    spec = load_spec(args.spec)
    if spec.kind == "shear":
        return _cell_report(spec, args)
    r = sweep_report(spec, args.out, markdown=args.markdown, command=getattr(args, "command_line", ""))
    for v in r["values"]:
        lag = v["onset"]["lag"]
        text = "n/a" if lag["value"] is None else f"{lag['value']:.4g}" + (
            "" if lag["err"] is None else f" +- {lag['err']:.2g}")
        print(f"{spec.field_name} = {v['label']:>10s}: {v['runs']:5d} runs, onset lag {text} s "
              f"({v['onset']['lag_verdict']})")
    against = "speed" if r["parameter"] == "model.period" else r["parameter"]
    print(f"onset lag against {against}: {r['trend']['onset']['verdict']}")
    print(f"wrote {r['markdown']} and {Path(args.out) / 'sweep.json'}, summary.md, "
          f"{', '.join(Path(p).name for p in r['figures'].values())}")
    return 0


def _cell_report(spec, args) -> int:
    """The report of a shear sweep (granchaos.cell_study_page): exponents, crossing, events."""
    from ..cell_study_page import cell_report

    r = cell_report(spec, args.out, markdown=args.markdown,
                    command=getattr(args, "command_line", ""))
    for g in r["global"]:
        lam = g["lambda_1"]
        print(f"phi = {g['label']:>6s}: {g['runs']:4d} runs ({g['sheared']} sheared), lambda_1 "
              f"{lam['value']:+.4g} +- {lam['err'] or float('nan'):.2g} 1/s")
    c = r["crossing"]["lambda_1"]
    print("lambda_1 crosses zero at phi* = " + (f"{c['value']:.4g} +- {c['err'] or float('nan'):.2g}"
                                                if c["value"] is not None else "(no sign change)"))
    print(f"wrote {r['markdown']}, {Path(args.out) / 'cell.json'} and "
          f"{', '.join(Path(p).name for p in r['figures'].values())}")
    return 0


def add_sweep_commands(subparsers) -> None:
    """``sweep run|resume|status|fold|report`` on an argparse subparsers object (docs/sweep.md)."""
    from ..slurm import add_slurm_arguments

    sw = subparsers.add_parser("sweep", help="one pair ensemble per value of a config field, analysed "
                               "alike -> table and figures (docs/sweep.md)")
    sub = sw.add_subparsers(dest="sweep", required=True, metavar="run|resume|status|fold|report")
    for name, text in (("run", "compute the missing chunks of the sweep (round-robin over the values)"),
                       ("resume", "the same as run: finished chunks are skipped, unfinished ones resumed")):
        r = sub.add_parser(name, help=text, description=text)
        r.add_argument("specs", nargs="+", metavar="SPEC", help="sweep spec TOML file(s)")
        r.add_argument("--value", nargs="+", default=None, metavar="V", help="only these values")
        r.add_argument("--chunks", type=pos_int, default=None, metavar="K",
                       help="stop after finishing K chunk files (default: all)")
        r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="address of a running Dask scheduler, or 'serial'; default: a LocalCluster")
        r.add_argument("--workers", type=worker_count, default=None,
                       help="worker processes of the default LocalCluster (default: os.cpu_count())")
        r.add_argument("--batch-size", type=pos_int, default=None, help="runs per Dask task")
        r.add_argument("--quiet", action="store_true", help="no progress bar")
        add_slurm_arguments(r)
        r.set_defaults(func=cmd_sweep_run)
    s = sub.add_parser("status", help="runs done per value and chunk; exit status 1 while incomplete")
    s.add_argument("specs", nargs="+", metavar="SPEC", help="sweep spec TOML file(s)")
    s.set_defaults(func=cmd_sweep_status)
    f = sub.add_parser("fold", help="merge each value's finished chunks into its one file "
                       "OUT/<field>-<v>-seed<S>.h5 and delete them (docs/data.md)")
    f.add_argument("specs", nargs="+", metavar="SPEC", help="sweep spec TOML file(s)")
    f.add_argument("--value", nargs="+", default=None, metavar="V", help="only these values")
    f.set_defaults(func=cmd_sweep_fold)
    rp = sub.add_parser("report", help="analyse every value with runs -> OUT/sweep.json, summary.md, "
                        "figures and the markdown OUT.md")
    rp.add_argument("spec", metavar="SPEC", help="sweep spec TOML file")
    rp.add_argument("--out", required=True, help="directory for sweep.json, summary.md, the figures "
                    "and values/ (the markdown goes to OUT.md unless --markdown)")
    rp.add_argument("--markdown", default=None, metavar="FILE", help="markdown to write (default OUT.md)")
    rp.set_defaults(func=cmd_sweep_report)
