"""The conditions every unit of a study drives, and its role: ``choice`` — each training's D_rand,
D_task, held-out and acceptance laps (fit, early stopping, gate, acceptance), and the observer
tuning behind each plant's ``[observer]`` (``tune-observer`` at its seeds), each decomposition's
D_rand, fit laps and fit worlds — or ``evaluation`` (every episode the tables report, and each
decomposition's test laps and test worlds). A study whose evaluation condition is a choice condition,
outside the paper's protocol (its runs at the paper's realisation on ``paper_protocol`` plants),
is refused before anything runs (:func:`check`); ``summary.json`` lists them as ``conditions``."""

from __future__ import annotations

from experiments.analysis.decomposition import decomposition_laps
from experiments.analysis.observer_tuning import tuning_rows
from experiments.configuration.conditions import CHOICE, EVALUATION, PAPER_PROTOCOL, check_roles, role_rows
from experiments.learning.collect import training_laps
from experiments.study.vocabulary import PAPER, TRANSFER_MODEL, Plan


def episode_protocol(ep) -> str:
    """``paper`` for an episode at the paper's realisation on a ``paper_protocol`` plant (trained
    and tested at the paper's realisation: the one exception), else ``transfer``."""
    on_paper = ep.evaluation == PAPER and ep.config.study.on_paper_protocol(ep.plant)
    return PAPER_PROTOCOL if on_paper else TRANSFER_MODEL


def study_conditions(plan_: Plan) -> list[dict]:
    """``{unit, role, protocol, condition}`` of every unit of ``plan_`` (module docstring)."""
    rows: list[dict] = []
    for t in plan_.trainings.values():
        for part, configs in training_laps(t.config).items():
            rows += role_rows(f"train {t.key} {part}", CHOICE, t.protocol, configs)
    scenarios = {}
    for ep in plan_.episodes.values():
        scenarios.setdefault(ep.plant, (ep.config.plant.name, ep.config.scenario))
    for plant, scenario in scenarios.values():
        rows += tuning_rows(plant, scenario)
    for d in plan_.decompositions.values():
        for part, configs in decomposition_laps(d.config, *d.laps, seeds=d.seeds).items():
            role = EVALUATION if part.startswith("test") else CHOICE
            rows += role_rows(f"decomposition {d.name} {part}", role, TRANSFER_MODEL, configs)
    for ep in plan_.episodes.values():
        rows += role_rows(f"episode {ep.name}", EVALUATION, episode_protocol(ep), [ep.config])
    return rows


def check(plan_: Plan) -> None:
    """A UsageError (one line) when an evaluation condition of ``plan_`` is a choice condition,
    outside the paper's protocol."""
    check_roles(study_conditions(plan_))
