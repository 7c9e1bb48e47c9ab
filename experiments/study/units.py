"""The study's units, each a pure function of its config text and the bytes of what it needs,
returning the bytes of the files it makes (or ``error.json``): so they run alike in this process,
in a process pool or as Ray tasks on machines without a shared file system."""

from __future__ import annotations

import tempfile
import time
import traceback
from pathlib import Path as FilePath

from experiments.configuration.config import loads
from experiments.runner import run_config
from experiments.study.store import SECONDS
from experiments.study.vocabulary import with_controller
from mjx_vehicle.io import json_dumps


def timed(fn, *args) -> dict[str, bytes]:
    """``fn(*args)``'s files and its wall time (:data:`SECONDS`), measured where it runs."""
    start = time.perf_counter()
    files = fn(*args)
    return {**files, SECONDS: f"{time.perf_counter() - start:.3f}".encode()}


def unit_error(exc: BaseException) -> dict[str, bytes]:
    message = f"{type(exc).__name__}: {exc}".strip()
    detail = traceback.format_exc(limit=6)
    return {"error.json": json_dumps({"error": " ".join(message.split())[:500], "traceback": detail}).encode()}


def train_unit(cfg_text: str, progress: bool = False) -> dict[str, bytes]:
    """Train one residual; the files of its model directory (or ``error.json``). ``progress``:
    its epochs as a progress bar (a study in one process on a terminal)."""
    from experiments.learning.train import write_training

    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = FilePath(tmp) / "model"
            write_training(loads(cfg_text), out, progress=progress)
            return {f.name: f.read_bytes() for f in sorted(out.iterdir())}
    except Exception as exc:  # recorded; the study goes on
        return unit_error(exc)


def episode_unit(cfg_text: str, model: bytes | None = None, record: dict | None = None) -> dict[str, bytes]:
    """Run one episode (with the checkpoint bytes of its model, if it needs one); ``episode.npz``
    and ``metrics.json`` (or ``error.json``): ``record`` (what the study says of the episode:
    :meth:`~experiments.study.vocabulary.Episode.record`) followed by its metrics."""
    try:
        cfg = loads(cfg_text)
        with tempfile.TemporaryDirectory() as tmp:
            if model is not None:
                (FilePath(tmp) / "model.pt").write_bytes(model)
                cfg = with_controller(cfg, cfg.controller.name, model=str(FilePath(tmp) / "model.pt"))
            log, metrics = run_config(cfg, record_horizon=False)
            npz = FilePath(tmp) / "episode.npz"
            log.save(npz)
            return {"episode.npz": npz.read_bytes(), "metrics.json": json_dumps({**(record or {}), **metrics}).encode()}
    except Exception as exc:
        return unit_error(exc)


def decomposition_unit(cfg_text: str, fit_laps: int, test_laps: int, seeds: int = 1) -> dict[str, bytes]:
    """The mismatch decomposition of one plant and path (``experiments.analysis.decomposition``) at
    ``seeds`` decomposition seeds: ``decomposition.json`` (or ``error.json``)."""
    try:
        from experiments.analysis.decomposition import decompose

        cfg = loads(cfg_text)
        answer = decompose(cfg, cfg.mppi.horizon, fit_laps, test_laps, seeds=seeds)
        return {"decomposition.json": json_dumps(answer).encode()}
    except Exception as exc:
        return unit_error(exc)


def video_unit(cfg_text: str, logs: dict[str, bytes]) -> dict[str, bytes]:
    """Render the episodes ``logs`` (label → ``episode.npz`` bytes) side by side; ``video.mp4``.
    The GL backend is ``MUJOCO_GL`` as this process imported MuJoCo (the CLI sets it before
    anything imports MuJoCo; workers inherit it, Ray workers through the runtime environment)."""
    try:
        from experiments.runner import build_world, scene_for
        from mjx_vehicle.episode import EpisodeLog
        from mjx_vehicle.render import render_side_by_side

        cfg = loads(cfg_text)
        world = build_world(cfg)
        with tempfile.TemporaryDirectory() as tmp:
            loaded = {}
            for label, data in logs.items():
                (FilePath(tmp) / f"{label}.npz").write_bytes(data)
                loaded[label] = EpisodeLog.load(FilePath(tmp) / f"{label}.npz")
            model = scene_for(cfg, world.plant, loaded)
            out = FilePath(tmp) / "video.mp4"
            render_side_by_side(model, loaded, world.path, out, cfg.render)
            return {"video.mp4": out.read_bytes()}
    except Exception as exc:
        return unit_error(exc)
