"""The path-tracking cost that MPPI minimises (paper Eq. 6 with the reference over the horizon)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mjx_vehicle.conventions import SPEED, YAW, X, Y, wrap_angle
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class CostWeights:
    """Weights of the running cost ``q`` and the terminal cost ``φ`` (config section ``[cost]``).

    q(x, r) = position·‖p − p_r‖² + yaw·wrap(θ − θ_r)² + speed·(v − v_r)²,  φ = terminal·q(x_H, r_H)
    """

    position: float = 2.0
    yaw: float = 0.5
    speed: float = 0.1
    terminal: float = 5.0

    def __post_init__(self):
        for name in ("position", "yaw", "speed", "terminal"):
            if getattr(self, name) < 0:
                raise UsageError(f"cost.{name} must be ≥ 0, got {getattr(self, name)}")


class TrackingCost:
    """Quadratic tracking cost against a time-varying reference, batched over samples.

    Args:
        weights: the cost weights.
    """

    def __init__(self, weights: CostWeights):
        self.weights = weights
        self._w = (weights.position, weights.yaw, weights.speed)

    def running(self, x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """q(x, r) for ``x [K, 5]`` and one reference ``ref [4] = (x, y, θ, v)``; returns ``[K]``."""
        return self._q(x[:, : SPEED + 1] - ref)  # the reference (x, y, θ, v) shares the state's first four indices

    def _q(self, d: torch.Tensor) -> torch.Tensor:
        """q of the errors ``d [..., 4]`` (x, y, θ, v) from the reference."""
        wp, wy, wv = self._w
        position = d[..., X].square() + d[..., Y].square()
        return wp * position + wy * wrap_angle(d[..., YAW]).square() + wv * d[..., SPEED].square()

    def terminal(self, x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """φ(x_H) for ``x [K, 5]`` against the last reference ``ref [4]``; returns ``[K]``."""
        return self.weights.terminal * self.running(x, ref)

    def total(self, states: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """Σ_k q(x_k, r_k) + φ(x_H) for the states ``[H, K, 5]`` of K rollouts against the reference
        ``ref [H, 4]``; returns ``[K]`` — :meth:`running` and :meth:`terminal` for the whole
        horizon at once."""
        q = self._q(states[..., : SPEED + 1] - ref[:, None])  # [H, K]
        return q.sum(0) + self.weights.terminal * q[-1]
