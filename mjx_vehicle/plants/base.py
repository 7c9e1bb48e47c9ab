"""The Plant protocol: what the closed loop drives. Numpy in, numpy out."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mjx_vehicle.conventions import VehicleParams


@dataclass(frozen=True)
class PlantConfig:
    """Config section ``[plant]``.

    Attributes:
        name: a registered plant (``mjx-vehicle list``).
        xml: an MJCF file for plants built from one; "" means the plant's default model.
    """

    name: str = "kinematic"
    xml: str = ""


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
