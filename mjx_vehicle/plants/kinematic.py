"""The paper's own plant: the kinematic bicycle pushed by δ(t), integrated with RK4 at dt."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjx_vehicle.bicycle import clamp_steer, erred_bicycle_derivative
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.facts import PlantFacts
from mjx_vehicle.integrators import rk4_step
from mjx_vehicle.plants.base import PLANTS, SCENARIO_DIR, Plant


@dataclass(frozen=True)
class KinematicOptions:
    """``[plant]`` keys of the kinematic plant: a known model error to learn.

    Attributes:
        drag: quadratic drag, v̇ = a − drag·v·|v| (1/m); 0 for the paper's plant.
        steer_gain: the wheels turn by steer_gain·δ, θ̇ = v tan(steer_gain·δ)/L; 1 for the paper's plant.
    """

    drag: float = 0.0
    steer_gain: float = 1.0

    def __post_init__(self):
        if self.drag < 0 or not self.steer_gain > 0:
            raise UsageError(f"plant.drag must be ≥ 0 and plant.steer_gain > 0, got {self.drag}, {self.steer_gain}")


@PLANTS.register(
    "kinematic",
    "kinematic bicycle + δ(t) added to ẋ, RK4 at dt (the paper's setting)",
    options=KinematicOptions,
    scenario_dir=SCENARIO_DIR / "kinematic",
    default_scenario="paper",
)
class KinematicPlant(Plant):
    """ẋ = f_nom(x, u) + δ(t), RK4 over each control period, a and ω clamped to their bounds,
    δ clamped to δ_max.

    Args:
        params: vehicle parameters.
        disturbance: δ(t) added to ẋ: ``velocity`` and ``road`` mode are the same thing for a kinematic
            model (a bicycle that rolls on a moving road gains the road's velocity); ``force`` is refused.
        options: drag and steering-gain errors (none by default).
    """

    bicycle = True
    pose_invariant = True

    def __init__(self, params: VehicleParams, disturbance: Disturbance, options: KinematicOptions | None = None):
        if disturbance.enabled and disturbance.mode not in ("velocity", "road"):
            raise UsageError(
                f"plant kinematic takes disturbance.mode 'velocity' or 'road' (δ added to ẋ), got {disturbance.mode!r}"
            )
        options = options or KinematicOptions()
        self.params = params
        self.disturbance = disturbance
        self.drag, self.steer_gain = options.drag, options.steer_gain
        self._state = np.zeros(5)
        self._time = 0.0

    @property
    def time(self) -> float:
        return self._time

    def facts(self) -> PlantFacts:
        """The bicycle plus δ(t) with its steering gain and drag (1 and 0: the paper's plant)."""
        return PlantFacts(self.bicycle, self.steer_gain, self.drag, self.disturbance)

    def derivative(self, x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        drift = self.disturbance.drift(t)
        return erred_bicycle_derivative(x, u, self.params.wheelbase, drift, self.steer_gain, self.drag)

    def reset(self, seed: int, state: np.ndarray) -> np.ndarray:
        """The plant is deterministic; ``seed`` is accepted for the shared protocol."""
        self._state = clamp_steer(np.asarray(state, dtype=float), self.params.delta_max)
        self._time = 0.0
        return self._state.copy()

    def place(self, state: np.ndarray, time: float) -> np.ndarray:
        """At ``state`` at time ``time`` (s): the whole state of this plant, so exactly where it would be."""
        self.reset(0, state)
        self._time = float(time)
        return self._state.copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        u = np.clip(np.asarray(u, dtype=float), self.params.u_min, self.params.u_max)
        x = rk4_step(self.derivative, self._state, u, self._time, self.params.dt)
        self._state = clamp_steer(x, self.params.delta_max)
        self._time += self.params.dt
        return self._state.copy()
