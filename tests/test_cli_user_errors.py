"""Bad command-line input to figure and output options (found by auditing every sub-command,
after the CLI fuzz of tests/test_fuzz.py kept finding tracebacks there): each is an exit status 2
with a one-line error on stderr, before any work -- no traceback, no output file written, no
simulation started.

The CLI is called in process (:func:`granchaos.cli.main`) with ``Simulation.__init__`` replaced
by a stand-in that raises: a case that got past the checks and started work fails loudly.  The
input files are placeholders (an empty file): the output checks come before any input is read.
"""
from __future__ import annotations

import os

import pytest

from granchaos.cli import main as cli_main


class WouldRun(BaseException):
    """Raised where the command would start simulating."""


SMALL_TOML = """\
[model]
n_mobile = 60
n_wall = 40
period = 36.0
[protocol]
onset_duration = 0.1
"""

# (argv, needle in the one error line); placeholders: T/ = the scratch directory, AFILE = an
# existing file, ADIR = an existing directory, INPUT = an existing (empty) input file, BINARY = a
# binary file, SMALL = a small config (onset record of 2500 steps)
CASES = {
    # snapshot: matplotlib's output
    "snapshot-under-a-file": (["snapshot", "INPUT", "--out", "AFILE/x.png"], "AFILE is a file, not a directory"),
    "snapshot-empty-out": (["snapshot", "INPUT", "--out", ""], "--out: empty path"),
    "snapshot-out-is-dir": (["snapshot", "INPUT", "--out", "T/d.png"], "is a directory"),
    "snapshot-no-suffix-dir": (["snapshot", "INPUT", "--out", "T/e"], "is a directory"),
    "snapshot-suffix": (["snapshot", "INPUT", "--out", "T/o.h5"], "'.h5' is not an image format"),
    "snapshot-dpi-1": (["snapshot", "INPUT", "--out", "T/o.png", "--dpi", "1"], "argument --dpi"),
    "snapshot-dpi-huge": (["snapshot", "INPUT", "--out", "T/o.png", "--dpi", "100000"], "argument --dpi"),
    # movie: ffmpeg's output
    "movie-under-a-file": (["movie", "INPUT", "--out", "AFILE/x.mp4"], "AFILE is a file, not a directory"),
    "movie-suffix-h5": (["movie", "INPUT", "--out", "T/o.h5"], "a movie needs the suffix"),
    "movie-suffix-png": (["movie", "INPUT", "--out", "T/o.png"], "a movie needs the suffix"),
    "movie-suffix-webm": (["movie", "INPUT", "--out", "T/o.webm"], "a movie needs the suffix"),
    "movie-no-suffix": (["movie", "INPUT", "--out", "T/o", "--codec", "lossless"], "(got none)"),
    "movie-empty-out": (["movie", "INPUT", "--out", ""], "--out: empty path"),
    "movie-out-is-dir": (["movie", "INPUT", "--out", "T/d.mp4", "--force"], "is a directory"),
    "movie-exists": (["movie", "INPUT", "--out", "T/old.mp4"], "exists; pass --force"),
    "movie-fps-inf": (["movie", "INPUT", "--out", "T/o.mp4", "--fps", "inf"], "argument --fps"),
    "movie-fps-tiny": (["movie", "INPUT", "--out", "T/o.mp4", "--fps", "1e-300"], "argument --fps"),
    "movie-fps-nan": (["movie", "INPUT", "--out", "T/o.mp4", "--fps", "nan"], "argument --fps"),
    "movie-dpi-1": (["movie", "INPUT", "--out", "T/o.mp4", "--dpi", "1"], "argument --dpi"),
    "movie-frame-too-wide": (["movie", "INPUT", "--out", "T/o.mp4", "--dpi", "1600", "--color",
                              "speed,lyapunov"], "more than the 16384 H.264 encodes"),
    # run / settle / export / finite: HDF5, GSD, LAMMPS outputs
    "run-under-a-file": (["run", "--out", "AFILE/x.h5"], "AFILE is a file, not a directory"),
    "run-out-is-dir": (["run", "--out", "ADIR", "--force"], "is a directory"),
    "run-empty-out": (["run", "--out", ""], "--out: empty path"),
    "run-trajectory-is-out": (["run", "--out", "T/o.h5", "--trajectory", "T/./o.h5"],
                              "--out and --trajectory name the same file"),
    "run-trajectory-under-a-file": (["run", "--out", "T/o.h5", "--trajectory", "AFILE/t.h5md"],
                                    "--trajectory"),
    "run-out-is-its-state": (["run", "--from-state", "INPUT", "--out", "INPUT", "--force"],
                             "--from-state and --out name the same file"),
    "run-trajectory-is-its-gsd": (["run", "--from-gsd", "T/t.gsd:0", "--out", "T/o.h5",
                                   "--trajectory", "T/t.gsd", "--force"],
                                  "--from-gsd and --trajectory name the same file"),
    "settle-out-is-its-config": (["settle", "--config", "SMALL", "--lammps-data", "SMALL",
                                  "--force"], "--config and --lammps-data name the same file"),
    "run-lammps-data-binary": (["run", "--from-lammps-data", "BINARY", "--out", "T/o.h5"],
                               "not a text file"),
    "settle-two-outputs-one-file": (["settle", "--out", "T/s.h5", "--lammps-data", "T/s.h5"],
                                    "--out and --lammps-data name the same file"),
    "settle-lammps-data-is-dir": (["settle", "--lammps-data", "ADIR", "--force"],
                                  "--lammps-data"),
    "export-under-a-file": (["export", "INPUT", "--format", "xyz", "--out", "AFILE/x.xyz"],
                            "AFILE is a file"),
    "export-out-is-dir": (["export", "INPUT", "--format", "xyz", "--out", "ADIR", "--force"],
                          "is a directory"),
    "export-onto-its-input": (["export", "INPUT", "--format", "gsd", "--out", "INPUT", "--force"],
                              "name the same file"),
    "finite-under-a-file": (["finite", "--config", "SMALL", "--out", "AFILE/x.h5"], "AFILE is a file"),
    "finite-every-huge": (["finite", "--config", "SMALL", "--out", "T/f.h5", "--every", "1" * 27],
                          "more steps than the onset record"),
    "finite-every-beyond-record": (["finite", "--config", "SMALL", "--out", "T/f.h5", "--every",
                                    "2501"], "more steps than the onset record"),
    "slurm-log-dir-is-a-file": (["ensemble", "pair", "--runs", "2", "--out", "T/e.h5", "--slurm",
                                 "--slurm-log-dir", "AFILE"], "--slurm-log-dir AFILE is a file"),
    "slurm-log-dir-under-a-file": (["ensemble", "onset", "--runs", "2", "--out", "T/e.h5",
                                    "--slurm", "--slurm-log-dir", "AFILE/logs"], "AFILE is a file"),
    "checksum-under-a-file": (["ensemble", "checksum", "INPUT", "--out", "AFILE/c.h5"], "AFILE is a file"),
    # analyses, studies, reports: output directories and markdown files
    "analyze-out-is-a-file": (["analyze", "INPUT", "--out", "AFILE"], "is a file; analyze writes a directory"),
    "analyze-under-a-file": (["analyze", "INPUT", "--out", "AFILE/sub"], "AFILE is a file"),
    "analyze-empty-out": (["analyze", "INPUT", "--out", ""], "--out: empty path"),
    "analyze-unknown-fit-window": (["analyze", "INPUT", "--out", "T/a", "--fit-window", "nosuch",
                                    "0", "1"], "--fit-window nosuch: no registered protocol"),
    "compare-out-is-a-file": (["study", "compare", "a=INPUT", "b=INPUT", "--out", "AFILE"], "is a file"),
    "compare-markdown-is-dir": (["study", "compare", "a=INPUT", "b=INPUT", "--out", "T/c", "--markdown",
                                 "ADIR"], "--markdown"),
    "compare-markdown-under-a-file": (["study", "compare", "a=INPUT", "b=INPUT", "--out", "T/c",
                                       "--markdown", "AFILE/x.md"], "AFILE is a file"),
    "compare-default-markdown-is-dir": (["study", "compare", "a=INPUT", "b=INPUT", "--out", "T/mdd"],
                                        "mdd.md is a directory"),
    "reproduction-out-is-a-file": (["study", "reproduction", "--reference", "INPUT", "--out", "AFILE"],
                                   "is a file"),
    "reproduction-markdown-is-dir": (["study", "reproduction", "--reference", "INPUT", "--out", "T/r",
                                      "--markdown", "ADIR"], "--markdown"),
    "reproduction-vbar-bin-inf": (["study", "reproduction", "--reference", "INPUT", "--out", "T/r",
                                   "--vbar-bin", "inf"], "--vbar-bin inf must be a finite"),
    "reproduction-vbar-until-inf": (["study", "reproduction", "--reference", "INPUT", "--out",
                                     "T/r", "--vbar-until", "inf"], "--vbar-until inf must be"),
    "reproduction-vbar-bin-tiny": (["study", "reproduction", "--reference", "INPUT", "--out",
                                    "T/r", "--vbar-bin", "1e-300"], "more than 10,000 bins"),
    "reproduction-vbar-bin-wider-than-range": (["study", "reproduction", "--reference", "INPUT",
                                                "--out", "T/r", "--vbar-bin", "10", "--vbar-until",
                                                "1"], "would have no bin"),
    "ensemble-workers-huge": (["ensemble", "pair", "--runs", "2", "--out", "T/e.h5", "--workers",
                               "1" * 20], "argument --workers"),
    "reproduce-workers-negative": (["reproduce", "--out", "T/rp", "--workers", "-1"],
                                   "argument --workers"),
    "events-workers-huge": (["events", "drum", "--runs", "3", "--out", "T/ev", "--workers", "2000"],
                            "argument --workers"),
    "sweep-workers-huge": (["sweep", "run", "INPUT", "--workers", "1" * 30], "argument --workers"),
    # --bin 1e308: steps_per_bin's int(round(bin / dt)) overflowed (found by the fuzz)
    "reproduce-bin-huge": (["reproduce", "--out", "T/rp", "--bin", "1e308"], "argument --bin"),
    "run-bin-huge": (["run", "--out", "T/o.h5", "--bin", "1e308"], "argument --bin"),
    "ensemble-bin-huge": (["ensemble", "pair", "--runs", "2", "--out", "T/e.h5", "--bin", "1e308"],
                          "argument --bin"),
    "ensemble-bin-command-huge": (["ensemble", "bin", "INPUT", "--out", "T/b.h5", "--bin",
                                   "1e307"], "argument --bin"),
    "events-bin-huge": (["events", "drum", "--runs", "3", "--out", "T/ev", "--bin", "1e308"],
                        "argument --bin"),
    "reproduce-under-a-file": (["reproduce", "--out", "AFILE/sub", "--runs", "1"], "AFILE is a file"),
    "events-out-is-a-file": (["events", "drum", "--runs", "3", "--out", "AFILE"], "is a file"),
    "events-bootstrap-huge": (["events", "drum", "--runs", "3", "--out", "T/ev", "--bootstrap",
                               "1" * 21], "--bootstrap"),
    "sweep-report-out-is-a-file": (["sweep", "report", "INPUT", "--out", "AFILE"], "is a file"),
    "sweep-report-markdown-is-dir": (["sweep", "report", "INPUT", "--out", "T/sw", "--markdown",
                                      "ADIR"], "--markdown"),
}


