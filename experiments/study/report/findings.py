""" "Where ICODE-MPPI loses", computed from the numbers (never written by hand)."""

from __future__ import annotations

from collections import defaultdict

from controllers.families.learned import residual_kind
from experiments.configuration.config import Config
from experiments.study.report.aggregate import transfer_rows

SMOOTHNESS_LIMIT = 1.1  # a learned controller's steer-rate std above this × nominal's is reported


def where_icode_loses(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Findings computed from the numbers: per evaluation, how often the ICODE controllers beat
    nominal MPPI and the observer (both X and Y lower), then one row per cell in which an ICODE
    controller is not better than nominal MPPI or than the observer, fails, falls back to the
    nominal model on most steps, or steers more roughly than nominal MPPI."""
    icode = [t for t in transfer_rows(cfg, rows) if residual_kind(t["row"]["controller"]) == "icode"]
    if not icode:
        return ["No ICODE controller ran in this study."], []
    summary: dict[tuple, list[int]] = defaultdict(lambda: [0, 0, 0])
    losses = []
    for t in icode:
        r = t["row"]
        (nx, ny), (ox, oy) = t["vs_nominal"], t["vs_observer"]
        count = summary[(t["kind"], r["controller"])]
        count[0] += 1
        count[1] += nx is not None and max(nx, ny) < 1
        count[2] += ox is not None and max(ox, oy) < 1
        reasons = []
        if nx is not None and max(nx, ny) >= 1:
            reasons.append(f"X / Y {nx:.2f} / {ny:.2f} × nominal MPPI")
        if ox is not None and max(ox, oy) >= 1:
            reasons.append(f"X / Y {ox:.2f} / {oy:.2f} × dob-mppi (the observer learns nothing)")
        if r["failed"] or r["errors"]:
            reasons.append(
                f"{r['failed']} of {r['seeds']} episodes failed" + (f", {r['errors']} raised" if r["errors"] else "")
            )
        fb = r["fallback_fraction"]["mean"]
        if fb is not None and fb > 0.5:
            reasons.append(f"the guard used the nominal model on {fb:.0%} of steps")
        s = t["steer_vs_nominal"]
        if s is not None and s > SMOOTHNESS_LIMIT:
            reasons.append(f"steering-rate std {s:.2f} × nominal MPPI's")
        if reasons:
            losses.append([r["controller"], r["plant"], r["path"], f"{t['kind']}: {t['label']}", "; ".join(reasons)])
    lines = [
        f"{kind}, {controller}: better than nominal MPPI (X and Y) in {n_nom} of {n}, "
        f"better than the observer in {n_obs} of {n}."
        for (kind, controller), (n, n_nom, n_obs) in summary.items()
    ]
    return lines, losses


LOSS_HEAD = ["Method", "Plant", "Trajectory", "Evaluation", "Where it loses"]
