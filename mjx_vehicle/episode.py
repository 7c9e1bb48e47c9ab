"""The closed loop, in one place: plant × controller × path → :class:`EpisodeLog`."""

from __future__ import annotations

import abc
import json
import math
from dataclasses import dataclass, field
from pathlib import Path as FilePath

import numpy as np

from mjx_vehicle.conditions import offset_start
from mjx_vehicle.conventions import CONTROL_DIM, POSITION, STATE_DIM
from mjx_vehicle.errors import UsageError
from mjx_vehicle.paths import Path
from mjx_vehicle.plants.base import Plant


@dataclass
class StepInfo:
    """What a controller reports about its last ``act`` call (the episode log keeps it).

    Attributes:
        time_ms: wall time of the call (ms).
        ess: effective sample size of a sampling controller (NaN otherwise).
        cost_min, cost_mean: cost statistics over the samples (NaN when there are none).
        predicted_next: ``[5]`` the controller model's prediction of the next state, or None.
        horizon: ``[H+1, 5]`` the predicted trajectory, when the controller was asked to record it.
        extras: more per-step values to log under their names (e.g. ``fallback``, ``drift_estimate``).
    """

    time_ms: float = math.nan
    ess: float = math.nan
    cost_min: float = math.nan
    cost_mean: float = math.nan
    predicted_next: np.ndarray | None = None
    horizon: np.ndarray | None = None
    extras: dict[str, np.ndarray | float] = field(default_factory=dict)


