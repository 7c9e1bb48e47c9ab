"""The learned controller a study recommends per plant and scenario, chosen on choice laps only.

The rule, fixed before any evaluation episode is read: among the learned controllers of the study
that a training's acceptance test drives (``KIND-mppi`` against nominal MPPI, and with
``collection.accept_observed`` ``KIND-dob-mppi`` against ``dob-mppi``), the one whose accepted
setting has the lowest mean position RMSE on the acceptance laps, over every transfer-protocol
training of that plant and scenario (each path, each training seed) that measured both; a tie, or
no training that measured both, goes to ``KIND-mppi``, the paper's method. The acceptance laps
are choice conditions (``summary.json`` ``conditions``); nothing here reads an episode.
"""

from __future__ import annotations

from controllers.families.learned import learned_name, observed_name
from experiments.study.vocabulary import TRANSFER_MODEL

RULE = (
    "the learned controller with the lowest mean position RMSE on the trainings' acceptance laps (choice "
    "conditions), over the transfer trainings of the plant and scenario that measured every candidate; "
    "a tie or no such training: KIND-mppi"
)


def accepted_rmse(report: dict, controller: str) -> float | None:
    """The acceptance laps' mean position RMSE of ``controller`` at the setting the test kept, from
    a ``training.json`` (None where the test did not drive it)."""
    acceptance = report.get("acceptance") or {}
    kind = report.get("kind", "")
    tests = {learned_name(kind): acceptance, observed_name(kind): acceptance.get("observed")}
    test = tests.get(controller)
    if not test or not test.get("tries"):
        return None
    return float(test["tries"][-1]["rmse_position"])


def recommendations(study, plan_, store) -> tuple[dict[str, str], dict[str, dict]]:
    """``({plant key: controller}, {plant key: what chose it})`` for every plant of the study (its
    ``[study]``, ``study``) with a transfer training; the candidates are the learned controllers
    that run on that plant."""
    chosen, basis = {}, {}
    by_plant: dict[str, list[dict]] = {}
    for key, training in plan_.trainings.items():
        report = store.training(key)
        if training.protocol == TRANSFER_MODEL and report is not None:
            by_plant.setdefault(training.plant, []).append(report)
    for plant, reports in by_plant.items():
        kind = reports[0].get("kind", "")
        own = (learned_name(kind), observed_name(kind))
        candidates = [c for c in own if c in study.controllers and study.runs(c, plant)] or [learned_name(kind)]
        rows = [[accepted_rmse(r, c) for c in candidates] for r in reports]
        both = [row for row in rows if all(v is not None for v in row)]
        means = {c: sum(row[i] for row in both) / len(both) for i, c in enumerate(candidates)} if both else {}
        best = min(means, key=lambda c: (means[c], c != learned_name(kind))) if means else learned_name(kind)
        chosen[plant] = best
        basis[plant] = {"rule": RULE, "trainings": len(both), "mean_rmse_position": means}
    return chosen, basis
