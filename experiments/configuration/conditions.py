"""The condition of an episode config (:mod:`mjx_vehicle.conditions`: everything random in it), the
roles of the units that drive conditions (``choice`` or ``evaluation``) and the rule between them:
no evaluation condition is a choice condition, outside the paper's protocol.

A condition is scoped by its plant and scenario (``PLANT@SCENARIO``): the same random draw on
another plant is another task. Its id is that scope and a hash of its random elements
(:func:`~mjx_vehicle.conditions.elements_id`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path as FilePath

from experiments.configuration.config import PRESET_DIR, Config
from experiments.configuration.study import StudyConfig
from mjx_vehicle.conditions import PAPER_REALISATION, elements_id
from mjx_vehicle.errors import UsageError

CHOICE, EVALUATION = "choice", "evaluation"
"""The roles: a unit whose results chose something (training, early stopping, the gate, the
acceptance test, any tuning or default), or one whose results are reported."""

PAPER_PROTOCOL = "paper"
"""The protocol of the one labelled exception (:data:`~mjx_vehicle.conditions.PAPER_REALISATION`)."""

__all__ = ["CHOICE", "EVALUATION", "PAPER_PROTOCOL", "PAPER_REALISATION", "Condition", "condition_id", "condition_of"]


def realized_options(cfg: Config):
    """The plant's options for an episode of ``cfg``: realised for ``cfg.seed`` (the options'
    ``realize(seed)``, e.g. the MuJoCo car's hills) where ``condition.draw``, else as configured."""
    options = cfg.plant.options
    if cfg.condition.draw and hasattr(options, "realize"):
        options = options.realize(cfg.seed)
    return options


@dataclass(frozen=True)
class Condition:
    """The random elements of one episode: ``phase`` (δ(t)'s realised phases, rad, where δ(t) is
    on), the plant's own (``terrain``: the hills' realisation seed, or "fixed") and ``start`` (the
    start offset: lateral m, longitudinal m, heading rad, speed m/s, where it is drawn), scoped
    by ``PLANT@SCENARIO``."""

    scope: str
    elements: dict

    @property
    def id(self) -> str:
        """``PLANT@SCENARIO:HASH`` (``…:none`` when nothing in it is random)."""
        return f"{self.scope}:{elements_id(self.elements)}"

    def as_dict(self) -> dict:
        return {"id": self.id, "scope": self.scope, **self.elements}


def condition_of(cfg: Config) -> Condition:
    """The condition an episode of ``cfg`` runs under (what :func:`experiments.runner.build_world`
    realises for ``cfg.seed``), without building anything."""
    elements: dict = {}
    if cfg.disturbance.enabled:
        elements["phase"] = [float(p) for p in cfg.disturbance.realize(cfg.seed).phase]
    options = realized_options(cfg)
    if hasattr(options, "condition"):
        elements.update(options.condition())
    start = cfg.condition.start_offset(cfg.seed)
    if start.any():
        elements["start"] = [float(v) for v in start]
    return Condition(f"{cfg.plant.name}@{cfg.scenario}" if cfg.scenario else cfg.plant.name, elements)


def condition_id(cfg: Config) -> str:
    """The id of the condition an episode of ``cfg`` runs under (:func:`condition_of`): what
    ``episodes/NAME.json``'s ``condition`` and ``summary.json``'s ``conditions`` hold. Where the
    plant draws nothing from the seed (the paper's realisation) the seeds share one condition and
    differ only in MPPI's noise: a comparison pairs runs by condition and seed."""
    return condition_of(cfg).id


def role_rows(unit: str, role: str, protocol: str, configs: Iterable[Config]) -> list[dict]:
    """``{unit, role, protocol, condition}`` for each distinct condition ``unit`` drives (in the
    order first met): what ``summary.json``'s ``conditions`` and a tool's ``conditions.json`` hold."""
    ids = dict.fromkeys(condition_of(c).id for c in configs)
    return [{"unit": unit, "role": role, "protocol": protocol, "condition": i} for i in ids]


def check_roles(rows: list[dict]) -> None:
    """A UsageError (one line) when an evaluation condition outside the paper's protocol is a choice
    condition of any unit."""
    chosen: dict[str, str] = {}
    for r in rows:
        if r["role"] == CHOICE:
            chosen.setdefault(r["condition"], r["unit"])
    for r in rows:
        if r["role"] == EVALUATION and r["protocol"] != PAPER_PROTOCOL and r["condition"] in chosen:
            raise UsageError(
                f"{r['unit']} would evaluate on the condition {r['condition']}, which {chosen[r['condition']]} "
                "chose on (an evaluation condition must be one no choice drove, outside the paper's protocol); "
                "evaluate on other seeds"
            )


def evaluation_seeds() -> set[int]:
    """Every seed a preset or a named study (``experiments/configs/*.toml``, ``…/study/*.toml``)
    evaluates — ``seeds``, ``reduced_seeds``, ``paper_seeds``, ``other_seeds`` — and ``[study]``'s
    defaults (a study that names none of them)."""
    keys = ("seeds", "reduced_seeds", "paper_seeds", "other_seeds")
    seeds = {int(s) for k in keys for s in getattr(StudyConfig(), k)}
    for file in [*PRESET_DIR.glob("*.toml"), *(PRESET_DIR / "study").glob("*.toml")]:
        study = tomllib.loads(file.read_text()).get("study", {})
        for key in keys:
            seeds.update(int(s) for s in study.get(key, []))
    return seeds


def refuse_evaluation_seeds(seeds: Iterable[int], flag: str) -> None:
    """A UsageError naming ``flag`` when a tuning or choice command would run an evaluation seed."""
    used = sorted(set(seeds) & evaluation_seeds())
    if used:
        raise UsageError(
            f"{flag} {used} are evaluation seeds of a preset or a named study; a choice must run on others"
        )


def write_conditions(out: FilePath, rows: list[dict]) -> None:
    """``out/conditions.json``: the conditions a tool drove (:func:`role_rows`)."""
    from mjx_vehicle.io import atomic_write_text, json_dumps

    atomic_write_text(FilePath(out) / "conditions.json", json_dumps({"conditions": rows}))
