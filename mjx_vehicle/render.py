"""Offscreen videos of MuJoCo episodes: ``mujoco.Renderer`` under ``MUJOCO_GL=egl|osmesa`` → MP4.

A video is drawn from an :class:`EpisodeLog` (the plant's recorded ``qpos``), so ``run --video``
and ``render DIR`` share one code path. The reference path is drawn on the ground (green) and,
when the controller logged it, the MPPI predicted horizon (orange, drawn above the roof so
the car does not hide it). With Magic Formula tyres each tyre's force is an arrow above its
wheel, green at no slip and red at the peak slip angle; the disturbance is a blue arrow above the
rear axle (the road's velocity, or the gust's force). The video plays in real time:
``fps`` frames per simulated second, its length the episode's simulated time.
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np

from mjx_vehicle.conventions import POSITION, X, Y
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.errors import UsageError
from mjx_vehicle.gl import GL_PACKAGES
from mjx_vehicle.io import atomic_path
from mjx_vehicle.overlay import Overlay
from mjx_vehicle.paths import Path


@dataclass(frozen=True)
class RenderConfig:
    """Section ``[render]``: video size (px) and frame rate (frames per simulated second)."""

    width: int = 640
    height: int = 480
    fps: int = 20

    def __post_init__(self):
        for key in ("width", "height", "fps"):
            if getattr(self, key) < 1:
                raise UsageError(f"render.{key} must be ≥ 1, got {getattr(self, key)}")


PATH_RGBA = (0.1, 0.85, 0.25, 1.0)
HORIZON_RGBA = (1.0, 0.55, 0.0, 1.0)
DISTURBANCE_RGBA = (0.2, 0.45, 1.0, 1.0)
TYRE_FORCE_SCALE = 1.0 / 2000.0  # m of arrow per N
ROAD_SCALE = 2.0  # m of arrow per m/s of road velocity
GUST_SCALE = 1.0 / 300.0  # m of arrow per N of gust
PEAK_SLIP = 0.15  # rad: the lateral force's peak for CommonRoad's tyre; arrows turn red towards it


class RenderError(RuntimeError):
    """Rendering cannot run here (no GL context, no ffmpeg); the message says what to install."""


def above_ground(terrain, points: np.ndarray, lift: float) -> np.ndarray:
    """``points [n, 2]`` raised to ``lift`` m above the ground: the ``terrain`` (a
    :class:`~mjx_vehicle.plants.terrain.Terrain`, the model's height field), or the level floor at
    z = 0 when it is None. Returns ``[n, 3]``."""
    points = np.asarray(points, dtype=float)
    ground = terrain.height(points[:, 0], points[:, 1]) if terrain is not None else np.zeros(len(points))
    return np.column_stack((points[:, :2], ground + lift))


def _add_polyline(scene, points: np.ndarray, width: float, rgba) -> None:
    import mujoco

    for a, b in itertools.pairwise(points):
        if scene.ngeom >= scene.maxgeom:
            return
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            geom,
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            np.zeros(3),
            np.zeros(3),
            np.eye(3).ravel(),
            np.asarray(rgba, dtype=np.float32),
        )
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a, b)
        scene.ngeom += 1


def _add_arrow(scene, start: np.ndarray, end: np.ndarray, width: float, rgba) -> None:
    import mujoco

    if scene.ngeom >= scene.maxgeom or np.linalg.norm(end - start) < 1e-3:
        return
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(
        geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.asarray(rgba, np.float32)
    )
    mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, width, start, end)
    scene.ngeom += 1


def slip_colour(alpha: float) -> tuple[float, float, float, float]:
    """Green at no slip, yellow halfway, red at the lateral force's peak slip angle and beyond."""
    s = min(abs(alpha) / PEAK_SLIP, 1.0)
    return (min(1.0, 2 * s), min(1.0, 2 * (1 - s)), 0.1, 1.0)


def add_forces(scene, extras: dict, i: int, origin: np.ndarray) -> None:
    """Draw what pushed the car at log step ``i``: each tyre's force at its contact point, coloured
    by its slip angle; the road's velocity (road mode) or the chassis force (gusts) in blue above
    ``origin`` (the rear axle)."""
    if "tyre_force" in extras:
        i = min(i, len(extras["tyre_force"]) - 1)
        for force, contact, slip in zip(
            extras["tyre_force"][i], extras["tyre_contact"][i], extras["tyre_slip"][i], strict=True
        ):
            start = contact + np.array([0.0, 0.0, 1.6])  # above the roof, over its wheel: the body hides the tyres
            _add_arrow(scene, start, start + TYRE_FORCE_SCALE * force, 0.08, slip_colour(slip[1]))
    above = origin + np.array([0.0, 0.0, 2.2])
    if "road" in extras:
        road = extras["road"][min(i, len(extras["road"]) - 1)]
        _add_arrow(scene, above, above + ROAD_SCALE * np.array([road[0], road[1], 0.0]), 0.12, DISTURBANCE_RGBA)
    if "gust" in extras:
        gust = extras["gust"][min(i, len(extras["gust"]) - 1)]
        _add_arrow(scene, above, above + GUST_SCALE * np.array([gust[0], gust[1], 0.0]), 0.12, DISTURBANCE_RGBA)


def frame_indices(log: EpisodeLog, fps: int) -> np.ndarray:
    """Index into the log for each video frame: frame k shows simulated time k / fps."""
    dt = float(log.meta.get("dt", np.diff(log.t).mean()))
    n_frames = max(1, round(log.t[-1] * fps))  # frames at 0, 1/fps, …: the clip lasts the simulated time
    return np.minimum(np.rint(np.arange(n_frames) / fps / dt).astype(int), len(log.t) - 1)


def _camera(model, camera: str):
    import mujoco

    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) >= 0:
        return camera
    # the contract does not require cameras: follow the chassis instead
    view = mujoco.MjvCamera()
    view.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    view.trackbodyid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    view.distance, view.elevation, view.azimuth = 12.0, -25.0, 180.0
    return view


