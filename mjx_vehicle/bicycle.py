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


def bicycle_rk4(x: torch.Tensor, u: torch.Tensor, wheelbase: float, dt: float, drift=None, delta_max=None):
    """One classical RK4 step of ``f_nom(x, u) + drift`` for torch tensors (``drift [..., 5]`` or
    ``[5]``, constant over the step; None: 0), then δ clamped to ±``delta_max`` (None: not) —
    :func:`~mjx_vehicle.integrators.rk4_step` of :func:`bicycle_derivative`, written out.

    v̇ and δ̇ are constant over the step, so v and δ are exact at every stage, and stages 2 and 3
    share θ̇ (which does not depend on θ): three tangents and four sines and cosines on columns
    instead of four evaluations of the whole ``[B, 5]`` derivative — fewer tensor operations in the
    rollouts' hottest loop, the same numbers as the generic step to rounding (a test).
    """
    pos_x, pos_y, yaw, speed, steer = x.unbind(-1)
    accel, steer_rate = u[..., 0], u[..., 1]
    if drift is not None:
        dx, dy, dyaw, dv, dsteer = torch.as_tensor(drift, dtype=x.dtype, device=x.device).unbind(-1)
        accel, steer_rate = accel + dv, steer_rate + dsteer
    half, sixth = 0.5 * dt, dt / 6.0
    v_mid, v_end = speed + half * accel, speed + dt * accel
    s_mid, s_end = steer + half * steer_rate, steer + dt * steer_rate
    r1 = speed * torch.tan(steer) / wheelbase
    r2 = v_mid * torch.tan(s_mid) / wheelbase  # θ̇ at stages 2 and 3
    r4 = v_end * torch.tan(s_end) / wheelbase
    if drift is not None:
        r1, r2, r4 = r1 + dyaw, r2 + dyaw, r4 + dyaw
    yaw2, yaw3, yaw4 = yaw + half * r1, yaw + half * r2, yaw + dt * r2
    new_x = speed * torch.cos(yaw) + 2.0 * v_mid * (torch.cos(yaw2) + torch.cos(yaw3)) + v_end * torch.cos(yaw4)
    new_y = speed * torch.sin(yaw) + 2.0 * v_mid * (torch.sin(yaw2) + torch.sin(yaw3)) + v_end * torch.sin(yaw4)
    if drift is not None:
        new_x, new_y = new_x + 6.0 * dx, new_y + 6.0 * dy
    new_steer = s_end if delta_max is None else s_end.clamp(-delta_max, delta_max)
    columns = (pos_x + sixth * new_x, pos_y + sixth * new_y, yaw + sixth * (r1 + 4.0 * r2 + r4), v_end, new_steer)
    return torch.stack(columns, -1)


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
