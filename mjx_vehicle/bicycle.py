"""The nominal kinematic bicycle f_nom (paper Eq. 4), for numpy arrays and torch tensors.

ẋ = v cos θ,  ẏ = v sin θ,  θ̇ = v tan δ / L,  v̇ = a,  δ̇ = ω
"""

from __future__ import annotations

import numpy as np
import torch

from mjx_vehicle.conventions import ACCEL, SPEED, STEER, STEER_RATE, YAW, VehicleParams
from mjx_vehicle.integrators import rk4_step


def bicycle_derivative(x, u, wheelbase: float):
    """f_nom(x, u).

    Args:
        x: state ``[..., 5]`` (m, m, rad, m/s, rad); numpy array or torch tensor.
        u: control ``[..., 2]`` (m/s², rad/s), same type as ``x``.
        wheelbase: L (m).

    Returns:
        ẋ ``[..., 5]`` of the same type as ``x``.
    """
    lib = torch if isinstance(x, torch.Tensor) else np
    yaw, speed, steer = x[..., YAW], x[..., SPEED], x[..., STEER]
    accel, steer_rate = u[..., ACCEL], u[..., STEER_RATE]
    return lib.stack(
        (
            speed * lib.cos(yaw),
            speed * lib.sin(yaw),
            speed * lib.tan(steer) / wheelbase,
            accel.expand_as(speed) if lib is torch else np.broadcast_to(accel, speed.shape),
            steer_rate.expand_as(speed) if lib is torch else np.broadcast_to(steer_rate, speed.shape),
        ),
        -1,
    )


def erred_bicycle_derivative(x, u, wheelbase: float, drift, steer_gain: float = 1.0, drag: float = 0.0):
    """The kinematic plant's ẋ: f_nom with its own errors, plus a drift —
    ẋ = f_nom(x with δ → steer_gain·δ, u) + drift, then v̇ −= drag·v·|v|
    (the wheels turn by steer_gain·δ, θ̇ = v tan(steer_gain·δ)/L; quadratic drag in 1/m). The plant
    (numpy) and the oracle model (torch) both step it, so the oracle is the plant.

    Args:
        x: state ``[..., 5]`` (m, m, rad, m/s, rad); numpy array or torch tensor.
        u: control ``[..., 2]`` (m/s², rad/s), same type as ``x``.
        wheelbase: L (m).
        drift: added to ẋ before the drag, ``[5]`` or broadcastable, same type as ``x``.
        steer_gain, drag: the errors (1 and 0: none; then those terms are skipped, not computed).

    Returns:
        ẋ ``[..., 5]`` of the same type as ``x`` (a new array).
    """
    lib = torch if isinstance(x, torch.Tensor) else np
    if steer_gain != 1.0:
        x = lib.concatenate((x[..., :STEER], steer_gain * x[..., STEER:]), -1)
    dx = bicycle_derivative(x, u, wheelbase) + drift
    if drag:
        speed = x[..., SPEED]
        dx[..., SPEED] -= drag * speed * abs(speed)
    return dx


def clamp_steer(x, delta_max: float):
    """Return ``x`` with δ clamped to [−δ_max, δ_max] (the steering stop). Does not modify ``x``."""
    if isinstance(x, torch.Tensor):
        return torch.cat((x[..., :STEER], x[..., STEER:].clamp(-delta_max, delta_max)), -1)
    out = np.array(x, dtype=float, copy=True)
    out[..., STEER] = np.clip(out[..., STEER], -delta_max, delta_max)
    return out


def bicycle_step(x, u, params: VehicleParams, t: float = 0.0):
    """One control period of the nominal model: clamp u, RK4 over dt, clamp δ.

    Args:
        x: state ``[..., 5]``; numpy or torch.
        u: control ``[..., 2]``; same type.
        params: vehicle parameters (L, bounds, dt).
        t: start time (s); unused by the nominal model, kept for the shared signature.
    """
    lib_is_torch = isinstance(x, torch.Tensor)
    lo, hi = params.u_min, params.u_max
    if lib_is_torch:
        u = torch.clamp(u, torch.as_tensor(lo, dtype=x.dtype), torch.as_tensor(hi, dtype=x.dtype))
    else:
        u = np.clip(u, lo, hi)
    L = params.wheelbase
    x_next = rk4_step(lambda s, a, _t: bicycle_derivative(s, a, L), x, u, t, params.dt)
    return clamp_steer(x_next, params.delta_max)