class Controller(abc.ABC):
    """``act(state [5], t, reference) -> u [2]`` (m/s², rad/s); ``last_info`` describes the last call.

    ``record_horizon``: when set, a controller with a predictive model also reports the trajectory
    it predicts (``StepInfo.horizon``), for videos; others ignore it.
    """

    last_info: StepInfo
    record_horizon: bool = False

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget everything from the last episode (and re-seed any random generator)."""

    @abc.abstractmethod
    def act(self, state: np.ndarray, t: float, reference: Path) -> np.ndarray: ...


@dataclass(frozen=True)
class EpisodeConfig:
    """Config section ``[episode]``.

    Attributes:
        max_deviation: an episode whose car is farther than this from the path (m) ends as failed.
    """

    max_deviation: float = 5.0

    def __post_init__(self):
        if not self.max_deviation > 0:
            raise UsageError(f"episode.max_deviation must be > 0, got {self.max_deviation}")


@dataclass
class EpisodeLog:
    """Everything an episode produced. N control steps; arrays are float64.

    Attributes:
        t: ``[N+1]`` times of the states (s).
        state: ``[N+1, 5]`` plant states.
        reference: ``[N+1, 4]`` reference (x, y, θ, v) at the same times.
        control: ``[N, 2]`` controls applied (as returned by the controller).
        predicted: ``[N, 5]`` the controller's one-step prediction of ``state[i+1]`` (NaN if none).
        control_ms: ``[N]`` wall time of each controller call (ms).
        ess: ``[N]`` effective sample size of each call (NaN if not sampling-based).
        failed: whether the episode ended early.
        failure_reason: why, or "".
        meta: plant, path, controller, seed, dt and anything else worth keeping.
        extras: per-step arrays that a plant's ``record()`` (e.g. ``qpos [N+1, nq]``) or a
            controller's ``last_info`` provide: ``horizon`` (``[N, H+1, 5]``, the predicted
            trajectory) and whatever it puts in ``last_info.extras`` (e.g. ``fallback [N]``).
    """

    t: np.ndarray
    state: np.ndarray
    reference: np.ndarray
    control: np.ndarray
    predicted: np.ndarray
    control_ms: np.ndarray
    ess: np.ndarray
    failed: bool = False
    failure_reason: str = ""
    meta: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    def save(self, file: str | FilePath) -> None:
        arrays = {k: getattr(self, k) for k in ("t", "state", "reference", "control", "predicted", "control_ms", "ess")}
        np.savez(
            file,
            **arrays,
            failed=np.array(self.failed),
            failure_reason=np.array(self.failure_reason),
            meta=np.array(json.dumps(self.meta)),
            **{f"extra_{k}": v for k, v in self.extras.items()},
        )

    @classmethod
    def load(cls, file: str | FilePath) -> EpisodeLog:
        with np.load(file, allow_pickle=False) as data:
            return cls(
                **{k: data[k] for k in ("t", "state", "reference", "control", "predicted", "control_ms", "ess")},
                failed=bool(data["failed"]),
                failure_reason=str(data["failure_reason"]),
                meta=json.loads(str(data["meta"])),
                extras={k[len("extra_") :]: data[k] for k in data.files if k.startswith("extra_")},
            )


def run_episode(
    plant: Plant,
    controller: Controller,
    path: Path,
    duration: float,
    seed: int,
    episode: EpisodeConfig | None = None,
    meta: dict | None = None,
    start: np.ndarray | None = None,
) -> EpisodeLog:
    """Run the closed loop for ``duration`` seconds from the path's initial state, moved by the
    start offset ``start [4]`` (lateral m, longitudinal m, heading rad, speed m/s:
    :func:`~mjx_vehicle.conditions.offset_start`; None: none).

    The episode ends early, marked failed, when the state becomes non-finite or the car is
    farther than ``episode.max_deviation`` from the path.
    """
    episode = episode or EpisodeConfig()
    dt = plant.params.dt
    steps = round(duration / dt)
    state = plant.reset(seed, offset_start(path.initial_state(plant.params.wheelbase), start))
    controller.reset()
    distance_to_path = path.projector(0.0, duration + 1.0)
    states, controls, predicted, times_ms, ess = [state], [], [], [], []
    extras: dict[str, list] = {}

    def collect(items: dict) -> None:
        for key, value in items.items():
            extras.setdefault(key, []).append(np.asarray(value))

    collect(plant.record())
    no_prediction = np.full(STATE_DIM, np.nan)
    reason = ""
    for _i in range(steps):
        t = plant.time
        u = np.asarray(controller.act(state, t, path), dtype=float)
        info = controller.last_info
        state = plant.step(u)
        collect(plant.record())
        if info.horizon is not None:
            collect({"horizon": info.horizon})
        collect(info.extras)
        controls.append(u)
        predicted.append(no_prediction if info.predicted_next is None else np.asarray(info.predicted_next, float))
        times_ms.append(float(info.time_ms))
        ess.append(float(info.ess))
        states.append(state)
        reason = _failure(state, plant.time, distance_to_path, episode.max_deviation)
        if reason:
            break
    meta = {"path": path.name, "seed": seed, "dt": dt, "duration": duration, **(meta or {})}
    return _log(path, dt, states, controls, predicted, times_ms, ess, reason, meta, extras)


def _log(path, dt, states, controls, predicted, times_ms, ess, reason, meta, extras) -> EpisodeLog:
    """The :class:`EpisodeLog` of the per-step lists ``run_episode`` kept; failed when ``reason``."""
    state_arr = np.array(states)
    t_arr = dt * np.arange(len(state_arr))
    return EpisodeLog(
        t=t_arr,
        state=state_arr,
        reference=path.sample(t_arr),
        control=np.array(controls).reshape(-1, CONTROL_DIM),
        predicted=np.array(predicted).reshape(-1, STATE_DIM),
        control_ms=np.array(times_ms),
        ess=np.array(ess),
        failed=bool(reason),
        failure_reason=reason,
        meta=meta,
        extras={k: np.array(v) for k, v in extras.items()},
    )


def _failure(state: np.ndarray, time: float, distance_to_path, max_deviation: float) -> str:
    """Why the episode must end at this ``state`` (non-finite, or farther than ``max_deviation`` m
    from the path) at plant time ``time`` (s), or "" when it goes on."""
    if not np.isfinite(state).all():
        return f"non-finite state at t={time:.2f} s"
    deviation = float(distance_to_path(state[POSITION])[0])
    if deviation > max_deviation:
        return f"left the path by {deviation:.2f} m (> episode.max_deviation) at t={time:.2f} s"
    return ""
