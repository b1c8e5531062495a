"""``granchaos analyze | study | reproduce | finite``: analyses and studies of ensemble files.
"""
from __future__ import annotations

import sys

from ..argtypes import (bin_width, nonneg_int, pos_float, pos_int, run_count, run_index,
                        worker_count)
from ..errors import GranchaosError
from .common import (_add_analysis_options, _analysis_options, _check_markdown, _check_out,
                     _check_out_dir, _print_summary, _study_params)


REPRODUCE_RUNS = 20
"""Default pairs of `granchaos reproduce` (a pair run at the paper's durations costs ~45 s of one
core; see benchmarks/README.md)."""


def cmd_analyze(args) -> int:
    """``granchaos analyze``: Section III's analysis of an ensemble file (figures, summary); 0 on success."""
    from ..report import analyze_ensemble

    _check_out_dir(args.out, "analyze")
    summary = analyze_ensemble(args.file, args.out, **_analysis_options(args))
    _print_summary(summary, args.out)
    return 0


def cmd_reproduce(args) -> int:
    """The main job: fresh pair runs on top of the shipped reference ensemble, checked window by
    window, merged and analysed (granchaos.reproduce)."""
    from ..config import load_config
    from ..reproduce import reproduce, results_table

    _check_out_dir(args.out, "reproduce")
    summary = reproduce(load_config(args.config), runs=args.runs, seed=args.seed, out_dir=args.out,
                        analysis=_analysis_options(args), fresh_only=args.fresh_only,
                        bin_s=args.bin, resume=args.resume, scheduler=args.scheduler,
                        n_workers=args.workers, progress=not args.quiet,
                        command=getattr(args, "command_line", ""))
    if summary is None:
        print("interrupted: continue with the same command and --resume", file=sys.stderr)
        return 130
    rep = summary["reproduce"]
    if rep["shipped_file"] is None:
        _print_summary(summary, args.out)
        return 0
    n = rep["runs"]
    print(f"{'quantity':34s} {'fresh (' + str(n['fresh']) + ' runs)':>20s} "
          f"{'merged (' + str(n['merged']) + ')':>20s} {'paper':>18s}")
    for quantity, fresh, merged, paper in results_table(summary):
        print(f"{quantity:34s} {fresh:>20s} {merged:>20s} {paper:>18s}")
    print(f"runs: {n['shipped']} shipped + {n['fresh']} fresh = {n['merged']}; window check fresh vs "
          f"shipped: {rep['flagged']} of {len(rep['window_check'])} windows with |z| > {rep['z_flag']:g}")
    print(f"figures and summary.json / summary.md in {args.out} (fresh runs alone in {args.out}/fresh)")
    return 0


def cmd_study_compare(args) -> int:
    """Ensembles of different models side by side (granchaos.compare)."""
    from ..compare import compare_ensembles, parse_labelled

    files = dict(parse_labelled(f) for f in args.files)
    if len(files) != len(args.files):
        raise GranchaosError("each LABEL must be given once")
    _check_markdown(args.markdown, _check_out_dir(args.out, "study compare"))
    params = _study_params(args)
    s = compare_ensembles(files, args.out, markdown=args.markdown, params=params, title=args.title,
                          command=getattr(args, "command_line", ""))
    for m in s["models"]:
        cells = []
        for name in ("onset", "decay"):
            r = m[name]
            if r is not None and r["lag"]["value"] is not None:
                err = "" if r["lag"]["err"] is None else f" +- {r['lag']['err']:.2g}"
                cells.append(f"{name} lag {r['lag']['value']:.4g}{err} s ({r['lag_verdict']})")
        print(f"{m['label']:20s} {m['runs']:5d} runs  " + "; ".join(cells))
    print(f"wrote {s['markdown']} and {s['figure'][0]}")
    return 0


