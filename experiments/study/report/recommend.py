"""The learned controller a study recommends per plant and scenario, chosen on choice laps only.

The rule, fixed before any evaluation episode is read: among the learned controllers of the study
that a training's acceptance test drives (``KIND-mppi`` against nominal MPPI, and with
``collection.accept_observed`` ``KIND-dob-mppi`` and ``KIND-adapt-mppi`` against ``dob-mppi``; a
controller that no training's test drove is no candidate), the one whose accepted
setting has the lowest mean position RMSE on the acceptance laps, over the transfer-protocol
trainings of that plant and scenario (each path, each training seed) of its residual kind that
measured all of that kind's candidates; a tie, or no such training, goes to ``icode-mppi``, the
paper's method (or the first kind's ``KIND-mppi`` in a study without it). The acceptance laps
are choice conditions (``summary.json`` ``conditions``); nothing here reads an episode.
"""

from __future__ import annotations

import json

from controllers.families.learned import adapted_name, learned_name, observed_name, residual_kind
from experiments.study.vocabulary import TRANSFER_MODEL
from mjx_vehicle.io import atomic_write_text, json_dumps

RULE = (
    "the learned controller with the lowest mean position RMSE on the trainings' acceptance laps (choice "
    "conditions), each residual kind over its transfer trainings of the plant and scenario that measured "
    "all of its candidates; a tie or no such training: icode-mppi (the paper's method)"
)


def accepted_rmse(report: dict, controller: str) -> float | None:
    """The acceptance laps' mean position RMSE of ``controller`` at the setting the test kept, from
    a ``training.json`` (None where the test did not drive it)."""
    acceptance = report.get("acceptance") or {}
    kind = report.get("kind", "")
    tests = {
        learned_name(kind): acceptance,
        observed_name(kind): acceptance.get("observed"),
        adapted_name(kind): acceptance.get("adapted"),
    }
    test = tests.get(controller)
    if not test or not test.get("tries"):
        return None
    return float(test["tries"][-1]["rmse_position"])


def recommendations(study, plan_, store) -> tuple[dict[str, str], dict[str, dict]]:
    """``({plant key: controller}, {plant key: what chose it})`` for every plant of the study (its
    ``[study]``, ``study``) with a transfer training; the candidates are the learned controllers
    that run on that plant, each residual kind's judged over its own trainings (those that drove
    all of that kind's candidates: the same acceptance laps, which the training seed draws)."""
    chosen, basis = {}, {}
    by_plant: dict[str, dict[str, list[dict]]] = {}
    for key, training in plan_.trainings.items():
        report = store.training(key)
        if training.protocol == TRANSFER_MODEL and report is not None:
            by_plant.setdefault(training.plant, {}).setdefault(training.kind, []).append(report)
    for plant, kinds in by_plant.items():
        means, counted = {}, {}
        for kind, reports in kinds.items():
            own = (learned_name(kind), observed_name(kind), adapted_name(kind))
            measured = [c for c in own if any(accepted_rmse(r, c) is not None for r in reports)]
            candidates = [c for c in measured if c in study.controllers and study.runs(c, plant)]
            rows = [[accepted_rmse(r, c) for c in candidates] for r in reports]
            full = [row for row in rows if row and all(v is not None for v in row)]
            counted[kind] = len(full)
            means |= {c: sum(row[i] for row in full) / len(full) for i, c in enumerate(candidates)} if full else {}
        first = learned_name(next(iter(kinds)))
        paper = learned_name("icode") if learned_name("icode") in study.controllers else first
        best = min(means, key=lambda c: (means[c], c != paper)) if means else paper
        chosen[plant] = best
        trainings = counted[residual_kind(best)] if means else 0
        basis[plant] = {"rule": RULE, "trainings": trainings, "mean_rmse_position": means}
    return chosen, basis


FILE = "recommendation.json"


def _read(path) -> dict:
    """``recommendation.json``'s record; {} where it is missing or damaged (not a JSON object): a
    resumed study then writes it anew, with the episodes done by then."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def write_recommendation(study, plan_, store) -> None:
    """Write ``recommendation.json`` in the study folder: the recommendation as it stands once the
    trainings are done, and how many evaluation episodes had run by then (0 in a fresh study: the
    scheduler starts none before this is written). A file that a resumed study finds is kept where
    it still says the same; otherwise it is rewritten, and says how many episodes it came after."""
    chosen, basis = recommendations(study, plan_, store)
    fresh = json.loads(json_dumps({"recommended": chosen, "recommendation": basis}))  # as the file holds it
    path = store.out / FILE
    old = _read(path)
    if {k: old.get(k) for k in fresh} == fresh:
        return
    episodes_done = sum(store.done("episode", name) for name in plan_.episodes)
    atomic_write_text(path, json_dumps(fresh | {"episodes_done": episodes_done, "episodes": len(plan_.episodes)}))


def written_before(study, plan_, store, chosen: dict) -> dict:
    """What ``summary.json`` says of the recommendation's record: whether it was written before any
    evaluation episode ran, and whether it equals ``chosen``, the recommendation recomputed now."""
    record = _read(store.out / FILE)
    if not record:
        return {"written": False, "before_evaluation": False, "same": False}
    done = record.get("episodes_done")
    episodes_done = done if isinstance(done, int) and not isinstance(done, bool) else -1
    return {
        "written": True,
        "before_evaluation": episodes_done == 0,
        "episodes_done": episodes_done,
        "same": record.get("recommended") == chosen,
    }
