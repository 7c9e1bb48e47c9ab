"""``[study]`` expanded into its units: one training per (plant, path, residual kind), the episodes
of every evaluation (unseen phases, the paper's phase, other paths and CSV paths, plant variants),
the side-by-side videos, and the floor: each condition driven on the exact model."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from pathlib import Path as FilePath

from controllers.families.learned import residual_kind
from controllers.registry import CONTROLLERS, NOMINAL, ControllerConfig
from experiments.configuration.config import Config, StudyConfig, dumps, plant_of, with_setting
from experiments.study.vocabulary import (
    PAPER,
    PAPER_MODEL,
    PHASES,
    TRANSFER_MODEL,
    Decomposition,
    Episode,
    Floor,
    Plan,
    Training,
    Video,
    episode_name,
    with_condition,
    with_controller,
    with_path,
)
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS


def applies(controller: str, plant: str) -> bool:
    """Whether ``controller`` can drive ``plant`` (a study's plant key: what the controller's
    registration ``requires`` the plant offers)."""
    return all(PLANTS.get(plant_of(plant)[0]).offers(r) for r in CONTROLLERS.entry(controller).requires)


def seeds_of(study: StudyConfig, controller: str) -> tuple[int, ...]:
    """The unseen-phase seeds a controller runs: ``reduced_seeds`` for the expensive ones in ``reduced``."""
    return study.reduced_seeds if controller in study.reduced else study.seeds


def paper_phase_seeds(study: StudyConfig, plant: str) -> tuple[int, ...]:
    """The seeds of ``plant``'s runs at the paper's phase: Table II's ``paper_seeds`` where the
    paper model is trained, else ``other_seeds`` (there the phase is one the transfer model never
    saw: a transfer cell, (a′)); none on any plant when ``paper_seeds`` is empty."""
    return study.paper_seeds if study.on_paper_protocol(plant) else other_seeds(study)


def other_seeds(study: StudyConfig) -> tuple[int, ...]:
    """The seeds of the other cells at the paper's phase (other paths, CSV paths, variants):
    ``other_seeds``, none when ``paper_seeds`` is empty (no runs at the paper's phase at all)."""
    return study.other_seeds if study.paper_seeds else ()


def transfer_seeds(study: StudyConfig, controller: str) -> tuple[int, ...]:
    """The seeds of a transfer cell (another path, a CSV path): the unseen phases' with
    ``transfer_phases`` (``reduced_seeds`` for the expensive ones), else ``other_seeds`` at the
    paper's phase (the expensive ones not at all)."""
    if study.transfer_phases:
        return seeds_of(study, controller)
    return () if controller in study.reduced else other_seeds(study)


def csv_file(file: str) -> FilePath:
    """A ``study.csv_paths`` entry: relative to the working directory, else to this package (the
    CSV paths that ship with it, ``paths/lane_change.csv``)."""
    here = FilePath(file)
    shipped = FilePath(__file__).parent.parent / file
    return shipped if not here.is_file() and shipped.is_file() else here


TRAINING_REVISION = 3
"""What ``train`` does with a config, numbered: raise it with every change to the training code
that changes its models (2, 2026-12-22: the validation's window stride; 3, 2026-12-24: the online
head's acceptance against ``dob-mppi``, ``collection.accept_observed``), so that a resumed study
or a shared model cache (``--models``) retrains instead of reusing a model the code would no
longer make. A study records the revision of its keys (``summary.json`` ``training_revision``;
none: 1, whose keys hashed the config alone), so its published tables find their trainings."""


def written_revision(folder: FilePath) -> int:
    """The training revision that the study in ``folder`` keyed its trainings at: its
    ``summary.json``'s (1 where that names none: written before revisions were recorded); today's
    where it has no ``summary.json`` yet."""
    file = FilePath(folder) / "summary.json"
    if not file.is_file():
        return TRAINING_REVISION
    try:
        return int(json.loads(file.read_text()).get("training_revision", 1))
    except (OSError, ValueError, TypeError, AttributeError):
        return TRAINING_REVISION  # a damaged summary is rewritten, at today's keys


def training_key(cfg: Config, plant: str, path: str, kind: str, revision: int = TRAINING_REVISION) -> str:
    """The cache key of one training: the plant, path and kind, then a digest of its config and
    the training code's ``revision``."""
    text = dumps(cfg) if revision == 1 else f"training revision {revision}\n{dumps(cfg)}"
    return f"{plant}_{path}_{kind}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def training_config(base: Config, path_fields: dict, kind: str, seed: int, protocol: str = TRANSFER_MODEL) -> Config:
    """What ``train`` gets for one residual: the plant's config on that path, the paper's phase
    (the realisation of the paper protocol; the transfer protocol draws its own), the protocol, the
    training seed; the study and controller sections reset (they do not affect the model)."""
    cfg = with_condition(with_path(base, path_fields), drawn=False)
    return dataclasses.replace(
        cfg,
        seed=seed,
        residual=cfg.residual.switch(kind),
        collection=dataclasses.replace(cfg.collection, protocol=protocol),
        controller=ControllerConfig(),
        study=StudyConfig(),
    )


def _check(study: StudyConfig, needs: dict[str, str | None]) -> None:
    """A UsageError for a learned controller whose kind is not in ``residuals``, a variant that
    names no registered plant, or a ``video_plants`` entry that names no plant of the study."""
    for c, kind in needs.items():
        if kind is not None and kind not in study.residuals:
            raise UsageError(f"study.controllers has {c}, which needs study.residuals to include {kind!r}")
    for spec in study.variants:
        if spec.partition(":")[0] not in PLANTS:
            raise UsageError(f"study.variants entry {spec!r} names no registered plant ({', '.join(PLANTS)})")
    names = {*study.keys, *study.plants}
    for p in study.video_plants:
        if p not in names:
            raise UsageError(f"study.video_plants: {p!r} is not a plant of the study ({', '.join(sorted(names))})")


def _path_configs(study: StudyConfig) -> dict[str, dict]:
    """Path name → its ``[path]`` fields: the study's named paths, then its CSV paths by stem."""
    path_configs = {p: {"name": p, "file": ""} for p in study.paths}
    for file in study.csv_paths:
        file = str(csv_file(file))
        stem = FilePath(file).stem
        if stem in path_configs:
            raise UsageError(f"study.csv_paths: {file} has the name of another path ({stem})")
        path_configs[stem] = {"name": stem, "file": file}
    unknown = [p for p in study.transfer_to if p not in path_configs]
    if unknown:
        raise UsageError(f"study.transfer_to: {unknown[0]!r} is neither a study path nor a CSV path's stem")
    return path_configs


def _trainings(study, plant_configs, path_configs, needs, revision: int) -> dict[tuple, Training]:
    """(plant, path, kind, protocol, training seed) → its training: each residual kind a controller
    uses, under the transfer protocol and, where the plant is on it, the paper's, once per
    training seed."""
    trainings: dict[tuple[str, str, str, str, int], Training] = {}
    for plant in study.keys:
        protocols = (TRANSFER_MODEL, PAPER_MODEL) if study.on_paper_protocol(plant) else (TRANSFER_MODEL,)
        for path in study.paths:
            for kind in (k for k in study.residuals if k in needs.values()):  # only what a controller uses
                for protocol, seed in itertools.product(protocols, study.training_seeds):
                    tc = training_config(plant_configs[plant], path_configs[path], kind, seed, protocol)
                    key = training_key(tc, plant, path, f"{kind}-{protocol}", revision)
                    training = Training(plant, path, kind, protocol, key, tc, seed)
                    trainings[(plant, path, kind, protocol, seed)] = training
    return trainings


def _episodes(study, plant_configs, path_configs, needs, trainings) -> dict[str, Episode]:
    """Every evaluation episode by name: unseen phases, the paper's phase, transfer cells, variants."""
    episodes: dict[str, Episode] = {}
    transfer_at = PHASES if study.transfer_phases else PAPER

    def add(
        plant: str, path: str, controller: str, seed: int, evaluation: str, trained_on: str = "", model: str = ""
    ) -> None:
        base = plant_configs[plant]
        if evaluation not in (PHASES, PAPER):
            base = with_setting(base, evaluation.partition(":")[2])
        ec = with_controller(with_condition(with_path(base, path_configs[path]), evaluation == PHASES), controller)
        ec = dataclasses.replace(ec, seed=seed)
        if not needs[controller]:
            ep = Episode(plant, path, controller, seed, evaluation, trained_on, ec, "", model)
            episodes[ep.name] = ep
            return
        own = evaluation == PAPER and not trained_on and study.on_paper_protocol(plant)
        model = model or (PAPER_MODEL if own else TRANSFER_MODEL)  # the paper's protocol at its phase
        for t in study.training_seeds:  # each training seed's model at this condition
            training = trainings[(plant, trained_on or path, needs[controller], model, t)]
            lc = with_controller(ec, controller, model=f"models/{training.key}/model.pt")
            ep = Episode(plant, path, controller, seed, evaluation, trained_on or path, lc, training.key, model, t)
            episodes[ep.name] = ep

    for plant in study.keys:
        usable = [c for c in study.controllers if applies(c, plant) and study.runs(c, plant)]
        for path in study.paths:
            for c in usable:
                for s in seeds_of(study, c):
                    add(plant, path, c, s, PHASES)
                    if needs[c] and study.on_paper_protocol(plant):  # the paper's model off its phase
                        add(plant, path, c, s, PHASES, model=PAPER_MODEL)
            for c in (c for c in usable if c not in study.reduced):
                for s in paper_phase_seeds(study, plant):
                    add(plant, path, c, s, PAPER)
        if study.transfer:
            for path in study.transfer_to or path_configs:
                if path not in study.paths:  # a CSV path: the baselines on it too
                    for c in (c for c in usable if not needs[c]):
                        for s in transfer_seeds(study, c):
                            add(plant, path, c, s, transfer_at)
                for c in (c for c in usable if needs[c]):
                    for trained_on in (p for p in study.transfer_from or study.paths if p != path):
                        for s in transfer_seeds(study, c):
                            add(plant, path, c, s, transfer_at, trained_on)
        for spec in (v for v in study.variants if v.partition(":")[0] == plant_of(plant)[0]):
            for path in study.paths:
                for c in (c for c in usable if c not in study.reduced):
                    for s in other_seeds(study):
                        add(plant, path, c, s, spec)
    return episodes


def _videos(study: StudyConfig, episodes: dict[str, Episode], learned: list[str]) -> dict[str, Video]:
    """The side-by-side videos (nominal beside the first learned controller, its first training
    seed's model) at the paper's phase, or on a plant with no runs there at its first unseen
    condition (the transfer model)."""
    videos: dict[str, Video] = {}
    if not (study.videos and learned):
        return videos
    for plant in (k for k in study.keys if study.films(k)):  # no scene: the car posed
        at_paper = bool(paper_phase_seeds(study, plant))
        seed, evaluation = (paper_phase_seeds(study, plant)[0], PAPER) if at_paper else (study.seeds[0], PHASES)
        model = PAPER_MODEL if at_paper and study.on_paper_protocol(plant) else TRANSFER_MODEL
        for path in study.paths:
            names = tuple(
                episode_name(plant, path, c, seed, evaluation, path if c != NOMINAL and at_paper else "",
                             model if c != NOMINAL and at_paper else "",
                             study.training_seeds[0] if c != NOMINAL else None)
                for c in (NOMINAL, learned[0])
            )  # fmt: skip
            if all(n in episodes for n in names):
                v = Video(plant, path, names, (NOMINAL, learned[0]))
                videos[v.name] = v
    return videos


def _decompositions(study, plant_configs, path_configs, learned) -> dict[str, Decomposition]:
    """One mismatch decomposition per (plant, path) when a learned controller is studied."""
    decompositions: dict[str, Decomposition] = {}
    if learned and study.decomposition[0] > 0:
        for plant in study.keys:
            for path in study.paths:
                cfg_ = with_condition(with_path(plant_configs[plant], path_configs[path]), False)
                fit, test, seeds = study.decomposition_laps
                d = Decomposition(plant, path, (fit, test), cfg_, seeds)
                decompositions[d.name] = d
    return decompositions


def _floors(episodes: dict[str, Episode]) -> dict[str, Floor]:
    """The exact model at every condition of the study's episodes that learn nothing
    (:class:`~experiments.study.vocabulary.Floor`), each once, in episode order."""
    floors: dict[str, Floor] = {}
    for ep in (e for e in episodes.values() if not e.training):
        floors.setdefault(Floor(ep).name, Floor(ep))
    return floors


def plan(cfg: Config, plant_configs: dict[str, Config], revision: int = TRAINING_REVISION) -> Plan:
    """Expand ``[study]`` into its units (validating it: a learned controller needs its kind in
    ``residuals``, a variant a plant of the study); the trainings keyed at the training code's
    ``revision`` (today's, or that of a study written before it)."""
    study = cfg.study
    needs = {c: residual_kind(c) for c in study.controllers}  # the residual kind a learned controller needs
    _check(study, needs)
    path_configs = _path_configs(study)
    learned = [c for c in study.controllers if needs[c]]
    trainings = _trainings(study, plant_configs, path_configs, needs, revision)
    episodes = _episodes(study, plant_configs, path_configs, needs, trainings)
    videos = _videos(study, episodes, learned)
    decompositions = _decompositions(study, plant_configs, path_configs, learned)
    keyed = {t.key: t for t in trainings.values()}
    return Plan(keyed, episodes, videos, path_configs, decompositions, revision, _floors(episodes))
