"""The names the study's stages share: what an evaluation is called, how an episode is named, the
units of a plan, and the config edits that make an episode's or a training's config. The planner,
the units, the scheduler and the report all import from here, and from nothing above them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from controllers.registry import NOMINAL
from experiments.configuration.conditions import condition_id
from experiments.configuration.config import Config, PlantConfig, plant_of

PHASES = "phases"
"""Evaluation on unseen conditions: δ(t)'s phases, the terrain and the start offset drawn from the seed."""


PAPER = "paper"
"""Evaluation at the paper's realisation (its fixed phase of δ(t), the fixed terrain, no start
offset): the one the paper-protocol models were trained under ("trained and tested at the paper's
realisation")."""


TRANSFER_MODEL, PAPER_MODEL = "transfer", "paper"
"""A learned controller's model: trained under the transfer protocol or under the paper's."""

PAPER_MODEL_TAG = "paper-model"
"""The name tag of a paper-protocol model's run away from the paper's phase."""


UNSEEN, OTHER_PATH, VARIANT = "unseen", "other-path", "variant"
"""How ``episodes/NAME.json``'s ``evaluation`` names the study's evaluations
(:func:`evaluation_kind`): ``paper`` (at the paper's phase, on the model's own path), ``unseen``
(unseen phases, :data:`PHASES`), ``other-path`` (a model run on a path it was not trained on) and
``variant`` (a plant with one setting changed)."""


OBSERVER = "dob-mppi"
"""The observer baseline every learned controller is also compared with."""


def episode_name(
    plant: str,
    path: str,
    controller: str,
    seed: int,
    evaluation: str = PHASES,
    trained_on: str = "",
    model: str = "",
    training_seed: int | None = None,
) -> str:
    """The one spelling of an episode's name (``episodes/NAME.npz``): the unseen-phase runs keep
    the short name; other evaluations, a model from another path, the paper-protocol model away
    from the paper's phase (``paper-model``) and a model of a training seed other than 0 (``tK``)
    are spelled out."""
    parts = [plant, path, controller]
    if evaluation != PHASES:
        parts.append(slug(evaluation))
    if model == PAPER_MODEL and evaluation != PAPER:
        parts.append(PAPER_MODEL_TAG)
    if trained_on and trained_on != path:
        parts.append(f"from-{trained_on}")
    if training_seed:
        parts.append(f"t{training_seed}")
    return "_".join(parts) + f"_s{seed}"


def evaluation_kind(evaluation: str, trained_on: str, path: str) -> str:
    """The ``evaluation`` of an episode's record (:data:`UNSEEN` and its kin) from the study's own
    (``PHASES``, ``PAPER`` or a variant ``"PLANT:section.key=value"``): a model away from its
    path is ``other-path`` whatever the phase; a baseline is named by its phase alone."""
    if trained_on and trained_on != path:
        return OTHER_PATH
    return {PHASES: UNSEEN, PAPER: PAPER}.get(evaluation, VARIANT)


def slug(text: str) -> str:
    """A file-name-safe spelling of an evaluation (``mujoco-car:plant.friction=0.65`` → ``plant.friction-0.65``)."""
    text = text.split(":", 1)[-1]
    return "".join(c if c.isalnum() or c in ".-" else "-" for c in text)


@dataclass(frozen=True)
class Training:
    """One residual trained on one plant and path under one protocol (``transfer`` or ``paper``)."""

    plant: str
    path: str
    kind: str
    protocol: str
    key: str  # models/KEY: names plant, path, kind and the hash of the config that affects the model
    config: Config
    seed: int = 0  # the training seed (the training config's seed: D_rand, D_task, initialisation)


@dataclass(frozen=True)
class Episode:
    """One closed-loop episode of the study."""

    plant: str
    path: str
    controller: str
    seed: int
    evaluation: str = PHASES  # PHASES, PAPER or a variant "PLANT:section.key=value"
    trained_on: str = ""  # the path the learned model was trained on ("" when none is needed)
    config: Config | None = field(default=None, compare=False)
    training: str = ""  # Training.key this episode needs
    model: str = ""  # TRANSFER_MODEL or PAPER_MODEL for a learned controller ("" for the others)
    training_seed: int | None = None  # the training seed of its model (None: a controller that learns nothing)

    @property
    def name(self) -> str:
        return episode_name(
            self.plant,
            self.path,
            self.controller,
            self.seed,
            self.evaluation,
            self.trained_on,
            self.model,
            self.training_seed,
        )

    @property
    def group(self) -> tuple[str, str, str, str, str, str]:
        """What the tables aggregate over seeds and training seeds."""
        return (self.plant, self.path, self.controller, self.evaluation, self.trained_on, self.model)

    def record(self) -> dict:
        """What ``episodes/NAME.json`` says of this episode beside its metrics: ``plant`` and
        ``scenario`` (of the study's ``PLANT@SCENARIO``; the scenario the config resolved to),
        ``path``, ``controller``, ``evaluation`` (:func:`evaluation_kind`), ``condition``
        (:func:`~experiments.configuration.conditions.condition_id`), ``seed``, ``training_seed``,
        ``trained_on`` and ``model``."""
        plant, scenario = plant_of(self.plant)
        return {
            "plant": plant,
            "scenario": scenario or (self.config.scenario if self.config is not None else ""),
            "path": self.path,
            "controller": self.controller,
            "evaluation": evaluation_kind(self.evaluation, self.trained_on, self.path),
            "condition": condition_id(self.config) if self.config is not None else "",
            "seed": self.seed,
            "training_seed": self.training_seed,
            "trained_on": self.trained_on,
            "model": self.model,
        }