def _renderer(model, width: int, height: int):
    import mujoco

    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    gl = os.environ.get("MUJOCO_GL", "")
    try:
        with warnings.catch_warnings():  # glfw warns before it fails; the error below says it all
            warnings.simplefilter("ignore")
            return mujoco.Renderer(model, height, width, max_geom=4000)
    except Exception as exc:
        packages = GL_PACKAGES.get(gl, " ".join(GL_PACKAGES.values()))
        raise RenderError(
            f"cannot create an offscreen OpenGL context with MUJOCO_GL={gl or '(unset)'} "
            f"({type(exc).__name__}: {' '.join(str(exc).split())}); use --gl egl or --gl osmesa and install: "
            f"apt-get install {packages}"
        ) from None


def legend(log: EpisodeLog) -> list[tuple[tuple[float, float, float], str]]:
    """The key to what a frame of ``log`` draws (only what this log has)."""
    rows = [(PATH_RGBA[:3], "reference path")]
    if log.extras.get("horizon") is not None and len(log.extras["horizon"]):
        rows.append((HORIZON_RGBA[:3], "MPPI horizon"))
    if "tyre_force" in log.extras:
        rows += [(slip_colour(0.0)[:3], "tyre force, low slip"), (slip_colour(PEAK_SLIP)[:3], "tyre force, peak slip")]
    if "road" in log.extras or "gust" in log.extras:
        rows.append((DISTURBANCE_RGBA[:3], "road motion" if "road" in log.extras else "gust force"))
    return rows


