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


_RK4_CONSTANTS: dict = {}


def _rk4_constants(dtype, device, dt: float) -> tuple:
    """The RK4 step's coefficients as tensors (cached per dtype, device and dt): the times of the
    stages at which v and δ are needed (1, 2 = 3, 4), the yaw's stage offsets, the phase shift
    that turns a cosine into a sine, and the weights of the position and yaw sums."""
    key = (dtype, device, dt)
    if key not in _RK4_CONSTANTS:
        half, sixth = 0.5 * dt, dt / 6.0

        def tensor(v):
            return torch.tensor(v, dtype=dtype, device=device)

        _RK4_CONSTANTS[key] = (
            tensor([[0.0], [half], [dt]]),
            tensor([[half], [half], [dt]]),
            tensor([[[0.0]], [[0.5 * np.pi]]]),
            tensor([[sixth], [2.0 * sixth], [2.0 * sixth], [sixth]]),
            tensor([sixth, 4.0 * sixth, sixth]),
        )
    return _RK4_CONSTANTS[key]


def bicycle_rk4(x: torch.Tensor, u: torch.Tensor, wheelbase: float, dt: float, drift=None, delta_max=None):
    """One classical RK4 step of ``f_nom(x, u) + drift`` for torch tensors (``drift [..., 5]`` or
    ``[5]``, constant over the step; None: 0), then δ clamped to ±``delta_max`` (None: not) —
    :func:`~mjx_vehicle.integrators.rk4_step` of :func:`bicycle_derivative`, written out.

    v̇ and δ̇ are constant over the step, so v and δ are exact at every stage, and stages 2 and 3
    share θ̇ (which does not depend on θ): the speeds, steering angles and yaw rates of the three
    distinct stages are one ``[3, B]`` tensor each, the four stages' yaws one ``[4, B]``, and their
    cosines and sines one cosine of ``[2, 4, B]`` (sin θ = cos(θ − π/2)) — about 25 tensor
    operations instead of the generic step's four evaluations of the ``[B, 5]`` derivative, in
    the rollouts' hottest loop; the same numbers as the generic step to rounding (a test).
    """
    at, yaw_at, shift, weights, yaw_weights = _rk4_constants(x.dtype, x.device, dt)
    state = x.reshape(-1, x.shape[-1]).T  # [5, B]
    control = u.reshape(-1, u.shape[-1]).T
    accel, steer_rate = control[0], control[1]
    if drift is not None:
        d = torch.as_tensor(drift, dtype=x.dtype, device=x.device)
        d = d.reshape(-1, d.shape[-1]).T  # [5, B] or [5, 1]
        accel, steer_rate = accel + d[3], steer_rate + d[4]
    yaw = state[2]
    speed = torch.addcmul(state[3], at, accel)  # [3, B]: v at stage 1, stages 2 and 3, stage 4
    steer = torch.addcmul(state[4], at, steer_rate)
    rate = speed * torch.tan(steer) / wheelbase  # θ̇ at the same stages
    if drift is not None:
        rate = rate + d[2]
    yaws = torch.cat((yaw[None], torch.addcmul(yaw, yaw_at, rate[[0, 1, 1]])))  # θ at stages 1-4
    moved = (torch.cos(yaws - shift) * (speed[[0, 1, 1, 2]] * weights)).sum(1)  # [2, B]: Δx, Δy
    if drift is not None:
        moved = moved + dt * d[:2]
    new_steer = steer[2] if delta_max is None else steer[2].clamp(-delta_max, delta_max)
    columns = (state[0] + moved[0], state[1] + moved[1], yaw + yaw_weights @ rate, speed[2], new_steer)
    return torch.stack(columns, -1).reshape(x.shape)


def bicycle_trajectory(x: torch.Tensor, v: torch.Tensor, wheelbase: float, dt: float, drift=None, delta_max=None):
    """The states ``[H, B, 5]`` after each of the controls ``v [H, B, 2]`` from ``x [B, 5]``: H steps
    of :func:`bicycle_rk4` (``drift [H, B|1, 5]``, one per step, or None), computed for all H at once
    (:func:`bicycle_columns`; a view of its ``[5, H, B]``)."""
    columns = None if drift is None else torch.as_tensor(drift, dtype=x.dtype, device=x.device).movedim(-1, 0)
    return bicycle_columns(x, v, wheelbase, dt, columns, delta_max).movedim(0, -1)


