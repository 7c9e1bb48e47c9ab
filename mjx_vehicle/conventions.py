"""State and control layout, units, angle wrapping and vehicle parameters.

State ``x = [x, y, θ, v, δ]``: rear-axle position (m, world frame), yaw θ (rad, CCW from +x),
forward speed v (m/s, body frame), bicycle-equivalent steering angle δ (rad).
Control ``u = [a, ω]``: longitudinal acceleration (m/s²), steering rate (rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mjx_vehicle.errors import UsageError

STATE_DIM = 5
CONTROL_DIM = 2
X, Y, YAW, SPEED, STEER = range(STATE_DIM)
POSITION = slice(X, Y + 1)
POSE = slice(X, YAW + 1)
ACCEL, STEER_RATE = range(CONTROL_DIM)
TWO_PI = 2.0 * math.pi
STATE_NAMES = ("x", "y", "yaw", "speed", "steer")
STATE_UNITS = ("m", "m", "rad", "m/s", "rad")
CONTROL_NAMES = ("accel", "steer_rate")
CONTROL_UNITS = ("m/s^2", "rad/s")


DT_RANGE = (1e-3, 1.0)
"""The control periods ``vehicle.dt`` may take (s)."""


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle limits and the control period. Defaults are the paper's Table I.

    Attributes:
        wheelbase: L (m).
        a_max: bound on |a| (m/s²).
        delta_max: bound on |δ| (rad).
        steer_rate_max: bound on |ω| (rad/s). Table I gives none; 2 rad/s keeps Σ's exploration
            (std 0.71 rad/s) mostly unclipped while staying physically plausible.
        dt: control period (s), in [:data:`DT_RANGE`]: a period of a microsecond would mean
            millions of control steps per simulated minute, and one over a second is no closed loop.
    """

    wheelbase: float = 2.5
    a_max: float = 2.0
    delta_max: float = 1.571
    steer_rate_max: float = 2.0
    dt: float = 0.05

    def __post_init__(self):
        for key in ("wheelbase", "a_max", "delta_max", "steer_rate_max", "dt"):
            if not 0 < getattr(self, key) <= 1e6:  # and representable in float32 (the rollouts' dtype)
                raise UsageError(f"vehicle.{key} must be in (0, 1e6], got {getattr(self, key)}")
        low, high = DT_RANGE
        if not low <= self.dt <= high:
            raise UsageError(f"vehicle.dt must be a control period in [{low:g}, {high:g}] s, got {self.dt:g}")

    @property
    def u_min(self) -> np.ndarray:
        return np.array([-self.a_max, -self.steer_rate_max])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.a_max, self.steer_rate_max])


def wrap_angle(angle):
    """Wrap angles to (−π, π]. Works on floats, numpy arrays and torch tensors alike.

    ``%`` takes the sign of the divisor for all three, so ``(π − θ) mod 2π ∈ [0, 2π)``.
    """
    return math.pi - (math.pi - angle) % TWO_PI