FLOOR = "exact-model"
"""The floor's runs' controller label: nominal MPPI on the exact model (:class:`Floor`)."""


def floor_config(cfg: Config) -> Config:
    """An episode's task on the exact model: nominal MPPI (the episode's ``[mppi]``, cost and
    vehicle), its path, condition, seed and duration, on the kinematic plant at its defaults
    with δ(t) off — the same config whatever controller the episode ran."""
    exact = with_controller(cfg, NOMINAL)
    return dataclasses.replace(
        exact, plant=PlantConfig(), disturbance=dataclasses.replace(cfg.disturbance, enabled=False)
    )


@dataclass(frozen=True)
class Floor:
    """The task of a study's episode that learns nothing (its plant, path, condition, seed, MPPI),
    driven by nominal MPPI on a plant its model describes exactly (:func:`floor_config`): MPPI's
    own error there, which no prediction model removes. One per condition, whichever controller's
    episode it was read from; recorded as that episode with the controller :data:`FLOOR`, so the
    comparisons pair it with every baseline by condition."""

    task: Episode

    @property
    def name(self) -> str:
        return floor_name(self.task)

    @property
    def config(self) -> Config:
        return floor_config(self.task.config)

    def record(self) -> dict:
        return {**self.task.record(), "controller": FLOOR}


def floor_name(ep: Episode) -> str:
    """The name of the floor run at ``ep``'s task (``floor/NAME.npz``), the same for every
    controller that ran there."""
    return episode_name(ep.plant, ep.path, FLOOR, ep.seed, ep.evaluation)


@dataclass(frozen=True)
class Video:
    """Nominal MPPI beside a learned controller, one plant and path, from the paper-phase episodes."""

    plant: str
    path: str
    episodes: tuple[str, ...]
    labels: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.plant}_{self.path}"


@dataclass(frozen=True)
class Decomposition:
    """The mismatch decomposition of one plant and path (``experiments.analysis.decomposition``)."""

    plant: str
    path: str
    laps: tuple[int, int]  # fit laps, test laps
    config: Config = field(compare=False)
    seeds: int = 1  # decomposition seeds (``study.decomposition``'s third number)

    @property
    def name(self) -> str:
        return f"{self.plant}_{self.path}"


@dataclass
class Plan:
    """Every unit of a study, in the order they are listed in the tables."""

    trainings: dict[str, Training]
    episodes: dict[str, Episode]
    videos: dict[str, Video]
    path_configs: dict[str, dict]  # path name → [path] fields (built-in names and CSV stems)
    decompositions: dict[str, Decomposition] = field(default_factory=dict)
    training_revision: int = 1  # the training code's revision its training keys hash (plan.TRAINING_REVISION)
    floors: dict[str, Floor] = field(default_factory=dict)  # the exact model at each condition (Floor)


def with_path(cfg: Config, fields: dict) -> Config:
    return dataclasses.replace(cfg, path=dataclasses.replace(cfg.path, **fields))


def with_condition(cfg: Config, drawn: bool) -> Config:
    """``cfg`` with its condition drawn from the seed (δ(t)'s phases, the terrain, the start
    offset: the unseen conditions), or not (the paper's realisation: the config's phase, the fixed
    terrain, no start offset)."""
    return dataclasses.replace(
        cfg,
        disturbance=dataclasses.replace(cfg.disturbance, random_phase=drawn),
        condition=dataclasses.replace(cfg.condition, draw=drawn),
    )


def with_controller(cfg: Config, controller: str, model: str = "") -> Config:
    choice = cfg.controller.switch(controller)
    if model:
        choice = dataclasses.replace(choice, options=dataclasses.replace(choice.options, model=model))
    return dataclasses.replace(cfg, controller=choice)
