"""``granchaos ensemble KIND | merge | bin | verify | info | checksum``: ensembles and their files.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..argtypes import (bin_width, nonneg_float, nonneg_int, pos_int, run_count, run_index,
                        worker_count)
from ..errors import GranchaosError
from .common import _check_out, _check_slurm_log_dir, ensemble_kinds


def cmd_ensemble(args) -> int:
    """``granchaos ensemble onset|decay|pair``: 0 when complete, 130 when interrupted (resumable).
    Under ``--slurm`` the ensemble runs on the Slurm cluster's scheduler while it holds the jobs."""
    from ..config import load_config
    from ..ensemble import default_batch_size, run_ensemble
    from ..slurm import options_from_args, scheduler_from_args

    config = load_config(args.config)
    _check_slurm_log_dir(args, f"ensemble {args.kind}")
    if getattr(args, "slurm", False) and args.batch_size is None:
        # the ensemble sizes batches by the workers connected when it starts: under Slurm only
        # the first job's; size them for all the jobs asked for instead
        opts = options_from_args(args, args.config)
        args.batch_size = default_batch_size(args.runs, opts.jobs * opts.cores)
    with scheduler_from_args(args, args.config) as address:
        prog = run_ensemble(args.kind, config, args.seed, args.runs, args.out, resume=args.resume,
                            scheduler=address, n_workers=args.workers,
                            batch_size=args.batch_size, in_flight_per_worker=args.in_flight,
                            checkpoint_every=args.checkpoint_every, progress=not args.quiet,
                            first=args.first, bin_s=args.bin,
                            command=getattr(args, "command_line", ""))
    print(prog.line())
    if prog.interrupted:
        print(f"interrupted: {prog.runs_done} runs are saved in {prog.out}; continue with the same "
              f"command and --resume", file=sys.stderr)
        return 130
    return 0


def cmd_ensemble_merge(args) -> int:
    """``granchaos ensemble merge``: merge files of disjoint runs of one ensemble; 0 on success."""
    from ..ensemble_file import fold_into, merge_files
    from ..formats.run_file import provenance

    command = getattr(args, "command_line", "")
    if args.into is not None:
        res = fold_into(args.into, args.files, prov=provenance(), command=command)
        print(f"folded {res['folded']} files into {res['out']} ({res['runs']} runs); the folded "
              "files were deleted (named with their sha256 in its inputs)")
        return 0
    if len(args.files) < 2:
        raise GranchaosError("ensemble merge: name at least two files to merge (or one or more "
                             "with --into FILE)")
    res = merge_files(args.files, args.out, prov=provenance(), command=command)
    print(f"merged {res['runs']} runs of {res['inputs']} files into {res['out']}")
    return 0


def cmd_ensemble_bin(args) -> int:
    """``granchaos ensemble bin``: bin a per-step ensemble file; 0 on success."""
    from ..ensemble_file import bin_file
    from ..formats.run_file import provenance

    res = bin_file(args.file, args.out, args.bin, prov=provenance(),
                   command=getattr(args, "command_line", ""))
    for name, d in res["bins"].items():
        note = (f"; {d['inexact_lambda_bins']} lambda bins not exact (NaN)"
                if d["inexact_lambda_bins"] else "")
        print(f"{name}: {d['bins']} bins of {args.bin:g} s{note}")
    print(f"wrote {res['out']} (variances over runs of bin averages are not recoverable from "
          "per-step statistics: NaN, see docs/ensemble-format.md)")
    return 0


def cmd_ensemble_verify(args) -> int:
    """0 if every checked run is identical, 1 if any differs."""
    from ..ensemble import verify_runs

    if args.integrity:
        return _verify_integrity(args.file)
    checks = verify_runs(args.file, indices=args.index, runs=args.runs, progress=not args.quiet,
                         on_run=lambda c: print(c.line(), flush=True))
    bad = [c.index for c in checks if not c.identical]
    if bad:
        print(f"{len(bad)} of {len(checks)} runs differ from {args.file}"
              f"{_toolchain_note(args.file)}", file=sys.stderr)
        return 1
    print(f"all {len(checks)} runs checked are identical to {args.file}")
    return 0


def _verify_integrity(path) -> int:
    """``ensemble verify --integrity``: 0 if every dataset's checksum matches, 1 if any does not
    (the damaged dataset named on stderr); nothing is recomputed."""
    from ..formats.gsd import is_gsd
    from ..integrity import check_digest, check_file, digest_path

    if is_gsd(path):  # GSD has no checksums of its own: its sha256 digest beside it
        try:
            ok = check_digest(path)
        except GranchaosError as exc:
            print(exc, file=sys.stderr)
            return 1
        print(f"{path}: intact (sha256 equals {digest_path(path).name})" if ok else
              f"{path}: no {digest_path(path).name} beside it (a file still being written, or "
              "not written by granchaos): cannot be checked")
        return 0 if ok else 1
    rep = check_file(path)
    print(rep.line(), file=sys.stdout if rep.ok else sys.stderr)
    return 0 if rep.ok else 1


