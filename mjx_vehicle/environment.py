"""Every plant as a ``dm_env`` environment: path tracking for your own agent (RL or control).

It follows dm_control's ``control.Environment`` conventions: ``reset()`` and ``step(action)`` return
``dm_env.TimeStep``; the episode has a fixed length, after which the step is LAST with discount 1;
an episode that fails (the car leaves the path, or the state stops being finite) ends LAST with
discount 0; the reward is in [0, 1] (``dm_control.utils.rewards.tolerance`` of the position error).

    from mjx_vehicle.environment import load
    env = load("mujoco-car", "figure8")            # any registered plant and path, or a Path object
    step = env.reset()
    while not step.last():
        step = env.step(my_agent(step.observation))

Observation (an ordered dict, float64):
    ``state`` [5]: x, y, θ, v, δ (m, m, rad, m/s, rad) — the plant's state.
    ``reference`` [preview, 4]: the reference (x, y, θ, v) at t + dt, …, t + preview·dt.
    ``tracking_error`` [3]: state − reference now, in x, y (m) and θ (rad, wrapped).
    ``time`` []: t (s).
Action: u = [a, ω] (m/s², rad/s), bounded by the vehicle's limits (``action_spec``).
"""

from __future__ import annotations

import collections
import math

import dm_env
import numpy as np
from dm_control.utils import rewards
from dm_env import specs

from mjx_vehicle.conventions import (
    CONTROL_NAMES,
    POSE,
    POSITION,
    STATE_DIM,
    STATE_NAMES,
    YAW,
    VehicleParams,
    wrap_angle,
)
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.paths import PATHS, Path
from mjx_vehicle.plants import PLANTS, Plant, PlantConfig

REFERENCE_DIM = 4  # (x, y, θ, v): the reference shares the state's first four indices


class TrackingEnvironment(dm_env.Environment):
    """A plant following a path.

    Args:
        plant: any :class:`Plant` (it already holds its disturbance realisation).
        path: the reference.
        duration: episode length (s); a whole number of control periods.
        preview: how many future reference points the observation holds.
        max_deviation: the episode fails when the car is farther than this from the path (m).
        reward_margin: the position error (m) at which the reward has fallen to 0.1.
        seed: the plant is reset with ``seed + episode index``.
    """

    def __init__(
        self,
        plant: Plant,
        path: Path,
        duration: float = 30.0,
        preview: int = 20,
        max_deviation: float = 5.0,
        reward_margin: float = 1.0,
        seed: int = 0,
    ):
        self.plant, self.path = plant, path
        self.params: VehicleParams = plant.params
        self.steps = round(duration / self.params.dt)
        self.preview, self.max_deviation, self.reward_margin = preview, max_deviation, reward_margin
        self.seed = seed
        self._episode = -1
        self._step = 0
        self._state = np.zeros(STATE_DIM)
        self._needs_reset = True
        self._distance = path.projector(0.0, duration + 1.0)
        self._offsets = self.params.dt * np.arange(1, preview + 1)

    def reset(self) -> dm_env.TimeStep:
        self._episode += 1
        self._step = 0
        self._needs_reset = False
        self._state = self.plant.reset(self.seed + self._episode, self.path.initial_state(self.params.wheelbase))
        return dm_env.restart(self._observation())

    def step(self, action) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        u = np.clip(np.asarray(action, dtype=float).reshape(2), self.params.u_min, self.params.u_max)
        self._state = self.plant.step(u)
        self._step += 1
        observation = self._observation()
        if not np.isfinite(self._state).all():
            self._needs_reset = True
            return dm_env.termination(0.0, observation)
        reward = float(rewards.tolerance(np.linalg.norm(observation["tracking_error"][:2]), margin=self.reward_margin))
        if float(self._distance(self._state[POSITION])[0]) > self.max_deviation:
            self._needs_reset = True
            return dm_env.termination(reward, observation)
        if self._step >= self.steps:
            self._needs_reset = True
            return dm_env.truncation(reward, observation)
        return dm_env.transition(reward, observation)

    def _observation(self) -> collections.OrderedDict:
        t = self._step * self.params.dt
        now = self.path.sample(np.array([t]))[0]
        error = np.nan_to_num(self._state[POSE] - now[POSE], nan=0.0, posinf=0.0, neginf=0.0)
        error[YAW] = wrap_angle(error[YAW])
        return collections.OrderedDict(
            state=self._state.astype(float),
            reference=self.path.sample(t + self._offsets),
            tracking_error=error,
            time=np.array(t),
        )

    def observation_spec(self) -> collections.OrderedDict:
        return collections.OrderedDict(
            state=specs.Array((STATE_DIM,), float, name="state: " + ", ".join(STATE_NAMES)),
            reference=specs.Array((self.preview, REFERENCE_DIM), float, name="reference: x, y, yaw, speed"),
            tracking_error=specs.Array((3,), float, name="tracking_error: x, y, yaw"),
            time=specs.Array((), float, name="time"),
        )

    def action_spec(self) -> specs.BoundedArray:
        return specs.BoundedArray(
            (2,), float, minimum=self.params.u_min, maximum=self.params.u_max, name=", ".join(CONTROL_NAMES)
        )

    def reward_spec(self) -> specs.Array:
        return specs.BoundedArray((), float, minimum=0.0, maximum=1.0, name="reward")

    def discount_spec(self) -> specs.BoundedArray:
        return specs.BoundedArray((), float, minimum=0.0, maximum=1.0, name="discount")

    def close(self) -> None:
        pass


def load(
    plant: str = PlantConfig.name,
    path: str | Path = "figure8",
    plant_options=None,
    disturbance: Disturbance | None = None,
    vehicle: VehicleParams | None = None,
    duration: float = 30.0,
    seed: int = 0,
    **kwargs,
) -> TrackingEnvironment:
    """A registered plant on a registered path (or any :class:`Path`), as :class:`TrackingEnvironment`.

    Args:
        plant: a name from ``mjx-vehicle list``.
        path: a registered path's name, or a Path (e.g. ``load_csv_path(file)``).
        plant_options: the plant's options dataclass (e.g. ``MujocoCarOptions(xml=...)`` for another car
            file); its defaults when None.
        disturbance: δ(t) (realised for ``seed``); the paper's default when None.
        vehicle: limits and control period; Table I when None.
        duration, seed, kwargs: passed to :class:`TrackingEnvironment`.
    """
    options = PlantConfig(name=plant, options=plant_options).options
    disturbance = (disturbance or Disturbance()).realize(seed)
    the_plant = PLANTS.get(plant)(vehicle or VehicleParams(), disturbance, options)
    the_path = PATHS.get(path)() if isinstance(path, str) else path
    if not math.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    return TrackingEnvironment(the_plant, the_path, duration, seed=seed, **kwargs)
