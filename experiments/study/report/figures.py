"""The paper's figures from a study's episode logs: trajectory overlays and error over time (Fig. 3),
box plots of the absolute X / Y errors (Fig. 4) and control-rate densities (Fig. 5)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path as FilePath

import numpy as np

from experiments.configuration.config import Config
from experiments.runner import build_path
from experiments.study.plan import paper_phase_seeds
from experiments.study.vocabulary import PAPER, PAPER_MODEL, PHASES, with_path
from mjx_vehicle.io import atomic_path


def _load(store, name: str):
    from mjx_vehicle.episode import EpisodeLog

    f = store.out / "episodes" / f"{name}.npz"
    return EpisodeLog.load(f) if f.is_file() else None


def _shown_logs(plan_, store, plant: str, path: str, evaluation: str, seed: int, paper_rates: dict) -> dict:
    """Controller → the log of its episode at (``plant``, ``path``, ``evaluation``, ``seed``) trained
    on this path; at the paper's phase each log's control rates are added to ``paper_rates``."""
    from mjx_vehicle.metrics import control_rates

    logs = {}
    for ep in plan_.episodes.values():
        if (
            (ep.plant, ep.path, ep.evaluation, ep.seed) == (plant, path, evaluation, seed)
            and ep.trained_on in ("", path)
            and (ep.model != PAPER_MODEL or evaluation == PAPER)
        ):
            log = _load(store, ep.name)
            if log is not None:
                logs[ep.controller] = log
                if evaluation == PAPER:
                    paper_rates[ep.controller].append(control_rates(log))
    return logs


def _write_path_figures(logs: dict, ref, figures: FilePath, plant: str, path: str, title: str) -> list[FilePath]:
    """The trajectory overlay and the error over time of ``logs`` on one plant and path."""
    from mjx_vehicle.plotting import plot_error_over_time, plot_trajectory

    written = []
    for stem in ("trajectories", "error"):
        file = figures / f"{stem}_{plant}_{path}.png"
        with atomic_path(file) as tmp:
            if stem == "trajectories":
                plot_trajectory(logs, ref, tmp, title=title)
            else:
                plot_error_over_time(logs, tmp, title=f"position error: {title}")
        written.append(file)
    return written


def _unseen_errors(plan_, store, plant: str, path: str, rates: dict) -> dict[str, list]:
    """Controller → the absolute X / Y errors ``[N+1, 2]`` of each of its episodes at unseen phases
    on (``plant``, ``path``); each log's control rates are added to ``rates``."""
    from mjx_vehicle.metrics import control_rates

    panel: dict[str, list] = defaultdict(list)
    for ep in plan_.episodes.values():
        if (ep.plant, ep.path, ep.evaluation) == (plant, path, PHASES) and ep.model != PAPER_MODEL:
            log = _load(store, ep.name)
            if log is None:
                continue
            panel[ep.controller].append(np.abs(log.state[:, :2] - log.reference[:, :2]))
            rates[ep.controller].append(control_rates(log))
    return panel


def _write_plant_figures(figures: FilePath, plant: str, boxes: dict, rates: dict, paper_rates: dict) -> list[FilePath]:
    """The box plot of the absolute errors and the control-rate densities of one plant."""
    from mjx_vehicle.plotting import plot_error_boxes, plot_rate_densities

    written = []
    if boxes:
        file = figures / f"boxplot_{plant}.png"
        with atomic_path(file) as tmp:
            plot_error_boxes(boxes, tmp, title=f"absolute errors on {plant}, unseen conditions (all seeds)")
        written.append(file)
    for stem, got, label in (
        (f"kde_{plant}", rates, "unseen conditions"),
        (f"kde_{plant}_paper", paper_rates, "paper's realisation"),
    ):
        if got:
            pooled = {c: (np.concatenate([a for a, _ in v]), np.concatenate([s for _, s in v])) for c, v in got.items()}
            file = figures / f"{stem}.png"
            with atomic_path(file) as tmp:
                plot_rate_densities(pooled, tmp, title=f"control-rate densities on {plant}, {label}, all paths")
            written.append(file)
    return written


def write_figures(cfg: Config, plan_, store, plant_configs: dict[str, Config]) -> list[FilePath]:
    """Trajectory overlays and error over time (per plant and path, the paper's phase or the first
    unseen phase), box plots of the absolute X / Y errors and control-rate densities (per plant,
    over the unseen phases)."""
    study, figures, written = cfg.study, store.out / "figures", []
    for plant in study.keys:
        boxes: dict[str, dict] = {}
        rates: dict[str, list] = defaultdict(list)
        paper_rates: dict[str, list] = defaultdict(list)
        for path in study.paths:
            at_paper = paper_phase_seeds(study, plant)
            evaluation, seed = (PAPER, at_paper[0]) if at_paper else (PHASES, study.seeds[0])
            logs = _shown_logs(plan_, store, plant, path, evaluation, seed, paper_rates)
            if logs:
                ref = build_path(with_path(plant_configs[plant], plan_.path_configs[path]))
                title = f"{path} on {plant} ({'paper' if evaluation == PAPER else 'unseen'} phase, seed {seed})"
                written += _write_path_figures(logs, ref, figures, plant, path, title)
            panel = _unseen_errors(plan_, store, plant, path, rates)
            if panel:
                boxes[path] = {c: np.concatenate(v) for c, v in panel.items()}
        written += _write_plant_figures(figures, plant, boxes, rates, paper_rates)
    return written
