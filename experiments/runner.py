"""Composition: a :class:`Config` → path, plant and controller → one episode → files on disk."""

from __future__ import annotations

import json
import math
import os
import shutil
from contextlib import contextmanager
from pathlib import Path as FilePath

import numpy as np
import torch

from controllers.registry import CONTROLLERS, ControllerContext
from experiments.config import Config, dumps
from mjx_vehicle.episode import EpisodeLog, run_episode
from mjx_vehicle.errors import UsageError
from mjx_vehicle.metrics import episode_metrics
from mjx_vehicle.paths import PATHS, Path, load_csv_path
from mjx_vehicle.plants import PLANTS


def build_path(cfg: Config) -> Path:
    return load_csv_path(cfg.path.file) if cfg.path.file else PATHS.get(cfg.path.name)()


def build_plant(cfg: Config):
    return PLANTS.get(cfg.plant.name)(cfg.vehicle, cfg.disturbance.realize(cfg.seed), cfg.plant)


def build_controller(cfg: Config):
    ctx = ControllerContext(
        vehicle=cfg.vehicle,
        mppi=cfg.mppi,
        cost=cfg.cost,
        disturbance=cfg.disturbance.realize(cfg.seed),
        seed=cfg.seed,
        model=cfg.controller.model,
        guard=cfg.guard,
        observer=cfg.observer,
    )
    return CONTROLLERS.get(cfg.controller.name)(ctx)


def build_parts(cfg: Config) -> tuple[Path, object, object]:
    """``(path, plant, controller)`` from ``cfg``; bad input raises UsageError before anything runs."""
    return build_path(cfg), build_plant(cfg), build_controller(cfg)


def run_config(cfg: Config, record_horizon: bool = False, parts=None) -> tuple[EpisodeLog, dict, Path, object]:
    """Run one episode of ``cfg`` (with ``parts`` from :func:`build_parts`, or built here) and
    compute its metrics.

    Returns ``(log, metrics, path, plant)``. ``record_horizon`` asks a sampling controller to log
    its predicted trajectory at every step (for videos).
    """
    torch.set_num_threads(cfg.threads)
    path, plant, controller = parts or build_parts(cfg)
    if record_horizon and hasattr(controller, "record_horizon"):
        controller.record_horizon = True
    meta = {"plant": cfg.plant.name, "controller": cfg.controller.name}
    log = run_episode(plant, controller, path, cfg.duration, cfg.seed, cfg.episode, meta)
    return log, episode_metrics(log, path), path, plant


def json_dumps(data) -> str:
    """JSON with NaN/inf written as null (strict JSON has no NaN)."""

    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        if isinstance(value, np.generic):
            return clean(value.item())
        return value

    return json.dumps(clean(data), indent=2) + "\n"


def check_out_dir(out: FilePath) -> None:
    """Refuse an output directory that already holds files (nothing is ever overwritten)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out} already exists and is not empty; choose a new directory")


@contextmanager
def atomic_dir(out: FilePath):
    """Yield a temporary sibling directory; on success it becomes ``out``, on error it vanishes."""
    check_out_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        out.rmdir()
    os.replace(tmp, out)


def write_run(
    cfg: Config, out: FilePath, log: EpisodeLog, metrics: dict, path: Path, video_model=None, camera: str = "chase"
) -> None:
    """Write ``config.toml``, ``episode.npz``, ``metrics.json``, ``trajectory.png`` (and
    ``video.mp4`` when ``video_model`` is given) — all or nothing."""
    from mjx_vehicle.plotting import plot_trajectory

    with atomic_dir(out) as tmp:
        (tmp / "config.toml").write_text(dumps(cfg))
        log.save(tmp / "episode.npz")
        (tmp / "metrics.json").write_text(json_dumps(metrics))
        title = f"{cfg.controller.name} on {path.name} ({cfg.plant.name})"
        plot_trajectory({cfg.controller.name: log}, path, tmp / "trajectory.png", title=title)
        if video_model is not None:
            from mjx_vehicle.render import render_video

            r = cfg.render
            render_video(video_model, log, path, tmp / "video.mp4", r.width, r.height, r.fps, camera=camera)


def render_dir(run_dir: FilePath, camera: str = "chase") -> FilePath:
    """Re-render ``run_dir/video.mp4`` from the saved config and episode log of a MuJoCo run."""
    from experiments.config import loads
    from mjx_vehicle.render import render_video

    cfg_file, log_file = run_dir / "config.toml", run_dir / "episode.npz"
    if not cfg_file.is_file() or not log_file.is_file():
        raise UsageError(f"{run_dir} holds no run (needs config.toml and episode.npz)")
    cfg = loads(cfg_file.read_text())
    try:
        log = EpisodeLog.load(log_file)
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f"cannot read {log_file}: {exc}") from None
    plant = build_plant(cfg)
    if getattr(plant, "renderable", None) is None:
        raise UsageError(f"plant {cfg.plant.name} has no scene to render")
    r = cfg.render
    out = run_dir / "video.mp4"
    render_video(plant.renderable[0], log, build_path(cfg), out, r.width, r.height, r.fps, camera=camera)
    return out
