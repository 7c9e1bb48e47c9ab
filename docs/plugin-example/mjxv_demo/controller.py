"""A controller that is not MPPI: pure pursuit on a point of the reference ahead in time, with a
proportional speed loop."""

import math
import time
from dataclasses import dataclass

import numpy as np

from controllers.registry import CONTROLLERS
from controllers.task import Settings, Task
from mjx_vehicle.conventions import SPEED, STEER, YAW, X, Y
from mjx_vehicle.episode import Controller, StepInfo
from mjx_vehicle.paths import Path


@dataclass(frozen=True)
class PurePursuitOptions:
    """``[controller]`` keys: ``lookahead`` (s along the reference), ``steer_gain`` (1/s), ``speed_gain`` (1/s)."""

    lookahead: float = 1.0
    steer_gain: float = 4.0
    speed_gain: float = 1.5


class PurePursuit(Controller):
    def __init__(self, settings: Settings):
        self.vehicle, self.options = settings.vehicle, settings.options
        self.last_info = StepInfo()

    def reset(self) -> None:
        self.last_info = StepInfo()

    def act(self, state: np.ndarray, t: float, reference: Path) -> np.ndarray:
        start = time.perf_counter()
        o, L = self.options, self.vehicle.wheelbase
        target = reference.sample([t + o.lookahead])[0]
        dx, dy = target[X] - state[X], target[Y] - state[Y]
        alpha = math.atan2(dy, dx) - state[YAW]
        distance = max(math.hypot(dx, dy), 1e-3)
        delta = math.atan2(2.0 * L * math.sin(alpha), distance)
        speed = reference.sample([t])[0][SPEED]
        u = np.array([o.speed_gain * (speed - state[SPEED]), o.steer_gain * (delta - state[STEER])])
        u = np.clip(u, self.vehicle.u_min, self.vehicle.u_max)
        self.last_info = StepInfo(time_ms=1e3 * (time.perf_counter() - start))
        return u


@CONTROLLERS.register(
    "pure-pursuit", "pure pursuit with a speed loop — from the demo plugin", options=PurePursuitOptions
)
def pure_pursuit(task: Task, settings: Settings) -> PurePursuit:
    """Needs nothing of the task: not the cost, the horizon, nor the plant's facts (``task.plant``)."""
    return PurePursuit(settings)
