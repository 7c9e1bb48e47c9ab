"""``summary.json``'s ``comparisons``, from the episodes' records alone (``episodes/NAME.json``).

For each cell — plant, scenario, path, evaluation, a learned controller with its model (the path
it was trained on, its protocol) — and each baseline run in the same place (nominal MPPI and every
observer): the pairs (the learned run at a condition from a training seed, the baseline's run at
that condition) over conditions × training seeds, and their paired ratio of mean position RMSEs
and its bootstrap interval (:func:`mjx_vehicle.statistics.paired_comparison`). Pure functions of
the records, so a reader recomputes every number from the folder.
"""

from __future__ import annotations

import numpy as np

from controllers.families.learned import residual_kind
from controllers.registry import NOMINAL
from experiments.configuration.config import plant_of
from experiments.study.vocabulary import FLOOR, evaluation_kind
from mjx_vehicle.statistics import paired_comparison

ERROR = "rmse_position"
"""The error every comparison is of (m)."""


def is_observer(controller: str) -> bool:
    """An observer baseline: ``dob-mppi``, another ``dob-*``, or any ``Xdob-*`` (the harmonic
    ``hdob-mppi``, its coupled twin ``kdob-mppi``, the steering-gain ``sdob-mppi``) — a
    controller without a learned model."""
    return residual_kind(controller) is None and controller.split("-")[0].endswith("dob")


def is_baseline(controller: str) -> bool:
    """What every learned controller is compared with: nominal MPPI and the observers."""
    return controller == NOMINAL or is_observer(controller)


def _at(record: dict) -> tuple:
    """A run's condition: its condition id and its seed (one of them would do; both are kept)."""
    return record["condition"], record["seed"]


def _cells(records: list[dict], subject) -> dict[tuple, list[dict]]:
    """The records ``subject`` accepts, by cell, in record order."""
    cells: dict[tuple, list[dict]] = {}
    for r in records:
        if subject(r):
            key = (r["plant"], r["scenario"], r["path"], r["evaluation"], r["controller"], r["trained_on"], r["model"])
            cells.setdefault(key, []).append(r)
    return cells


def _compare(runs: list[dict], baseline: dict[tuple, dict]) -> dict | None:
    """:func:`paired_comparison` of ``runs`` (one cell) against ``baseline`` (condition → its
    record), over the conditions both ran; None where they share none."""
    conditions = list(dict.fromkeys(_at(r) for r in runs if _at(r) in baseline))
    if not conditions:
        return None
    seeds = sorted({r["training_seed"] for r in runs}, key=lambda t: (t is None, t))
    errors, lost = np.full((len(conditions), len(seeds)), np.nan), np.zeros((len(conditions), len(seeds)), bool)
    for r in (r for r in runs if _at(r) in baseline):
        c, t = conditions.index(_at(r)), seeds.index(r["training_seed"])
        errors[c, t] = np.nan if r[ERROR] is None else r[ERROR]
        lost[c, t] = r["lost"]
    base = [baseline[c] for c in conditions]
    values = np.array([np.nan if b[ERROR] is None else b[ERROR] for b in base], float)
    result = paired_comparison(errors, lost, values, np.array([b["lost"] for b in base], bool))
    return {**result, "training_seeds": [t for t in seeds if t is not None]}


def against(records: list[dict], subject, baselines) -> list[dict]:
    """Every cell of ``subject`` against every controller ``baselines`` accepts that ran in its
    plant, scenario and path (nominal MPPI first), over the conditions they share."""
    runs_of: dict[tuple, dict[tuple, dict]] = {}
    for r in records:
        if baselines(r["controller"]):
            runs_of.setdefault((r["plant"], r["scenario"], r["path"], r["controller"]), {})[_at(r)] = r
    out = []
    for (plant, scenario, path, evaluation, controller, trained_on, model), runs in _cells(records, subject).items():
        names = sorted({b for (p, s, q, b) in runs_of if (p, s, q) == (plant, scenario, path)}, key=_order)
        for b in names:
            result = _compare(runs, runs_of[(plant, scenario, path, b)])
            if result is not None:
                head = {"plant": plant, "scenario": scenario, "path": path, "evaluation": evaluation}
                more = {"controller": controller, "baseline": b, "trained_on": trained_on, "model": model}
                out.append({**head, **more, **result})
    return out


