"""A plant: the kinematic bicycle whose steering rate follows the command through a first-order
lag (a steering servo) — a model error that depends on the control."""

import math
from dataclasses import dataclass

import numpy as np

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS
from mjx_vehicle.plants.kinematic import KinematicOptions, KinematicPlant


@dataclass(frozen=True)
class LaggedOptions:
    """``[plant]`` keys: ``steer_tau``, the steering servo's time constant (s)."""

    steer_tau: float = 0.15

    def __post_init__(self):
        if not self.steer_tau > 0:
            raise UsageError(f"plant.steer_tau must be > 0, got {self.steer_tau}")


@PLANTS.register(
    "lagged-kinematic", "kinematic bicycle with a lagged steering rate — from the demo plugin", options=LaggedOptions
)
class LaggedKinematicPlant(KinematicPlant):
    bicycle = False  # not the bicycle plus δ(t): oracle-mppi does not apply

    def __init__(self, params: VehicleParams, disturbance: Disturbance, options: LaggedOptions | None = None):
        super().__init__(params, disturbance, KinematicOptions())
        self.gain = 1.0 - math.exp(-params.dt / (options or LaggedOptions()).steer_tau)
        self.rate = 0.0

    def reset(self, seed: int, state: np.ndarray) -> np.ndarray:
        self.rate = 0.0
        return super().reset(seed, state)

    def step(self, u: np.ndarray) -> np.ndarray:
        a, w = np.clip(np.asarray(u, dtype=float), self.params.u_min, self.params.u_max)
        self.rate += self.gain * (w - self.rate)
        return super().step(np.array([a, self.rate]))
