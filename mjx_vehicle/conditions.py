"""An episode's *condition*: everything random in it, drawn from its seed — δ(t)'s phases
(``disturbance.random_phase``), the terrain's realisation (the plant's options, e.g. the MuJoCo
car's hills) and the start offset (section ``[condition]``, here) — so that an evaluation seed is
a condition that no choice (training, tuning) drove.

The paper's protocol is the one exception: it trains and tests at one realisation (the paper's
phase, no start offset, the fixed terrain; ``condition.draw = false`` and no random phase),
labelled :data:`PAPER_REALISATION` wherever it appears.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from mjx_vehicle.conventions import SPEED, YAW, X, Y
from mjx_vehicle.errors import UsageError

PAPER_REALISATION = "trained and tested at the paper's realisation"
"""The label of the paper's protocol (the one realisation it trains and tests at)."""

_STREAM = 0x57A27  # the start offset's own generator stream: [seed, _STREAM]


@dataclass(frozen=True)
class ConditionConfig:
    """Section ``[condition]``: what an episode's seed draws beyond δ(t)'s phases.

    Attributes:
        draw: the seed draws the terrain's realisation (where the plant has one: ``plant.terrain =
            "hills"`` with ``terrain_seed = -1``) and the start offset; false: the fixed terrain and
            no start offset (the paper's realisation; the study sets it for its runs at the paper's
            phase and for the paper's protocol).
        lateral, longitudinal: the start's offset from the path's first point, uniform in ±lateral
            m across the path (left of it positive) and ±longitudinal m along it.
        heading: the start heading's offset, uniform in ±heading (rad).
        speed: the start speed's offset, uniform in ±speed (m/s; the speed stays ≥ 0).
        Bounds of 0 switch that part off; all 0: no start offset.
    """

    draw: bool = True
    lateral: float = 0.3
    longitudinal: float = 0.3
    heading: float = 0.05
    speed: float = 0.3

    def __post_init__(self):
        for key in ("lateral", "longitudinal", "heading", "speed"):
            value = getattr(self, key)
            if not (value >= 0 and math.isfinite(value)):
                raise UsageError(f"condition.{key} must be a finite bound ≥ 0 (0: off), got {value}")
        if self.heading > math.pi / 4 or self.lateral > 2.0 or self.longitudinal > 5.0:
            raise UsageError(
                "condition bounds too large for tracking to start sensibly: heading ≤ π/4 rad, "
                f"lateral ≤ 2 m, longitudinal ≤ 5 m; got {self.heading}, {self.lateral}, {self.longitudinal}"
            )

    @property
    def bounds(self) -> np.ndarray:
        """``[4]``: (lateral m, longitudinal m, heading rad, speed m/s)."""
        return np.array([self.lateral, self.longitudinal, self.heading, self.speed])

    def start_offset(self, seed: int) -> np.ndarray:
        """``[4]`` the start offset of an episode of ``seed`` (lateral, longitudinal, heading,
        speed), uniform within :attr:`bounds` from the generator ``[seed, _STREAM]``; zeros when
        not drawn or every bound is 0."""
        if not self.draw or not self.bounds.any():
            return np.zeros(4)
        return np.random.default_rng([seed, _STREAM]).uniform(-1.0, 1.0, 4) * self.bounds


def offset_start(state: np.ndarray, offset: np.ndarray | None) -> np.ndarray:
    """``state [5]`` (the path's start) moved by ``offset [4]`` (:meth:`ConditionConfig.start_offset`)
    in the path's frame at that state; the speed stays ≥ 0."""
    state = np.array(state, dtype=float)
    if offset is None or not np.any(offset):
        return state
    lateral, longitudinal, heading, speed = (float(v) for v in offset)
    c, s = math.cos(state[YAW]), math.sin(state[YAW])
    state[X] += longitudinal * c - lateral * s
    state[Y] += longitudinal * s + lateral * c
    state[YAW] += heading
    state[SPEED] = max(0.0, state[SPEED] + speed)
    return state


def elements_id(elements: dict) -> str:
    """A short id of a condition's random elements (floats to 1e-9): equal elements, equal ids."""

    def rounded(v):
        if isinstance(v, float):
            return round(v, 9) + 0.0  # no −0
        if isinstance(v, list | tuple):
            return [rounded(x) for x in v]
        return v

    text = json.dumps({k: rounded(v) for k, v in elements.items()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10] if elements else "none"