def cmd_ensemble_checksum(args) -> int:
    """``ensemble checksum FILE --out NEW``: a copy with a Fletcher-32 checksum on every dataset."""
    from ..integrity import rewrite_with_checksums

    if not Path(args.out).exists():  # an existing one: rewrite_with_checksums's own refusal
        _check_out(args.out, False)
    res = rewrite_with_checksums(args.file, args.out)
    print(f"wrote {res['out']}: {res['datasets']} datasets, {res['checksummed']} with a checksum, "
          "every value and attribute bitwise the input's (compared)")
    return 0


def _toolchain_note(path) -> str:
    """'; the file was made with numba ... (a different compiler can change the bits)' when the
    toolchain recorded in the ensemble file differs from the one running, else ''."""
    from ..ensemble_file import read_attributes
    from ..formats.run_file import toolchain_differences

    diffs = toolchain_differences(read_attributes(path))
    if not diffs:
        return ""
    return (f"; the toolchain differs: {', '.join(diffs)} -- another numba or llvmlite can emit "
            "different machine code and so different bits; install the pinned versions "
            "(requirements.lock, scripts/setup.sh) to compare")


def _info_lines(d: dict) -> list[str]:
    sampling = (f"binned, {d['bin_width_s']:g} s ({d['steps_per_bin']} steps) per bin"
                if d["sampling"] == "bin" else "every step")
    runs = f"{d['runs_done']} of {d['runs_requested']} done: {d['runs_done_ranges']}"
    if not d["complete"]:
        left = d["runs_requested"] - d["runs_done"] - len(d["runs_failed"])
        runs += f"; {left} to compute (continue with the same command and --resume)"
    failed = ", ".join(f"{k} ({v})" for k, v in d["runs_failed"].items()) or "none"
    cost = d["cost"]
    spent = ("not recorded" if not cost["runs"] else
             f"{cost['compute_s'] / 3600:.2f} core-hours for {cost['runs']} runs in "
             f"{cost['sessions']} session(s), {cost['core_s_per_run']:.0f} s of one core per run")
    return [d["file"],
            f"  kind      {d['kind']} ({', '.join(d['records'])}), ensemble seed {d['seed']}, {sampling}",
            f"  runs      {runs}",
            f"  failed    {failed}",
            f"  config    {', '.join(d['config_changes']) or 'Table 1 and the default protocol'}",
            f"  made by   granchaos {d['package_version']} (git {d['git_commit'][:12]}), "
            f"last written {d['last_written']}",
            f"  compute   {spent}",
            f"  command   {d['command'] or 'not recorded'}"]


def cmd_ensemble_info(args) -> int:
    """0 if every file is readable (and, with --check-complete, complete), else 1."""
    import json

    from ..ensemble_file import describe_file

    infos = [describe_file(f) for f in args.files]
    if args.json:
        print(json.dumps(infos if len(infos) > 1 else infos[0], indent=2))
    elif not args.check_complete or not args.quiet:
        print("\n".join("\n".join(_info_lines(d)) for d in infos))
    incomplete = [d["file"] for d in infos if not d["complete"]]
    if args.check_complete and incomplete:
        if not args.quiet:
            print(f"incomplete: {', '.join(incomplete)}", file=sys.stderr)
        return 1
    return 0


def _add_ensemble_run_options(e: argparse.ArgumentParser) -> None:
    from ..ensemble import BATCHES_PER_THREAD, MAX_BATCH

    e.add_argument("--runs", type=run_count, required=True,
                   help="number of runs M (indices FIRST..FIRST+M-1)")
    e.add_argument("--first", type=run_index, default=0, metavar="I",
                   help="index of the first run (default 0); run i is child i of the ensemble "
                        "seed, so files of disjoint ranges merge into one ensemble")
    e.add_argument("--bin", type=bin_width, default=None, metavar="SECONDS",
                   help="store the statistics over runs of each run's bin averages over bins of "
                        "SECONDS (a whole number of model.dt, e.g. 0.01) instead of every step: "
                        "a 400-run pair file is ~3.5 MB instead of ~100 MB")
    e.add_argument("--seed", type=nonneg_int, default=0, help="ensemble seed S (default 0)")
    e.add_argument("--out", required=True, help="ensemble HDF5 file to write")
    e.add_argument("--config", help="TOML file of SI overrides of Table 1 (default: Table 1)")
    e.add_argument("--resume", action="store_true",
                   help="continue the ensemble in --out (same kind, seed, config, --first and "
                        "--bin); done runs are not repeated")
    e.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler (e.g. tcp://host:8786), or 'serial' to "
                        "run in this process; default: a LocalCluster with one worker per core")
    e.add_argument("--workers", type=worker_count, default=None,
                   help="worker processes of the default LocalCluster (default: os.cpu_count())")
    e.add_argument("--batch-size", type=pos_int, default=None,
                   help=f"runs per Dask task (default: ~{BATCHES_PER_THREAD} batches per worker, "
                        f"at most {MAX_BATCH})")
    e.add_argument("--in-flight", type=pos_int, default=2,
                   help="batches submitted at a time per worker thread (default 2)")
    e.add_argument("--checkpoint-every", type=nonneg_float, default=None, metavar="SECONDS",
                   help="minimum seconds between checkpoints (default: adaptive, <= 1%% of the wall "
                        "time; 0 = after every batch)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")