def cmd_study_reproduction(args) -> int:
    """docs/reproduction.md from the shipped (or given) reference ensemble and variant files
    (granchaos.study)."""
    from ..reference_data import reference_ensemble
    from ..study import StudyError, parse_variant
    from ..study_page import reproduction_study

    _check_markdown(args.markdown, _check_out_dir(args.out, "study reproduction"))
    _check_vbar_bins(args.vbar_bin, args.vbar_until)
    ref = args.reference or reference_ensemble()
    if ref is None:
        raise StudyError("no reference ensemble: granchaos ships none here; pass --reference FILE")
    variants = dict(parse_variant(v) for v in args.variant or [])
    params = _study_params(args, vbar_bin_s=args.vbar_bin, vbar_until_s=args.vbar_until,
                           sizes=tuple(args.sizes) if args.sizes else None)
    summary = reproduction_study(ref, args.out, variants=variants, markdown=args.markdown, params=params,
                                 command=getattr(args, "command_line", ""), finite=args.finite)
    for r in summary["table"]:
        ours = "n/a" if r["ours"] is None else f"{r['ours']:.4g}"
        if r["ours_err"] is not None:
            ours += f" +- {r['ours_err']:.2g}"
        print(f"{r['quantity'][:60]:60s} {ours:>20s}  {r['verdict']}")
    print(f"wrote {summary['markdown']} and its figures in {args.out} (N = {summary['reference']['runs']} runs)")
    return 0


MAX_VBAR_BINS = 10_000
"""Most bins of the V-bar(t) table of `study reproduction` (the default is 20)."""


def _check_vbar_bins(bin_s: float, until_s: float) -> None:
    """--vbar-bin and --vbar-until: finite, a bin no wider than the range, at most MAX_VBAR_BINS
    bins (inf or 1e-300 made numpy's arange fail after the whole study)."""
    import math

    for option, value in (("--vbar-bin", bin_s), ("--vbar-until", until_s)):
        if not math.isfinite(value):
            raise GranchaosError(f"{option} {value} must be a finite number of seconds")
    if bin_s > until_s:
        raise GranchaosError(f"--vbar-bin {bin_s:g} s is wider than --vbar-until {until_s:g} s: "
                             "the V-bar table would have no bin")
    if until_s / bin_s > MAX_VBAR_BINS:
        raise GranchaosError(f"--vbar-until {until_s:g} s in bins of --vbar-bin {bin_s:g} s is "
                             f"more than {MAX_VBAR_BINS:,} bins")


def cmd_finite(args) -> int:
    """Finite-perturbation (Benettin) growth rates beside the tangent lambda on the records of
    runs of a protocol (granchaos.finite_lyapunov, docs/finite-perturbations.md): one run at full
    resolution (--out), or runs --index .. --index + --runs - 1 binned into a runs file (--into),
    skipping the runs it holds."""
    from ..config import load_config
    from ..protocols import get_protocol

    if (args.out is None) == (args.into is None):
        raise GranchaosError("give exactly one of --out FILE (one run) or --into FILE (runs file)")
    if args.out is not None and args.runs != 1:
        raise GranchaosError("--out writes one run; use --into FILE for --runs > 1")
    out = _check_out(args.out, args.force) if args.out else _check_out(args.into, True, "--into")
    config = load_config(args.config)
    protocol = get_protocol(args.protocol)
    _check_finite_args(args, config, protocol)
    if args.out is not None and len(protocol.records) > 1:
        raise GranchaosError(f"--out holds one record; protocol {args.protocol!r} has "
                             f"{len(protocol.records)} ({', '.join(protocol.record_names)}): "
                             "use --into")
    if args.out is not None:
        return _finite_one(args, config, out)
    return _finite_into(args, config, out)


def _check_finite_args(args, config, protocol) -> None:
    """--epsilon/--every/--bin against the config's records, before any work."""
    from ..finite_lyapunov import check_finite_options
    from ..formats.finite_records import intervals_per_bin

    try:
        for n in args.every:
            check_finite_options(args.epsilon, n)
    except ValueError as exc:
        raise GranchaosError(f"--epsilon/--every: {exc}") from None
    if config.lyapunov.vectors != 1:
        raise GranchaosError("lyapunov.vectors must be 1 for finite perturbations")
    for name, seconds in protocol.record_seconds(config).items():
        steps = round(seconds / config.model.dt)
        for n in args.every:
            if n > steps:  # no renormalisation in the record (and past int64: an overflow)
                raise GranchaosError(f"--every {n}: more steps than the {name} record's {steps} "
                                     f"({protocol.record_source(name)} = {seconds:g} s)")
            if args.into is not None:
                try:
                    intervals_per_bin(args.bin, n, config.model.dt)
                except ValueError:
                    raise GranchaosError(f"--bin {args.bin:g} s is not a whole number of "
                                         f"intervals of --every {n} steps "
                                         f"({n * config.model.dt:g} s)") from None


