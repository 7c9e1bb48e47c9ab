"""The one RK4 step shared by plants, controller rollouts and the training loss."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

Array = TypeVar("Array")  # numpy.ndarray or torch.Tensor; the step is written for both.

Dynamics = Callable[[Array, Array, float], Array]
"""``f(x [.., n], u [.., m], t) -> ẋ [.., n]``, continuous time."""


def rk4_step(f: Dynamics, x: Array, u: Array, t: float, dt: float) -> Array:
    """Advance ``ẋ = f(x, u, t)`` by ``dt`` with classical fourth-order Runge–Kutta.

    ``u`` is held constant over the step (zero-order hold, as the plant applies it).

    Args:
        f: continuous-time dynamics ``f(x, u, t) -> ẋ``.
        x: state ``[..., n]``.
        u: control ``[..., m]``, broadcastable against ``x``'s batch shape.
        t: time at the start of the step (s).
        dt: step length (s).

    Returns:
        The state after ``dt``, same shape as ``x``.
    """
    half = 0.5 * dt
    k1 = f(x, u, t)
    k2 = f(x + half * k1, u, t + half)
    k3 = f(x + half * k2, u, t + half)
    k4 = f(x + dt * k3, u, t + dt)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