def _order(controller: str) -> tuple:
    return controller != NOMINAL, controller


def comparisons(records: list[dict]) -> list[dict]:
    """``summary.json``'s ``comparisons``: each learned cell (a record with a ``training_seed``)
    against nominal MPPI and each observer. Each entry: ``plant``, ``scenario``, ``path``,
    ``evaluation``, ``controller``, ``baseline``, ``trained_on``, ``model``, ``n``, ``pairs``,
    ``conditions``, ``lost``, ``baseline_lost``, ``ratio``, ``ci`` and ``training_seeds``."""
    return against(records, lambda r: r["training_seed"] is not None, is_baseline)


def observer_comparisons(records: list[dict]) -> list[dict]:
    """Each observer's cells against nominal MPPI, alike (the map's observer lines)."""
    return against(records, lambda r: is_observer(r["controller"]), lambda c: c == NOMINAL)


def floor_comparisons(records: list[dict], floors: list[dict]) -> list[dict]:
    """``summary.json``'s ``floor_comparisons``: the exact model (``floors``, the floor runs'
    records: :class:`~experiments.study.vocabulary.Floor`) at each cell against nominal MPPI and
    each observer of ``records``, alike — the share of a baseline's error that MPPI makes itself,
    with nothing to mismatch, which no prediction model removes."""
    return against([*records, *floors], lambda r: r["controller"] == FLOOR, lambda c: c != FLOOR and is_baseline(c))


def floor_for(entry: dict, floors: list[dict], transfer_phases: bool) -> dict | None:
    """The exact model's comparison (``floors``: :func:`floor_comparisons`) against ``entry``'s
    baseline at ``entry``'s cell: a model run on another path (``other-path``) at the floor's
    ``unseen`` conditions with ``study.transfer_phases``, else at the paper's phase."""
    evaluation = entry["evaluation"]
    if evaluation == "other-path":
        evaluation = "unseen" if transfer_phases else "paper"
    for f in floors:
        if all(f[k] == entry[k] for k in ("plant", "scenario", "path", "baseline")) and f["evaluation"] == evaluation:
            return f
    return None


def find(entries: list[dict], key: str, **match) -> dict | None:
    """The entry of ``entries`` on the study's plant key ``key`` (``PLANT`` or ``PLANT@SCENARIO``)
    whose other fields equal ``match``."""
    plant, scenario = plant_of(key)
    for e in entries:
        if e["plant"] == plant and (not scenario or e["scenario"] == scenario):
            if all(e[k] == v for k, v in match.items()):
                return e
    return None


def paired_with(comparisons: list[dict], row: dict, baseline: str) -> dict | None:
    """The comparison of an aggregate row's learned cell (:func:`~experiments.study.report.aggregate.aggregate`)
    against ``baseline``."""
    match = {k: row[k] for k in ("path", "controller", "trained_on", "model")}
    evaluation = evaluation_kind(row["evaluation"], row["trained_on"], row["path"])
    return find(comparisons, row["plant"], evaluation=evaluation, baseline=baseline, **match)


def lost_most(c: dict) -> bool:
    """The compared controller was lost in more than half its runs: no verdict on it."""
    return 2 * c["lost"] > c["pairs"]


def baseline_lost_most(c: dict) -> bool:
    """The baseline was lost in more than half the conditions: no ratio (item 4's rule)."""
    return 2 * c["baseline_lost"] > c["conditions"]


def ratio_text(c: dict | None) -> str:
    """A comparison as a table cell: ``0.85 [0.80, 0.91]`` (and ``, lost k/n`` of the learned runs),
    ``baseline lost k/n`` where it has no ratio for that, ``—`` where there is none."""
    if c is None:
        return "—"
    lost = f", lost {c['lost']}/{c['pairs']}" if c["lost"] else ""
    if baseline_lost_most(c):
        return f"baseline lost {c['baseline_lost']}/{c['conditions']}"
    if c["ratio"] is None:
        return f"—{lost}"
    return f"{c['ratio']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}]{lost}"