def bicycle_columns(
    x: torch.Tensor, v: torch.Tensor, wheelbase: float, dt: float, drift=None, delta_max=None, post=None
):
    """:func:`bicycle_trajectory` state component first: ``[5, H, B]``, the drift ``[5, H, B|1]``;
    ``post [5, H, B|1]``, when given, is added as ``dt·post`` after each step (δ clamped again), as
    :class:`~controllers.guard.ObservedModel` adds its observer's estimate to a model's step.

    The bicycle is triangular: v and δ integrate the controls, θ̇ = v tan δ / L does not depend on
    x, y or θ, and the position's increments depend on θ but not on x and y. So the speeds are a
    cumulative sum, the steering another (clamped at the stop step by step, two ``[B]`` operations a
    step, where some sample reaches it), the yaw rates of every step's three distinct stages one
    ``[3, H, B]`` tensor, the yaws a cumulative sum, and the positions another — about 30 tensor
    operations for the whole horizon instead of 25 per step. The same numbers as stepping
    :func:`bicycle_rk4` to rounding (a test); MPPI's nominal, observer and plan-held rollouts use it.
    """
    at, yaw_at, _, weights, yaw_weights = _rk4_constants(x.dtype, x.device, dt)
    accel, steer_rate = v[..., 0], v[..., 1]  # [H, B]
    if drift is not None:
        accel, steer_rate = accel + drift[3], steer_rate + drift[4]
    if post is not None:
        post = post.expand(-1, len(v), -1)  # one per step, as the stop's loop reads it
    moving = accel if post is None else accel + post[3]
    turning = steer_rate if post is None else steer_rate + post[4]
    speeds = x[:, 3] + torch.cumsum(dt * moving, 0)  # v after each step, [H, B]
    speed0 = torch.cat((x[None, :, 3], speeds[:-1]))  # v at each step's start
    steers = torch.cat((x[None, :, 4], x[:, 4] + torch.cumsum(dt * turning, 0)))  # δ after each step, [H + 1, B]
    if delta_max is not None and bool((steers.abs() > delta_max).any()):  # the steering stop: step by step
        steers = [x[:, 4]]
        for k in range(len(v)):
            steer = torch.addcmul(steers[-1], at[2], steer_rate[k]).clamp(-delta_max, delta_max)
            if post is not None:
                steer = torch.addcmul(steer, at[2], post[4, k]).clamp(-delta_max, delta_max)
            steers.append(steer)
        steers = torch.stack(steers)
    steer0 = steers[:-1]
    speed = torch.addcmul(speed0, at[:, :, None], accel)  # [3, H, B]: at stage 1, stages 2 and 3, stage 4
    rate = speed * torch.tan(torch.addcmul(steer0, at[:, :, None], steer_rate)) / wheelbase
    if drift is not None:
        rate = rate + drift[2]
    turned = torch.tensordot(yaw_weights, rate, 1)  # [H, B]: each step's Δθ
    yaws = x[:, 2] + torch.cumsum(turned if post is None else turned + dt * post[2], 0)  # θ after each step
    yaw0 = torch.cat((x[None, :, 2], yaws[:-1]))
    stages = torch.cat((yaw0[None], torch.addcmul(yaw0, yaw_at[:, :, None], rate[[0, 1, 1]])))  # [4, H, B]
    ds = speed[[0, 1, 1, 2]] * weights[:, :, None]  # [4, H, B]: each stage's weighted speed
    moved = torch.stack(((torch.cos(stages) * ds).sum(0), (torch.sin(stages) * ds).sum(0)))  # [2, H, B]
    if drift is not None:
        moved = moved + dt * drift[:2]
    if post is not None:
        moved = moved + dt * post[:2]
    position = x[:, :2].T[:, None] + torch.cumsum(moved, 1)
    return torch.stack((position[0], position[1], yaws, speeds, steers[1:]))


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
