"""Rows of numbers from a study's episodes: mean and std over seeds (over training seeds, for a
learned controller of several) of every table metric per (plant, path, controller, evaluation,
trained_on, model), lost runs counted apart, and each learned controller's ratios of means against
nominal MPPI and the observer in the same evaluation (the paired ratios and their intervals:
:mod:`~experiments.study.report.comparisons`)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from controllers.families.learned import residual_kind
from controllers.registry import NOMINAL
from experiments.configuration.config import Config
from experiments.study.vocabulary import OBSERVER, PAPER, PAPER_MODEL, PHASES
from mjx_vehicle.metrics import lost

TABLE_METRICS = (
    ("rmse_x", "X error (m)"),
    ("rmse_y", "Y error (m)"),
    ("rmse_yaw", "Yaw error (rad)"),
    ("rmse_position", "Position RMSE (m)"),
    ("cross_track_rmse", "Cross-track RMSE (m)"),
    ("cross_track_max", "Cross-track max (m)"),
    ("steer_rate_std", "Steer-rate std (rad/s)"),
    ("accel_rate_std", "Accel-rate std (m/s³)"),
    ("fallback_fraction", "Fallback share"),
)


def stat(values: list) -> dict:
    """Mean and (population) std of the finite ``values``, and how many there were (``n``)."""
    v = np.array([np.nan if x is None else x for x in values], dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": len(v)}


def over_training_seeds(kept: list[tuple[int | None, dict]], key: str) -> dict:
    """``stat`` of ``key`` over training seeds: each training seed's mean over its runs (``kept``:
    (training seed, metrics) of the runs not lost), then their mean, std and number."""
    seeds = sorted({t for t, _ in kept}, key=str)
    per_seed = [stat([r.get(key) for t, r in kept if t == s])["mean"] for s in seeds]
    return stat(per_seed)


def aggregate(plan_, store) -> list[dict]:
    """One row per (plant, path, controller, evaluation, trained_on, model) in plan order: of every
    table metric the mean and std over the runs that are not lost (:func:`~mjx_vehicle.metrics.lost`:
    counted apart, never averaged in) — over the seeds, or for a learned controller of several
    training seeds over the training seeds (each one's mean over its seeds) — with the counts of
    seeds, training seeds, runs, failed, lost and errored runs."""
    groups: dict[tuple, list] = defaultdict(list)
    for name, ep in plan_.episodes.items():
        groups[ep.group].append(name)
    return [_row(group, names, plan_, store) for group, names in groups.items()]


def _row(group: tuple, names: list[str], plan_, store) -> dict:
    plant, path, controller, evaluation, trained_on, model = group
    episodes = [plan_.episodes[n] for n in names]
    runs = {n: store.metrics(n) for n in names}
    ok = {n: r for n, r in runs.items() if r is not None}
    gone = {n for n, r in ok.items() if lost(r, plan_.episodes[n].config.episode.max_deviation)}
    kept = [(plan_.episodes[n].training_seed, r) for n, r in ok.items() if n not in gone]
    training_seeds = sorted({e.training_seed for e in episodes if e.training_seed is not None})
    row = {
        "plant": plant,
        "path": path,
        "controller": controller,
        "evaluation": evaluation,
        "trained_on": trained_on,
        "model": model,
        "seeds": len({e.seed for e in episodes}),
        "training_seeds": training_seeds,
        "runs": len(names),
        "failed": sum(bool(r["failed"]) for r in ok.values()),
        "lost": len(gone),
        "errors": len(names) - len(ok),
        "episodes": names,
    }
    for key, _ in TABLE_METRICS:
        row[key] = over_training_seeds(kept, key) if len(training_seeds) > 1 else stat([r.get(key) for _, r in kept])
    return row


def evaluation_label(row: dict) -> str:
    """How a row's evaluation reads in the tables."""
    if row["evaluation"] == PHASES:
        label = f"{row['seeds']} unseen condition{'s' if row['seeds'] > 1 else ''}"
        return label + (", the paper's model" if row.get("model") == PAPER_MODEL else "")
    if row["evaluation"] == PAPER and row["trained_on"] and row["trained_on"] != row["path"]:
        return f"model from {row['trained_on']}"
    if row["evaluation"] == PAPER:
        return "paper's realisation"
    return row["evaluation"].partition(":")[2]


def find_row(rows: list[dict], **match) -> dict | None:
    for r in rows:
        if all(r[k] == v for k, v in match.items()):
            return r
    return None


def ratio(a: dict, b: dict | None, key: str) -> float | None:
    if b is None or a[key]["mean"] is None or b[key]["mean"] in (None, 0.0):
        return None
    return a[key]["mean"] / b[key]["mean"]


def transfer_rows(cfg: Config, rows: list[dict]) -> list[dict]:
    """Each learned controller under each evaluation with its X and Y RMSE ratios against nominal
    MPPI and against the observer (``dob-mppi``) in the same evaluation on the same plant and path."""
    out = []
    for r in rows:
        if residual_kind(r["controller"]) is None:
            continue
        evaluation = r["evaluation"]
        base = {"plant": r["plant"], "path": r["path"], "evaluation": evaluation, "trained_on": "", "model": ""}
        nominal = find_row(rows, controller=NOMINAL, **base)
        observer = find_row(rows, controller=OBSERVER, **base)
        if r["trained_on"] != r["path"]:  # at the paper's phase, or (transfer_phases) at unseen ones
            kind = "(c) path not trained on"
        elif evaluation == PAPER and r["model"] == PAPER_MODEL:
            kind = "(a) trained and tested at the paper's realisation"
        elif evaluation == PAPER:
            kind = "(a′) the paper's realisation, transfer model"
        elif evaluation == PHASES and r["model"] == PAPER_MODEL:
            kind = "(b′) the paper's model, unseen conditions"
        elif evaluation == PHASES:
            kind = "(b) unseen conditions"
        else:
            kind = "(d) plant variant"
        out.append(
            {
                "row": r,
                "kind": kind,
                "label": evaluation_label(r),
                "vs_nominal": (ratio(r, nominal, "rmse_x"), ratio(r, nominal, "rmse_y")),
                "vs_observer": (ratio(r, observer, "rmse_x"), ratio(r, observer, "rmse_y")),
                "steer_vs_nominal": ratio(r, nominal, "steer_rate_std"),
                "nominal_lost": nominal["lost"] if nominal else None,
                "observer_lost": observer["lost"] if observer else None,
            }
        )
    order = {
        "(a) trained and tested at the paper's realisation": 0,
        "(a′) the paper's realisation, transfer model": 1,
        "(b) unseen conditions": 1,
        "(b′) the paper's model, unseen conditions": 2,
        "(c) path not trained on": 3,
        "(d) plant variant": 4,
    }
    return sorted(out, key=lambda t: (t["row"]["plant"], order[t["kind"]], t["row"]["controller"]))