def overlay_for(log: EpisodeLog, label: str, height: int) -> Overlay:
    """The text on a ``height``-px-tall panel of ``log``: its label, the time, the legend."""
    return Overlay(label=label, legend=legend(log), height=max(8, height // 22))


def _frames(model, renderer, log: EpisodeLog, path: Path, fps: int, camera: str, length: int, label: str = ""):
    """``length`` RGB frames of ``log`` (the last state held once the episode has ended), each
    with ``label``, the simulated time and the legend written on it (:mod:`mjx_vehicle.overlay`)."""
    import mujoco

    if "qpos" not in log.extras:
        raise UsageError("this episode has no recorded qpos (only MuJoCo plants can be rendered)")
    view = _camera(model, camera)
    data = mujoco.MjData(model)
    qpos, horizon = log.extras["qpos"], log.extras.get("horizon")
    duration = float(log.meta.get("duration", log.t[-1]))
    from mjx_vehicle.plants.terrain import Terrain

    ground = Terrain.from_model(model)
    line = above_ground(ground, path.polyline(0.0, duration, step=0.1), 0.03)
    indices = frame_indices(log, fps)
    overlay = overlay_for(log, label, renderer.height)
    for k in range(length):
        i = indices[min(k, len(indices) - 1)]
        data.qpos[:] = qpos[i]
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=view)
        _add_polyline(renderer.scene, line, width=0.06, rgba=PATH_RGBA)
        if horizon is not None and len(horizon):
            predicted = above_ground(ground, horizon[min(i, len(horizon) - 1)][:, POSITION], 1.7)
            _add_polyline(renderer.scene, predicted, width=0.05, rgba=HORIZON_RGBA)
        rear = above_ground(ground, log.state[i : i + 1, [X, Y]], 0.0)[0]
        add_forces(renderer.scene, log.extras, i, rear)
        frame = np.array(renderer.render())
        overlay.apply(frame, float(log.t[i]))
        yield frame


def _encode(frames, width: int, height: int, fps: int, file: str | FilePath) -> int:
    """Pipe RGB frames through ffmpeg (H.264) into ``file``, atomically; the number of frames."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RenderError("ffmpeg not found: install it (apt-get install ffmpeg)")
    count = 0
    with atomic_path(file) as tmp:
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}"]
        cmd += ["-r", str(fps), "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-r", str(fps), str(tmp)]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            for frame in frames:
                proc.stdin.write(frame.tobytes())
                count += 1
        finally:
            proc.stdin.close()
            err = proc.stderr.read().decode(errors="replace")
            code = proc.wait()
        if code != 0:
            raise RenderError(f"ffmpeg failed: {' '.join(err.split())[:300]}")
    return count


def _check_size(width: int, height: int) -> None:
    if width % 2 or height % 2:
        raise UsageError(f"render.width and render.height must be even for H.264, got {width}×{height}")


def render_video(
    model,
    log: EpisodeLog,
    path: Path,
    file: str | FilePath,
    config: RenderConfig,
    camera: str = "chase",
    label: str = "",
) -> int:
    """Write ``file`` (MP4, H.264) from ``log``, ``label`` (the controller) written on every frame
    with the time and a legend; returns the number of frames. Written atomically."""
    width, height, fps = config.width, config.height, config.fps
    if "qpos" not in log.extras:
        raise UsageError("this episode has no recorded qpos (only MuJoCo plants can be rendered)")
    _check_size(width, height)
    renderer = _renderer(model, width, height)
    try:
        return _encode(
            _frames(model, renderer, log, path, fps, camera, len(frame_indices(log, fps)), label),
            width,
            height,
            fps,
            file,
        )
    finally:
        renderer.close()


def render_side_by_side(
    model, logs: dict[str, EpisodeLog], path: Path, file: str | FilePath, config: RenderConfig, camera: str = "chase"
) -> int:
    """Write ``file``: the episodes ``logs`` side by side (left to right in their order), each
    ``render.width / len(logs)`` wide, in step, each labelled with its key (the controller), the
    time and a legend; an episode that ended early holds its last frame. Returns the number of frames."""
    n = len(logs)
    width, height, fps = (config.width // n) // 2 * 2, config.height, config.fps
    _check_size(width, height)
    length = max(len(frame_indices(log, fps)) for log in logs.values())
    renderer = _renderer(model, width, height)
    try:
        streams = [_frames(model, renderer, log, path, fps, camera, length, label) for label, log in logs.items()]

        def stacked():
            for frames in zip(*streams, strict=True):
                yield np.concatenate([f.copy() for f in frames], axis=1)

        return _encode(stacked(), width * n, height, fps, file)
    finally:
        renderer.close()
