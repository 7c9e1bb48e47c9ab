"""The Plant protocol: what the closed loop drives. Numpy in, numpy out."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class PlantConfig:
    """Config section ``[plant]``.

    Attributes:
        name: a registered plant (``mjx-vehicle list``).
        xml: an MJCF file for plants built from one; "" means the plant's default model.
        mass_scale: multiplies every mass and inertia of an MJCF plant.
        friction: tyre–ground sliding friction of an MJCF plant (0: as in the file).
        wheelbase: moves an MJCF plant's steered axle to this distance (m) (0: as in the file).
        steer_kp: stiffness of an MJCF plant's steering servos (N·m/rad) (0: as in the file).
        drag: kinematic plant only: quadratic drag, v̇ = a − drag·v·|v| (1/m).
        steer_gain: kinematic plant only: the wheels turn by steer_gain·δ, θ̇ = v tan(steer_gain·δ)/L.
    """

    name: str = "kinematic"
    xml: str = ""
    mass_scale: float = 1.0
    friction: float = 0.0
    wheelbase: float = 0.0
    steer_kp: float = 0.0
    drag: float = 0.0
    steer_gain: float = 1.0

    def __post_init__(self):
        if self.drag < 0 or not self.steer_gain > 0:
            raise UsageError(f"plant.drag must be ≥ 0 and plant.steer_gain > 0, got {self.drag}, {self.steer_gain}")
        if not self.mass_scale > 0:
            raise UsageError(f"plant.mass_scale must be > 0, got {self.mass_scale}")
        for key in ("friction", "wheelbase", "steer_kp"):
            if getattr(self, key) < 0:
                raise UsageError(f"plant.{key} must be ≥ 0 (0 keeps the file's value), got {getattr(self, key)}")

    @property
    def is_mjcf_variant(self) -> bool:
        return (self.mass_scale, self.friction, self.wheelbase, self.steer_kp) != (1.0, 0.0, 0.0, 0.0)

    @property
    def is_kinematic_variant(self) -> bool:
        return (self.drag, self.steer_gain) != (0.0, 1.0)


@runtime_checkable
class Plant(Protocol):
    """A system advanced one control period at a time.

    ``reset(seed, state)`` puts it at ``state [5]`` (m, m, rad, m/s, rad) at t = 0 and returns the
    state it actually reached; ``step(u [2])`` applies u for ``params.dt`` and returns the new state.
    """

    params: VehicleParams

    @property
    def time(self) -> float: ...

    def reset(self, seed: int, state: np.ndarray) -> np.ndarray: ...

    def step(self, u: np.ndarray) -> np.ndarray: ...
