"""The rules by which `granchaos study reproduction` judges a number, and the verdict
paragraphs of its page.

Owns the thresholds (`AGREE_SIGMAS`, `RESOLVED_FRACTION`, `LAG_SIGMAS`), whether a fitted root
[s] lies in its fit window (`root_in_window`), the verdict of one number against the paper's
(`verdict`: 'agrees within 2σ', 'differs' or 'not resolved at this N', with z = (ours -
paper)/hypot(err, paper_err)), the table row that carries it (`_row`), the verdict on
Spearman's rho (`_monotonic_verdict`) and the paragraphs generated from the table
(`verdict_paragraphs`, `fmt`).
"""
from __future__ import annotations

import math

from .text_format import value_err


AGREE_SIGMAS = 2.0
"""|ours - paper| / sigma at or below which a number 'agrees within 2 sigma'."""


RESOLVED_FRACTION = 0.1
"""A number is 'not resolved at this N' when its fit fails, it has no error, or its error exceeds
this fraction of the paper's value (an agreement within 2 sigma then says little)."""


LAG_SIGMAS = 2.0
"""A lag counts as resolved (positive or negative) when |lag| / err >= LAG_SIGMAS, and a fitted
root as inside its fit window when within LAG_SIGMAS of its error (:func:`root_in_window`)."""


def root_in_window(root: float | None, err: float | None, window) -> bool:
    """Whether a fitted root [s] lies in the fit window (t0, t1) [s] within LAG_SIGMAS of its
    error: a root farther out is an extrapolation of a line that does not cross zero there."""
    if root is None:
        return False
    margin = LAG_SIGMAS * err if err is not None and math.isfinite(err) else 0.0
    return window[0] - margin <= root <= window[1] + margin


OUTSIDE_WINDOW = (f"the fitted line's root lies outside its fit window by more than {LAG_SIGMAS:g} "
                  "of its errors: an extrapolation, not a sign change of λ̄ in the window")


def verdict(ours, err, paper, paper_err, reason=None, in_window: bool = True
            ) -> tuple[str, float | None]:
    """('agrees within 2σ' | 'differs' | 'not resolved at this N', z) for one number; a sign
    change whose root lies outside its fit window (in_window False) is not resolved."""
    if ours is None or err is None or not math.isfinite(err):
        return "not resolved at this N", None
    sigma = math.hypot(err, paper_err or 0.0)
    z = (ours - paper) / sigma if sigma > 0 else None
    if not in_window or err > RESOLVED_FRACTION * abs(paper):
        return "not resolved at this N", z
    if z is not None and abs(z) <= AGREE_SIGMAS:
        return "agrees within 2σ", z
    return "differs", z


def _row(quantity, key, unit, ours, err, paper, paper_err, runs, source, reason=None,
         fit_window=None) -> dict:
    """One table row; fit_window (t0, t1) [s] for a sign change: a root outside it (beyond
    LAG_SIGMAS of its error) is 'not resolved', with the reason."""
    in_window = fit_window is None or ours is None or root_in_window(ours, err, fit_window)
    v, z = verdict(ours, err, paper, paper_err, in_window=in_window)
    if not in_window:
        reason = OUTSIDE_WINDOW
    return {"quantity": quantity, "key": key, "unit": unit, "ours": ours, "ours_err": err,
            "paper": paper, "paper_err": paper_err, "runs": runs, "z": z, "verdict": v,
            "source": source, "reason": reason, "in_fit_window": in_window}


def _monotonic_verdict(rho, err) -> str:
    """The paper says 'monotonic' (no number): rho - 2 err >= MONOTONIC_RHO agrees."""
    from .report import MONOTONIC_RHO

    if rho is None or err is None:
        return "not resolved at this N"
    if rho - AGREE_SIGMAS * err >= MONOTONIC_RHO:
        return f"agrees (monotonic: ρ − 2σ ≥ {MONOTONIC_RHO})"
    # The noise of a run average scrambles the ranks, biasing rho towards 0 at small N, so a
    # rho below the threshold is no evidence against monotonicity: watch it grow with N.
    return "not resolved at this N"


fmt = value_err
"""'value ± err' (:func:`granchaos.text_format.value_err`), the name study pages use."""


def verdict_paragraphs(s: dict) -> list[str]:
    """One paragraph per paper number, generated from the table (and the variants)."""
    out = []
    n = s["reference"]["runs"]
    for r in s["table"]:
        if r["key"].startswith("variant_"):
            continue
        ours = fmt(r["ours"], r["ours_err"])
        if r["paper"] is None:
            text = (f"**{r['quantity']}**: granchaos gives ρ = {ours} from {n} runs; the paper states "
                    f"a monotonic dependence without a number. Verdict: {r['verdict']}.")
        else:
            paper = fmt(r["paper"], r["paper_err"])
            z = "—" if r["z"] is None else f"{r['z']:.2g}"
            why = ""
            if r["verdict"].startswith("not resolved"):
                why = (f" (no estimate: {r['reason'] or 'the fit or the bootstrap failed'})"
                       if r["ours"] is None or r["ours_err"] is None
                       else f" ({OUTSIDE_WINDOW})" if not r.get("in_fit_window", True)
                       else f" (the error exceeds {RESOLVED_FRACTION:g} of the paper's value)")
            unit = f" {r['unit']}" if r["ours"] is not None else ""
            text = (f"**{r['quantity']}**: granchaos {ours}{unit} from {n} runs against the paper's "
                    f"{paper} {r['unit']} (70,000 runs); (ours − paper)/σ = {z}. Verdict: {r['verdict']}{why}.")
        if r["key"] == "onset_sign_change" and s["variants"]:
            moved = [v for v in s["variants"] if v["difference_from_reference"]
                     and v["difference_from_reference"]["z"] is not None
                     and v["difference_from_reference"].get("comparable", True)
                     and abs(v["difference_from_reference"]["z"]) > AGREE_SIGMAS]
            text += (" Variants that move it by more than 2σ from the default: "
                     + (", ".join(f"{v['name']} ({fmt(v['difference_from_reference']['value'], v['difference_from_reference']['err'])} s)"
                                  for v in moved) if moved else "none") + ".")
        out.append(text)
    return out
