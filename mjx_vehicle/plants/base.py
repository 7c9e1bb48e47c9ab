"""The Plant base: what the closed loop drives. Numpy in, numpy out."""

from __future__ import annotations

import abc

import numpy as np

from mjx_vehicle.conventions import VehicleParams


class Plant(abc.ABC):
    """A system advanced one control period at a time.

    A plant is built as ``cls(params, disturbance, options)``: the vehicle limits and control period,
    the disturbance realisation it applies, and its own options dataclass (registered with it in
    :data:`mjx_vehicle.plants.PLANTS`).

    ``reset(seed, state)`` puts it at ``state [5]`` (m, m, rad, m/s, rad) at t = 0 and returns the
    state it actually reached; ``step(u [2])`` applies u for ``params.dt`` and returns the new state.

    Optional surface, with defaults here:
        renderable: ``(MjModel, MjData)`` for plants that can be drawn, else None.
        record(): per-step arrays the episode log keeps (e.g. ``qpos`` for videos).
    """

    params: VehicleParams
    renderable = None

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Simulated time since the last reset (s)."""

    @abc.abstractmethod
    def reset(self, seed: int, state: np.ndarray) -> np.ndarray: ...

    @abc.abstractmethod
    def step(self, u: np.ndarray) -> np.ndarray: ...

    def record(self) -> dict[str, np.ndarray]:
        """What the episode log keeps of this instant beyond the state (nothing by default)."""
        return {}