def _listing(root) -> set:
    return {(p, os.path.getsize(os.path.join(p, f)) if os.path.isfile(os.path.join(p, f)) else -1, f)
            for p, dirs, files in os.walk(root) for f in files + dirs}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_output_option_is_a_one_line_error(case, tmp_path, monkeypatch, capsys):
    from granchaos import simulation

    def would_run(self, *a, **k):
        raise WouldRun

    monkeypatch.setattr(simulation.Simulation, "__init__", would_run)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_bytes(b"a file, not a directory")
    (tmp_path / "adir").mkdir()
    (tmp_path / "d.png").mkdir()
    (tmp_path / "d.mp4").mkdir()
    (tmp_path / "e.png").mkdir()
    (tmp_path / "mdd.md").mkdir()
    (tmp_path / "old.mp4").write_bytes(b"an older movie")
    (tmp_path / "in.h5").write_bytes(b"")
    (tmp_path / "bin.data").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "small.toml").write_text(SMALL_TOML)
    names = {"AFILE": "afile", "ADIR": "adir", "INPUT": "in.h5", "BINARY": "bin.data",
             "SMALL": "small.toml", "T/": ""}
    argv, needle = CASES[case]

    def fill(a: str) -> str:
        for key, value in names.items():
            a = a.replace(key, value)
        return a

    argv, needle = [fill(a) for a in argv], fill(needle)
    before = _listing(tmp_path)
    try:
        rc = cli_main(argv)
    except SystemExit as exc:  # argparse's usage error: usage line, then "granchaos ...: error:"
        rc = exc.code
        err = capsys.readouterr().err
        assert ": error: " in err.strip().splitlines()[-1], err
    else:
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert rc == 2, (argv, rc, err)
    assert "Traceback" not in err
    assert needle in err.strip().splitlines()[-1], (needle, err)
    assert _listing(tmp_path) == before  # nothing written, nothing created
