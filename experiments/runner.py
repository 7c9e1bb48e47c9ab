"""Composition: a :class:`Config` → the parts of one episode (built once) → the episode → files."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
import torch

from controllers.checkpoint import checkpoint_header
from controllers.cost import TrackingCost
from controllers.families.learned import residual_kind
from controllers.registry import CONTROLLERS
from controllers.residuals import Residual
from controllers.task import Settings, Task
from experiments.configuration.conditions import realized_options
from experiments.configuration.config import Config, dumps
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import Controller, EpisodeLog, run_episode
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_dir, json_dumps
from mjx_vehicle.metrics import episode_metrics, lost
from mjx_vehicle.paths import PATHS, Path, load_csv_path
from mjx_vehicle.plants import PLANTS, Plant


@dataclass
class World:
    """What the controller does not own: the path, the disturbance realisation, the plant that
    applies it (its options realised for the seed: the terrain) and the start offset ``start [4]``
    (:meth:`~mjx_vehicle.conditions.ConditionConfig.start_offset`)."""

    path: Path
    disturbance: Disturbance
    plant: Plant
    start: np.ndarray


@dataclass
class EpisodeParts(World):
    """A :class:`World` and the controller that drives it (whose task saw the same realisation);
    ``model_plant``: the plant a learned controller's checkpoint was trained on (None without one)."""

    controller: Controller
    model_plant: str | None = None


def build_path(cfg: Config) -> Path:
    path = load_csv_path(cfg.path.file) if cfg.path.file else PATHS.get(cfg.path.name)()
    path = path.faster(cfg.path.speed_scale)
    if path.t_end is not None and path.t_end < cfg.vehicle.dt:  # a lap ends where its path does
        raise UsageError(
            f"the path ends at {path.t_end:.3g} s (at path.speed_scale = {cfg.path.speed_scale:g}), before the first "
            f"control step ({cfg.vehicle.dt:g} s): nothing to track; lower path.speed_scale"
        )
    return path


def build_world(cfg: Config) -> World:
    """Path, δ(t) realised once for ``cfg.seed``, the plant (its options realised for the seed where
    the condition is drawn) and the start offset: the condition of ``cfg``
    (:func:`~experiments.configuration.conditions.condition_of`); bad input raises UsageError."""
    disturbance = cfg.disturbance.realize(cfg.seed)
    plant = PLANTS.get(cfg.plant.name)(cfg.vehicle, disturbance, realized_options(cfg))
    return World(build_path(cfg), disturbance, plant, cfg.condition.start_offset(cfg.seed))


def controller_task(cfg: Config, world: World) -> Task:
    """The task a controller factory gets: ``cfg``'s cost and ``[mppi]``, and what it may know of the
    world (the plant's facts, with the δ(t) realisation it applies, and the plant's copies of itself)."""
    return Task(TrackingCost(cfg.cost), cfg.mppi, world.plant.facts(), world.plant.simulator)


def controller_settings(cfg: Config, seed: int | None = None, residual: Residual | None = None) -> Settings:
    """The controller's own settings from ``cfg`` (``seed`` in place of ``cfg.seed`` where given, and
    the path the observer's gains are read for) and, for ``train``, a residual in memory."""
    seed = cfg.seed if seed is None else seed
    return Settings(cfg.vehicle, seed, cfg.controller.options, cfg.guard, cfg.observer, residual, cfg.path.name)


def build_controller(
    name: str, cfg: Config, world: World, seed: int | None = None, residual: Residual | None = None
) -> Controller:
    """The registered controller ``name`` for ``cfg`` in ``world`` (:func:`controller_task`,
    :func:`controller_settings`)."""
    factory = CONTROLLERS.get(name)
    return factory(controller_task(cfg, world), controller_settings(cfg, seed, residual))


def build_parts(cfg: Config) -> EpisodeParts:
    """Everything one episode of ``cfg`` needs, built once (``run``, ``study`` and ``train`` share it)."""
    world = build_world(cfg)
    controller = build_controller(cfg.controller.name, cfg, world)
    model_plant = None
    model = getattr(cfg.controller.options, "model", "") if residual_kind(cfg.controller.name) else ""
    if model:
        model_plant = checkpoint_header(model).get("plant")
        if model_plant != cfg.plant.name:
            print(
                f"mjx-vehicle: note: the model {model} was trained on plant {model_plant}; "
                f"it now runs on plant {cfg.plant.name}",
                file=sys.stderr,
            )
    return EpisodeParts(world.path, world.disturbance, world.plant, world.start, controller, model_plant)


