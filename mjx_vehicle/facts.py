"""What a plant tells a controller about itself (:class:`PlantFacts`): the little that a
controller may know of the world beyond the state it measures — read by ``oracle-mppi``, the
ceiling that knows the plant's own model. Each plant gives its facts (``Plant.facts()``); a
controller never sees the plant itself."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mjx_vehicle.disturbance import Disturbance

GROUND_KEYS = ("grade", "bank")
"""The keys of ``Plant.measure()`` that a ``car``-input residual reads."""


def measured_ground(measurements: dict) -> np.ndarray:
    """``[2]``: the grade and bank of a plant's ``measure()`` (0 where it has none: flat)."""
    return np.array([float(measurements.get(k, 0.0)) for k in GROUND_KEYS])


@dataclass(frozen=True)
class PlantFacts:
    """A plant's known facts; the defaults are a plant that tells nothing (not the bicycle).

    Attributes:
        bicycle: the plant *is* the kinematic bicycle moved by δ(t) added to ẋ (``Plant.bicycle``),
            so that the bicycle plus δ(t) is its model.
        steer_gain: the wheels turn by steer_gain·δ (1: the bicycle's).
        drag: quadratic drag, v̇ = a − drag·v·|v| (1/m; 0: the bicycle's).
        disturbance: the δ(t) realisation the plant applies, which only the oracle may read; None
            where the plant does not tell it.
        sensors: ``sensors() -> dict``, the plant's measurements now (``Plant.measure()``: what a
            car's own sensors read, e.g. the IMU's ``grade`` and ``bank``); None: it measures nothing.
        ground_map: ``ground_map(x, y, θ) -> [B, 2]``, the grade and bank that the car would have at
            those poses on the plant's known ground (its map: what ``residual.terrain = "map"``
            reads); None where the plant has no map to tell.
    """

    bicycle: bool = False
    steer_gain: float = 1.0
    drag: float = 0.0
    disturbance: Disturbance | None = None
    sensors: Callable[[], dict] | None = None
    ground_map: Callable | None = None
