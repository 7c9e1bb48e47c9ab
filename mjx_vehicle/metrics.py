"""Metrics computed from an :class:`EpisodeLog` only (never inside the loop).

Position and yaw RMSE are against the *time-indexed* reference, as in the paper's Table II; the
cross-track error is the distance to the nearest point of the path. Control-rate statistics
describe chattering (paper Fig. 5): the acceleration rate is Δa/Δt of the commanded a (m/s³), the
steering rate Δδ/Δt of the plant's steering angle (rad/s).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import gaussian_kde, iqr

from mjx_vehicle.conventions import ACCEL, POSE, POSITION, STEER, YAW, X, Y, wrap_angle
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.paths import Path

TIMING_KEYS = ("control_ms_median", "control_ms_p95")
"""The only keys of :func:`episode_metrics` that are wall-clock measurements, not functions of
config and seed."""


def rmse(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(err)))) if len(err) else math.nan


def density_at_zero(samples: np.ndarray) -> float:
    """Gaussian-KDE density at 0 (Scott's bandwidth); NaN when the samples are degenerate."""
    samples = np.asarray(samples, dtype=float)
    if len(samples) < 3 or np.ptp(samples) < 1e-12:
        return math.nan
    return float(gaussian_kde(samples)(np.zeros(1))[0])


def control_rates(log: EpisodeLog) -> tuple[np.ndarray, np.ndarray]:
    """(Δa/Δt [N−1] in m/s³, Δδ/Δt [N] in rad/s)."""
    dt = float(log.meta.get("dt", np.diff(log.t).mean()))
    return np.diff(log.control[:, ACCEL]) / dt, np.diff(log.state[:, STEER]) / dt


def episode_metrics(log: EpisodeLog, path: Path) -> dict:
    """The ``metrics.json`` dictionary of one episode.

    Keys: ``rmse_x``, ``rmse_y`` (m), ``rmse_yaw`` (rad), ``rmse_position`` (m),
    ``cross_track_rmse``, ``cross_track_max`` (m), ``accel_rate_std``, ``accel_rate_iqr``,
    ``accel_rate_density0`` (m/s³ and s³/m), ``steer_rate_std``, ``steer_rate_iqr``,
    ``steer_rate_density0`` (rad/s and s/rad), ``control_ms_median``, ``control_ms_p95`` (ms),
    ``ess_median``, ``steps``, ``sim_time`` (s), ``fallback_steps`` and ``fallback_fraction`` (steps on
    which a guarded learned-model controller used the nominal model), ``one_step_rmse`` ([5], the
    controller model's one-step prediction error), ``failed``, ``failure_reason``.
    """
    err = log.state[:, POSE] - log.reference[:, POSE]  # the reference shares the state's first four indices
    err[:, YAW] = wrap_angle(err[:, YAW])
    cross = path.projector(0.0, float(log.meta.get("duration", log.t[-1])) + 1.0)(log.state[:, POSITION])
    accel_rate, steer_rate = control_rates(log)
    finite_ms = log.control_ms[np.isfinite(log.control_ms)]
    return {
        "rmse_x": rmse(err[:, X]),
        "rmse_y": rmse(err[:, Y]),
        "rmse_yaw": rmse(err[:, YAW]),
        "rmse_position": rmse(np.hypot(err[:, X], err[:, Y])),
        "cross_track_rmse": rmse(cross),
        "cross_track_max": float(cross.max()),
        "accel_rate_std": float(np.std(accel_rate)) if len(accel_rate) else math.nan,
        "accel_rate_iqr": float(iqr(accel_rate)) if len(accel_rate) else math.nan,
        "accel_rate_density0": density_at_zero(accel_rate),
        "steer_rate_std": float(np.std(steer_rate)) if len(steer_rate) else math.nan,
        "steer_rate_iqr": float(iqr(steer_rate)) if len(steer_rate) else math.nan,
        "steer_rate_density0": density_at_zero(steer_rate),
        "control_ms_median": float(np.median(finite_ms)) if len(finite_ms) else math.nan,
        "control_ms_p95": float(np.percentile(finite_ms, 95)) if len(finite_ms) else math.nan,
        "ess_median": float(np.nanmedian(log.ess)) if np.isfinite(log.ess).any() else math.nan,
        "steps": len(log.control),
        "sim_time": float(log.t[-1]),
        "fallback_steps": int(np.sum(log.extras["fallback"])) if "fallback" in log.extras else 0,
        "fallback_fraction": float(np.mean(log.extras["fallback"]))
        if "fallback" in log.extras and len(log.extras["fallback"])
        else 0.0,
        "one_step_rmse": one_step_rmse(log),
        "failed": bool(log.failed),
        "failure_reason": log.failure_reason,
    }


def lost(metrics: dict, band: float) -> bool:
    """The one rule for a lost episode, used everywhere (``metrics.json``'s ``lost``, the study's
    tables, comparisons and map, the observer tuning): it failed (left the path's band of
    ``episode.max_deviation`` = ``band`` m, or its state became non-finite), or its position RMSE
    against the time-indexed reference exceeds ``band`` or is not finite — then the car was farther
    than the band from its reference point at some time: it fell behind or ran ahead along the path,
    which ``failed`` (a distance to the path) does not see. A lost run is counted apart, never
    averaged into a mean."""
    position = metrics.get("rmse_position")
    return bool(metrics["failed"]) or position is None or not math.isfinite(position) or position > band


def one_step_rmse(log: EpisodeLog) -> list | None:
    """RMSE ``[5]`` of the controller's one-step predictions against the states reached (None when
    the controller predicts nothing) — how wrong its model was on this episode."""
    n = len(log.predicted)
    if n == 0 or not np.isfinite(log.predicted).all():
        return None
    return [float(v) for v in np.sqrt(np.mean((log.state[1 : n + 1] - log.predicted) ** 2, axis=0))]