def run_config(cfg: Config, record_horizon: bool = False, parts: EpisodeParts | None = None) -> tuple[EpisodeLog, dict]:
    """Run one episode of ``cfg`` (with ``parts`` from :func:`build_parts`, or built here) and
    compute its metrics (with ``lost``: :func:`mjx_vehicle.metrics.lost` at ``episode.max_deviation``).
    ``record_horizon`` asks the controller to log its predicted trajectory at every step (for videos)."""
    torch.set_num_threads(cfg.threads)
    parts = parts or build_parts(cfg)
    parts.controller.record_horizon = record_horizon
    meta = {"plant": cfg.plant.name, "controller": cfg.controller.name}
    duration = parts.path.lap_time(cfg.duration)  # a lap ends where a finite path does
    log = run_episode(parts.plant, parts.controller, parts.path, duration, cfg.seed, cfg.episode, meta, parts.start)
    metrics = episode_metrics(log, parts.path)
    metrics["lost"] = lost(metrics, cfg.episode.max_deviation)
    if parts.model_plant is not None:
        metrics["model_plant"] = parts.model_plant  # the plant the checkpoint was trained on
    return log, metrics


def check_out_dir(out: FilePath) -> None:
    """Refuse an output directory that already holds files (nothing is ever overwritten)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out} already exists and is not empty; choose a new directory")


def write_run(
    cfg: Config, out: FilePath, log: EpisodeLog, metrics: dict, path: Path, video_plant=None, camera: str = "chase"
) -> None:
    """Write ``config.toml``, ``episode.npz``, ``metrics.json``, ``trajectory.png`` (and
    ``video.mp4`` of ``video_plant``'s scene, :func:`scene_for`, when one is given) — all or nothing."""
    from mjx_vehicle.plotting import plot_trajectory

    check_out_dir(out)
    with atomic_dir(out) as tmp:
        (tmp / "config.toml").write_text(dumps(cfg))
        log.save(tmp / "episode.npz")
        (tmp / "metrics.json").write_text(json_dumps(metrics))
        title = f"{cfg.controller.name} on {path.name} ({cfg.plant.name})"
        plot_trajectory({cfg.controller.name: log}, path, tmp / "trajectory.png", title=title)
        if video_plant is not None:
            from mjx_vehicle.render import render_video

            video_log = dataclasses.replace(log, extras=dict(log.extras))  # the saved log stays as it ran
            model = scene_for(cfg, video_plant, {"run": video_log})
            render_video(
                model, video_log, path, tmp / "video.mp4", cfg.render, camera=camera, label=cfg.controller.name
            )


def pose_stand_in(cfg: Config, logs: dict[str, EpisodeLog]) -> object:
    """Draw episodes of a plant that has no scene with the default MuJoCo car: each log gains the
    car's ``qpos`` posed at every logged state (rear axle at x, y; yaw θ; steering δ, clamped to
    the car's lock). Returns the car's MjModel."""
    import numpy as np

    car = PLANTS.get("mujoco-car")(cfg.vehicle, Disturbance(enabled=False), None)
    for log in logs.values():
        poses = []
        for state in log.state:
            car.physics.reset(np.asarray(state, dtype=float))
            poses.append(np.array(car.physics.bound("qpos")[0]))
        log.extras["qpos"] = np.stack(poses)
    return car.renderable[0]


def scene_for(cfg: Config, plant: Plant, logs: dict[str, EpisodeLog]) -> object:
    """The MjModel to draw ``logs`` with: the plant's own scene, or for a plant with none (the
    kinematic bicycle) the default MuJoCo car posed at each logged state (:func:`pose_stand_in`;
    the logs gain its ``qpos``). ``run --video``, ``render`` and the study's videos share it."""
    if plant.renderable is not None:
        return plant.renderable[0]
    return pose_stand_in(cfg, logs)


def render_dir(run_dir: FilePath, camera: str = "chase") -> FilePath:
    """Re-render ``run_dir/video.mp4`` from the saved config and episode log of a MuJoCo run."""
    from experiments.configuration.config import loads
    from mjx_vehicle.render import render_video

    cfg_file, log_file = run_dir / "config.toml", run_dir / "episode.npz"
    if not cfg_file.is_file() or not log_file.is_file():
        raise UsageError(f"{run_dir} holds no run (needs config.toml and episode.npz)")
    cfg = loads(cfg_file.read_text())
    try:
        log = EpisodeLog.load(log_file)
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f"cannot read {log_file}: {exc}") from None
    world = build_world(cfg)
    out = run_dir / "video.mp4"
    if out.exists():
        print(f"mjx-vehicle: replacing the existing {out}", file=sys.stderr)
    model = scene_for(cfg, world.plant, {"run": log})
    render_video(model, log, world.path, out, cfg.render, camera=camera, label=cfg.controller.name)
    return out