def _finite_one(args, config, out) -> int:
    from ..ensemble import run_seed
    from ..protocols import get_protocol
    from ..finite_lyapunov import finite_protocol_run, write_finite

    seed = run_seed(args.ensemble_seed, args.index)
    by_record = finite_protocol_run(config, seed, args.epsilon, args.every, args.protocol,
                                    progress=not args.quiet)
    recs = [rec for recs in by_record.values() for rec in recs]
    write_finite(out, config, f"run_seed({args.ensemble_seed}, {args.index})", recs)
    name = next(iter(by_record))
    spec = get_protocol(args.protocol).record(name)
    _print_finite(name, recs, spec.fit.default if spec.fit is not None else (0.0, float("inf")))
    print(f"wrote {out}")
    return 0


def _finite_into(args, config, out) -> int:
    from tqdm.auto import tqdm

    from ..ensemble import run_seed
    from ..finite_lyapunov import finite_protocol_run
    from ..formats.finite_runs import add_run, run_indices

    identity = {"config": config.to_json(), "protocol": args.protocol,
                "ensemble_seed": args.ensemble_seed, "bin": float(args.bin)}
    done = set(run_indices(out).tolist())
    todo = [i for i in range(args.index, args.index + args.runs) if i not in done]
    for i in tqdm(todo, desc="finite runs", unit="run", disable=args.quiet):
        by_record = finite_protocol_run(config, run_seed(args.ensemble_seed, i), args.epsilon,
                                        args.every, args.protocol, progress=not args.quiet)
        binned = {name: [rec.binned(args.bin) for rec in recs] for name, recs in by_record.items()}
        add_run(out, identity, i, binned, getattr(args, "command_line", ""))
    print(f"{out}: {len(run_indices(out))} runs ({len(todo)} computed now)")
    return 0


def _print_finite(name, recs, window) -> None:
    """One line per n: the window means of lambda_eps and of the tangent (all mobile disks)."""
    for rec in recs:
        mean = rec.window_mean("lam_eps", *window)
        tangent = float(rec.window_mean("lam_tangent_all", *window))
        cells = ", ".join(f"{e:.0e}: {m:.4g}" for e, m in zip(rec.epsilons, mean))
        print(f"{name}, n = {rec.every}: mean over {window[0]:g}-{window[1]:g} s of lambda_eps "
              f"[1/s] {cells}; tangent (all mobile disks) {tangent:.4g}")


def _add_finite_parser(sub) -> None:
    from ..protocols import protocol_names

    f = sub.add_parser("finite", help="finite-perturbation (two-trajectory) growth rates beside "
                                      "the tangent lambda, on the records of protocol runs")
    f.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    f.add_argument("--protocol", default="onset", choices=protocol_names(),
                   help="the protocol whose records carry the copies (default onset)")
    f.add_argument("--ensemble-seed", type=nonneg_int, default=0,
                   help="ensemble seed S: run i is run i of that ensemble (default 0)")
    f.add_argument("--index", type=run_index, default=0, help="(first) run index i (default 0)")
    f.add_argument("--runs", type=run_count, default=1,
                   help="runs i .. i + runs - 1 (with --into; default 1)")
    f.add_argument("--epsilon", type=float, nargs="+", default=[1e-8], metavar="EPS",
                   help="separations eps (reduced metric, 0 < eps < 1; default 1e-8)")
    f.add_argument("--every", type=int, nargs="+", default=[10], metavar="N",
                   help="steps between renormalisations, one or more (default 10)")
    f.add_argument("--out", help="output HDF5 file of one run, every interval")
    f.add_argument("--into", help="runs file (granchaos-finite-runs/1): the runs binned, added "
                                  "to it (made if missing; the runs it holds are skipped)")
    f.add_argument("--bin", type=bin_width, default=0.1,
                   help="with --into: bin width [s], a whole number of intervals (default 0.1)")
    f.add_argument("--force", action="store_true", help="overwrite an existing --out")
    f.add_argument("--quiet", action="store_true", help="no progress bars")
    f.set_defaults(func=cmd_finite)


