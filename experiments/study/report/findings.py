""" "Where ICODE-MPPI loses", computed from the numbers (never written by hand)."""

from __future__ import annotations

from collections import defaultdict

from controllers.families.learned import residual_kind
from controllers.registry import NOMINAL
from experiments.configuration.config import Config
from experiments.study.report.aggregate import transfer_rows
from experiments.study.report.comparisons import baseline_lost_most, lost_most, paired_with
from experiments.study.vocabulary import OBSERVER
from mjx_vehicle.statistics import verdict

SMOOTHNESS_LIMIT = 1.1  # a learned controller's steer-rate std above this × nominal's is reported


def where_icode_loses(cfg: Config, rows: list[dict], comparisons: list[dict] | None = None):
    """Findings computed from the numbers: per plant and evaluation, in how many cells the ICODE
    controllers are better or worse than nominal MPPI and than each observer — the paired position
    ratio's 95% interval (``comparisons``) below or above 1; nothing else is called better or worse;
    a baseline's count is over the cells it ran in — then one row per cell in which an ICODE
    controller is not shown better than nominal MPPI or than an observer, loses runs, falls back to
    the nominal model on most steps, or steers more roughly than nominal MPPI. Returns (lines, rows
    of :data:`LOSS_HEAD`)."""
    comparisons = comparisons or []
    icode = [t for t in transfer_rows(cfg, rows) if residual_kind(t["row"]["controller"]) == "icode"]
    if not icode:
        return ["No ICODE controller ran in this study."], []
    observers = sorted({c["baseline"] for c in comparisons} - {NOMINAL}, key=lambda b: (b != OBSERVER, b))
    summary: dict[tuple, dict] = defaultdict(lambda: defaultdict(int))
    losses = []
    for t in icode:
        r = t["row"]
        count = summary[(r["plant"], t["kind"], r["controller"])]
        reasons = []
        for baseline in (NOMINAL, *observers):
            c = paired_with(comparisons, r, baseline)
            said = verdict(c["ci"] if c and not lost_most(c) else None)  # lost in more than half: no verdict
            if c is not None:
                count[baseline, "cells"] += 1
                count[baseline, said] += 1
            reason = _reason(
                c, said, "nominal MPPI" if baseline == NOMINAL else f"{baseline} (the observer learns nothing)"
            )
            reasons += [reason] if reason else []
        if r["lost"] or r["errors"]:
            reasons.append(f"{r['lost']} of {r['runs']} runs lost" + (f", {r['errors']} raised" if r["errors"] else ""))
        fb = r["fallback_fraction"]["mean"]
        if fb is not None and fb > 0.5:
            reasons.append(f"the guard used the nominal model on {fb:.0%} of steps")
        steer = t["steer_vs_nominal"]
        if steer is not None and steer > SMOOTHNESS_LIMIT:
            reasons.append(f"steering-rate std {steer:.2f} × nominal MPPI's")
        if reasons:
            losses.append([r["controller"], r["plant"], r["path"], f"{t['kind']}: {t['label']}", "; ".join(reasons)])
    return [_count_line(key, n, observers) for key, n in summary.items()], losses


def _count_line(key: tuple, n: dict, observers: list[str]) -> str:
    """One plant's, evaluation's and controller's cells better and worse than each baseline it ran beside."""
    plant, kind, controller = key
    parts = []
    for baseline in (NOMINAL, *observers):
        if n[baseline, "cells"]:
            name = "nominal MPPI" if baseline == NOMINAL else baseline
            parts.append(f"better than {name} in {n[baseline, 'better']} of {n[baseline, 'cells']}, "
                         f"worse in {n[baseline, 'worse']}")  # fmt: skip
    if not any(n[b, "cells"] for b in observers):
        parts.append("no observer ran beside it")
    return (f"{plant}, {kind}, {controller}: " + "; ".join(parts)
            + " (the paired position ratio's 95% interval below or above 1; the rest undecided).")  # fmt: skip


def _reason(c: dict | None, said: str, name: str) -> str:
    """Why a cell is not shown better than a baseline (``""`` where it is, or where nothing can be said)."""
    if c is None or said == "better":
        return ""
    if c["ratio"] is None and baseline_lost_most(c):
        return ""  # the baseline lost most conditions: no ratio, and not a loss of the learned controller
    if c["ratio"] is None:
        return f"no ratio against {name}: every pair had a lost run"
    if lost_most(c):
        return f"no verdict against {name}: lost in {c['lost']} of {c['pairs']} runs"
    interval = f"position {c['ratio']:.2f}× [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}]"
    if said == "worse":
        return f"worse than {name}: {interval}"
    return f"not distinguishable from {name}: {interval}, the interval contains 1"


LOSS_HEAD = ["Method", "Plant", "Trajectory", "Evaluation", "Where it loses"]