def add_ensemble_commands(subparsers) -> argparse.ArgumentParser:
    """``ensemble onset|decay|pair|merge|bin|verify|info`` on an argparse subparsers object."""
    from ..protocols import get_protocol
    from ..slurm import add_slurm_arguments

    kinds = ensemble_kinds()
    e = subparsers.add_parser(
        "ensemble", help=f"many {'/'.join(kinds)} runs on Dask into one HDF5 file; merge, bin, verify",
        description=f"{'|'.join(kinds)}: run M protocol runs (run i seeded by child i of "
                    "SeedSequence(S)) and store their statistics per step or per bin, per-run "
                    "block averages and the Fig. 2 snapshots (docs/ensemble-format.md); "
                    "checkpointed atomically, Ctrl-C stops cleanly and --resume continues.  "
                    "merge, bin, verify, info: work on such files.")
    sub = e.add_subparsers(dest="kind", required=True,
                           metavar="|".join(kinds + ("merge", "bin", "verify", "info", "checksum")))
    for kind in kinds:
        k = sub.add_parser(kind, help=f"an ensemble of {kind} runs",
                           description=f"Run an ensemble of {kind} runs: {get_protocol(kind).description}.")
        _add_ensemble_run_options(k)
        add_slurm_arguments(k)
        k.set_defaults(func=cmd_ensemble)
    m = sub.add_parser("merge", help="merge files of disjoint runs of one ensemble (exact)",
                       description="Merge ensemble files of the same kind, config, seed and bins "
                                   "with disjoint runs: exact Chan merge, blocks concatenated, "
                                   "runs_done the union, every input's provenance kept.  Anything "
                                   "else is refused and nothing is written.")
    m.add_argument("files", nargs="+", help="ensemble files to merge (at least two), or the "
                   "finished chunks to fold into --into")
    into = m.add_mutually_exclusive_group(required=True)
    into.add_argument("--out", help="merged file to write (must not exist)")
    into.add_argument("--into", metavar="FILE", help="fold the files into this existing "
                      "ensemble file (exact, atomic) and delete them: one copy of each datum "
                      "(docs/data.md)")
    m.set_defaults(func=cmd_ensemble_merge)
    b = sub.add_parser("bin", help="convert a per-step ensemble file into a binned one",
                       description="Bin a per-step ensemble file: exact means and counts per bin "
                                   "and the blocks bit for bit; the variances over runs of bin "
                                   "averages cannot be recovered and are NaN (marked).")
    b.add_argument("file", help="per-step ensemble file")
    b.add_argument("--bin", type=bin_width, required=True, metavar="SECONDS",
                   help="bin width in s (a whole number of model.dt, e.g. 0.01)")
    b.add_argument("--out", required=True, help="binned file to write (must not exist)")
    b.set_defaults(func=cmd_ensemble_bin)
    v = sub.add_parser("verify", help="recompute runs of a file and compare them bit for bit",
                       description="Recompute runs of an ensemble file from its config and seed "
                                   "and compare their block rows bit for bit; exit status 1 if "
                                   "any differs.")
    v.add_argument("file", help="ensemble file")
    which = v.add_mutually_exclusive_group()
    which.add_argument("--runs", type=run_count, default=None, metavar="K",
                       help="check the K lowest run indices of the file (default 1)")
    which.add_argument("--index", type=run_index, nargs="+", default=None, metavar="I",
                       help="check these run indices")
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    v.add_argument("--integrity", action="store_true",
                   help="only read every dataset back and check its Fletcher-32 checksum "
                        "(nothing recomputed); exit status 1 naming a damaged dataset")
    v.set_defaults(func=cmd_ensemble_verify)
    c = sub.add_parser("checksum", help="copy a file with a checksum on every dataset",
                       description="Rewrite an HDF5 file (ensemble, run or trajectory) into a new "
                                   "file whose every dataset carries a Fletcher-32 checksum; "
                                   "values and attributes are compared bit for bit after writing.")
    c.add_argument("file", help="HDF5 file to copy")
    c.add_argument("--out", required=True, help="file to write (must not exist)")
    c.set_defaults(func=cmd_ensemble_checksum)
    i = sub.add_parser("info", help="what an ensemble file holds: runs, config, code, cost",
                       description="Describe ensemble files from their attributes (fast for any "
                                   "size): kind, seed, sampling, the runs done, requested and "
                                   "failed, the config's differences from Table 1 (SI units), "
                                   "the code version and command that wrote them and the compute "
                                   "cost in core-hours.")
    i.add_argument("files", nargs="+", help="ensemble files")
    i.add_argument("--json", action="store_true", help="print the description as JSON")
    i.add_argument("--check-complete", action="store_true",
                   help="exit status 1 if any file's ensemble is incomplete (runs still to compute)")
    i.add_argument("--quiet", action="store_true",
                   help="with --check-complete: print nothing, only set the exit status")
    i.set_defaults(func=cmd_ensemble_info)
    return e