def _add_analyze_parser(sub) -> None:
    """`granchaos analyze`: Section III from an ensemble file."""
    a = sub.add_parser("analyze", help="Section III from an ensemble file: Figs. 2-5 and summary")
    a.add_argument("file", help="ensemble file written by `granchaos ensemble`")
    a.add_argument("--out", required=True, help="directory for figures and summary.{json,md}")
    _add_analysis_options(a)
    a.set_defaults(func=cmd_analyze)


def _add_study_parsers(sub) -> None:
    """`granchaos study reproduction | compare`: studies made from ensemble files."""
    sd = sub.add_parser("study", help="studies made from ensemble files (docs/reproduction.md)")
    sds = sd.add_subparsers(dest="study", required=True, metavar="STUDY")
    sr = sds.add_parser("reproduction", help="the paper's numbers with errors, convergence, cost and the "
                        "sensitivity to the unstated choices -> docs/reproduction.md")
    sr.add_argument("--out", required=True, help="directory for the figures and study.json "
                    "(the markdown goes to OUT.md unless --markdown)")
    sr.add_argument("--reference", default=None, metavar="FILE",
                    help="reference pair ensemble (default: the shipped granchaos.reference_ensemble())")
    sr.add_argument("--variant", action="append", metavar="NAME=FILE",
                    help="a variant ensemble file (repeatable), e.g. b=onset-b.h5")
    sr.add_argument("--markdown", default=None, metavar="FILE", help="markdown to write (default OUT.md)")
    sr.add_argument("--finite", nargs="+", default=None, metavar="FILE",
                    help="finite-perturbation runs files of the reference's runs (granchaos finite "
                         "--into), read together: their fit-window differences join the readings")
    sr.add_argument("--sizes", type=pos_int, nargs="+", default=None, metavar="N",
                    help="run counts of the convergence figure (default 25, 50, 100, ... and all)")
    sr.add_argument("--vbar-bin", type=pos_float, default=0.25, metavar="SECONDS",
                    help="bin width of the V-bar(t) figure (default 0.25 s)")
    sr.add_argument("--vbar-until", type=pos_float, default=5.0, metavar="SECONDS",
                    help="end of the V-bar(t) figure (default 5 s)")
    _add_analysis_options(sr)
    sr.set_defaults(func=cmd_study_reproduction)

    sc = sds.add_parser("compare", help="ensembles of different models (e.g. static friction) "
                        "through the same analysis, side by side -> markdown + figure")
    sc.add_argument("files", nargs="+", metavar="LABEL=FILE",
                    help="ensemble files with a label each; the first is the baseline")
    sc.add_argument("--out", required=True, help="directory for the figure, compare.json and each "
                    "file's analysis (the markdown goes to OUT.md unless --markdown)")
    sc.add_argument("--markdown", default=None, metavar="FILE", help="markdown to write (default OUT.md)")
    sc.add_argument("--title", default="Models side by side", help="title of the markdown")
    _add_analysis_options(sc)
    sc.set_defaults(func=cmd_study_compare)


def _add_reproduce_parser(sub) -> None:
    """`granchaos reproduce`: the paper at laptop size."""
    rp = sub.add_parser("reproduce", help="the paper at laptop size: pair ensemble + analysis")
    rp.add_argument("--runs", type=run_count, default=REPRODUCE_RUNS,
                    help=f"fresh onset/decay pairs (default {REPRODUCE_RUNS}: about 10 min on 2 cores; "
                         "the paper averaged 70,000), with indices after the shipped ones")
    rp.add_argument("--seed", type=nonneg_int, default=0, help="ensemble seed (default 0)")
    rp.add_argument("--out", required=True,
                    help="directory: fresh.h5, ensemble.h5 (merged), figures, summary, fresh/")
    rp.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    rp.add_argument("--resume", action="store_true", help="continue an interrupted reproduce")
    rp.add_argument("--fresh-only", action="store_true",
                    help="do not build on the shipped reference ensemble: analyse the fresh runs alone")
    rp.add_argument("--bin", type=bin_width, default=None, metavar="SECONDS",
                    help="bin width of the fresh runs in s (default: the shipped ensemble's, else 0.01)")
    rp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="address of a running Dask scheduler (default: a local cluster)")
    rp.add_argument("--workers", type=worker_count, default=None,
                    help="worker processes of the local cluster (default: one per core)")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_analysis_options(rp)
    rp.set_defaults(func=cmd_reproduce)
