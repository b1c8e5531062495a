"""The finite-perturbation study: two-trajectory growth rates against the tangent lambda on the
same runs (issue 26 item 3; docs/finite-perturbations.md).

From a runs file (:mod:`granchaos.formats.finite_runs`), for each record, interval length n and
separation eps, paired over runs (the same trajectory gives both rates):

* window differences lambda_eps - lambda_tangent over all mobile disks (``lam_eps`` against
  ``lam_tangent_all``, the exact eps -> 0 limit) and with the paper's rattler exclusion
  (``lam_eps_nr`` against the record lambda ``lam_tangent``), each the mean over runs of each
  run's window-mean difference with its standard error;
* the sign change of the run-averaged series by the record's linear fit (Section III), for the
  tangent and for each eps, and their paired difference with a bootstrap error over runs
  (:func:`granchaos.study_blocks.paired_difference`), beside the paper's root.

Pure computation on arrays (SI: s, 1/s); the study script writes the tables.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .formats.finite_runs import read_many
from .protocols import get_protocol
from .report import PAPER
from .study_blocks import mean_se, paired_difference

WINDOW_S = 5.0
"""Width [s] of the consecutive windows of the difference tables (plus the record's fit window)."""

PAPER_ROOT_S = {"onset": PAPER["onset_sign_change_s"], "decay": PAPER["decay_sign_change_s"]}
"""The paper's sign change (value, error) [s] of the records of these roles."""


def record_windows(duration_s: float, fit: tuple[float, float],
                   window_s: float = WINDOW_S) -> list[tuple[float, float]]:
    """Consecutive windows of window_s seconds over [0, duration_s), then the fit window."""
    edges = np.arange(0.0, duration_s + 1e-9 * window_s, window_s)
    out = [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]
    return out + [tuple(float(x) for x in fit)]


def _records_with_fits(paths, fits: dict | None):
    """(root attrs, protocol, [(record name, {n: FiniteRecord}, fit window (t0, t1) [s], its
    RecordSpec)]) of the runs files read together, in the protocol's record order; the fit
    window is fits[name] if given, else the protocol's; a record without one is left out (it
    has no sign change to compare)."""
    attrs, runs = read_many([paths] if isinstance(paths, (str, Path)) else paths)
    protocol = get_protocol(str(attrs["protocol"]))
    records = []
    for name in (r for r in protocol.record_names if r in runs):
        spec = protocol.record(name)
        fit = (fits or {}).get(name) or (spec.fit.default if spec.fit is not None else None)
        if fit is not None:
            records.append((name, runs[name], fit, spec))
    return attrs, protocol, records


def finite_summary(paths, n_boot: int = 1000, seed: int = 0, window_s: float = WINDOW_S,
                   fits: dict | None = None) -> dict:
    """The study's numbers from a runs file, or several of one study read together
    (:func:`~granchaos.formats.finite_runs.read_many`): {runs, epsilons, bin_s, protocol, records: {record:
    {fit_window_s, paper_root_s, windows_s, every: {n: {tangent, nr, tangent_means,
    record_means}}}}}, where tangent and nr are lists over eps of
    :func:`~granchaos.study_blocks.paired_difference` results (base: the tangent series;
    other: lambda_eps), each with its ``epsilon``, and the means are the tangent's window means
    [1/s] (all mobile disks; the record lambda).  Windows of window_s [s] over each record, then
    its fit window: the protocol's (Section III) unless fits {record: (t0, t1) [s]} sets it."""
    attrs, protocol, records = _records_with_fits(paths, fits)
    out = {"runs": int(attrs["runs"].size), "run_indices": attrs["runs"].tolist(),
           "bin_s": float(attrs["bin"]), "protocol": protocol.name, "records": {}}
    for name, by_n, fit, spec in records:
        some = next(iter(by_n.values()))
        duration = float(some.t[-1] + 0.5 * out["bin_s"]) if some.t.size else 0.0
        windows = record_windows(duration, fit, window_s)
        rec_out = {"fit_window_s": list(fit), "windows_s": [list(w) for w in windows],
                   "paper_root_s": PAPER_ROOT_S.get(spec.role), "every": {}}
        for n, rec in sorted(by_n.items()):
            out["epsilons"] = rec.epsilons.tolist()
            rows = {"tangent": [], "nr": []}
            for q, eps in enumerate(rec.epsilons):
                for key, base, other in (("tangent", rec.lam_tangent_all, rec.lam_eps[:, q]),
                                         ("nr", rec.lam_tangent, rec.lam_eps_nr[:, q])):
                    d = paired_difference(rec.t, base, other, windows, fit, n_boot, seed)
                    rows[key].append({"epsilon": float(eps), **d})
            rows["tangent_means"] = [_window_mean(rec.t, rec.lam_tangent_all, w) for w in windows]
            rows["record_means"] = [_window_mean(rec.t, rec.lam_tangent, w) for w in windows]
            rec_out["every"][int(n)] = rows
        out["records"][name] = rec_out
    return out


def epsilon_law(paths, fits: dict | None = None) -> dict:
    """How λ_ε − λ_tangent over each record's fit window depends on ε, with errors over runs:
    for each run r the fit-window means Δ_r(ε) = mean over the window of
    (``lam_eps`` − ``lam_tangent_all``) at each ε, and the least-squares line
    Δ_r(ε) = a_r + b_r (log10 ε − mean log10 ε) over the ε of the file; the mean over runs of
    a_r (the ε-averaged offset [1/s]) and of b_r (the change per decade of ε [1/s]), each with
    its standard error.  Fitting each run and averaging the fits keeps the errors honest: the
    ε of one run share its trajectory, so their Δ are correlated.  Returns {record: {n:
    {offset: {value, err}, per_decade: {value, err}, runs, fit_window_s}}}; the fit windows are
    the protocol's unless fits {record: (t0, t1) [s]} sets them."""
    from .reproduce import run_window_means

    _, _, records = _records_with_fits(paths, fits)
    out = {}
    for name, by_n, fit, _ in records:
        out[name] = {}
        for n, rec in sorted(by_n.items()):
            x = np.log10(np.asarray(rec.epsilons, dtype=float))
            x = x - x.mean()
            deltas = np.stack([run_window_means(rec.t, rec.lam_eps[:, q] - rec.lam_tangent_all, fit)
                               for q in range(x.size)], axis=1)  # (R, E)
            ok = np.all(np.isfinite(deltas), axis=1)
            a = deltas[ok].mean(axis=1)
            b = deltas[ok] @ x / (x @ x) if x.size > 1 else np.full(a.shape, np.nan)
            out[name][int(n)] = {"offset": mean_se(a), "per_decade": mean_se(b),
                                 "runs": int(ok.sum()), "fit_window_s": list(fit)}
    return out


def _window_mean(t, blocks, window) -> float:
    """Mean over runs of the run-averaged blocks with centres in [t0, t1) [1/s]."""
    from .reproduce import run_window_means

    m = run_window_means(t, blocks, window)
    m = m[np.isfinite(m)]
    return float(m.mean()) if m.size else float("nan")
