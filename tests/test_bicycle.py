"""The nominal bicycle and the shared RK4 step against closed-form motion and torchdiffeq."""

import math

import numpy as np
import pytest
import torch
from torchdiffeq import odeint

from mjx_vehicle.bicycle import bicycle_derivative, bicycle_step, erred_bicycle_derivative
from mjx_vehicle.conventions import SPEED, STEER, VehicleParams
from mjx_vehicle.integrators import rk4_step

P = VehicleParams()


def roll(x, u, steps, params=P):
    xs = [np.asarray(x, dtype=float)]
    for _ in range(steps):
        xs.append(bicycle_step(xs[-1], np.asarray(u, dtype=float), params))
    return np.array(xs)


def test_straight_line_with_constant_acceleration_is_exact():
    # RK4 is exact for polynomial motion of degree ≤ 4.
    x0 = np.array([1.0, -2.0, math.pi / 6, 2.0, 0.0])
    xs = roll(x0, [0.5, 0.0], 40)
    T = 40 * P.dt
    s = 2.0 * T + 0.5 * 0.5 * T**2
    np.testing.assert_allclose(
        xs[-1],
        [1.0 + s * math.cos(math.pi / 6), -2.0 + s * math.sin(math.pi / 6), math.pi / 6, 2.0 + 0.5 * T, 0.0],
        atol=1e-10,
    )


@pytest.mark.parametrize("steer", [0.1, 0.3, -0.5])
def test_constant_steering_gives_circle_of_radius_l_over_tan_delta(steer):
    radius = P.wheelbase / math.tan(abs(steer))
    xs = roll([0.0, 0.0, 0.0, 3.0, steer], [0.0, 0.0], 400)
    center = np.array([0.0, math.copysign(radius, steer)])
    distances = np.hypot(xs[:, 0] - center[0], xs[:, 1] - center[1])
    np.testing.assert_allclose(distances, radius, rtol=1e-6)
    # yaw rate v tan δ / L
    np.testing.assert_allclose(xs[-1, 2], 3.0 * math.tan(steer) / P.wheelbase * 400 * P.dt, rtol=1e-9)


def test_rk4_matches_torchdiffeq_dopri5():
    torch.manual_seed(0)
    x = torch.tensor([[0.0, 0.0, 0.3, 2.0, 0.1], [1.0, 2.0, -1.0, 4.0, -0.4]], dtype=torch.float64)
    controls = torch.randn(30, 2, 2, dtype=torch.float64) * torch.tensor([1.0, 0.5], dtype=torch.float64)
    ours, ref = x.clone(), x.clone()
    for k in range(len(controls)):
        u = controls[k]
        ours = rk4_step(lambda s, a, t: bicycle_derivative(s, a, P.wheelbase), ours, u, k * P.dt, P.dt)
        sol = odeint(
            lambda t, s, u=u: bicycle_derivative(s, u, P.wheelbase),
            ref,
            torch.tensor([0.0, P.dt], dtype=torch.float64),
            method="dopri5",
            rtol=1e-12,
            atol=1e-12,
        )
        ref = sol[-1]
    np.testing.assert_allclose(ours.numpy(), ref.numpy(), atol=1e-6)


def test_rk4_order_four_convergence():
    f = lambda s, a, t: bicycle_derivative(s, a, P.wheelbase)  # noqa: E731
    x0 = np.array([0.0, 0.0, 0.0, 3.0, 0.4])
    u = np.array([0.3, 0.2])

    def integrate(n):
        x = x0
        for i in range(n):
            x = rk4_step(f, x, u, i * 1.0 / n, 1.0 / n)
        return x

    exact = integrate(2048)
    e1, e2 = np.abs(integrate(8) - exact).max(), np.abs(integrate(16) - exact).max()
    assert 12 < e1 / e2 < 20  # halving h divides the error by ≈ 2⁴


def test_numpy_and_torch_batched_agree():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(64, 5)) * [5, 5, 2, 2, 0.4]
    u = rng.normal(size=(64, 2))
    ours_np = bicycle_step(x, u, P)
    ours_t = bicycle_step(torch.tensor(x), torch.tensor(u), P).numpy()
    np.testing.assert_allclose(ours_np, ours_t, atol=1e-12)
    for i in range(0, 64, 13):  # batching does not mix rows
        np.testing.assert_allclose(bicycle_step(x[i], u[i], P), ours_np[i], atol=1e-12)


def test_step_clamps_controls_and_steering():
    xs = roll([0.0, 0.0, 0.0, 1.0, 1.5], [10.0, 10.0], 20)
    assert np.all(np.abs(xs[:, 4]) <= P.delta_max + 1e-12)
    np.testing.assert_allclose(np.diff(xs[:, 3]), P.a_max * P.dt)  # |a| clamped to a_max


def _before_plant(x, u, wheelbase, drift, steer_gain, drag):
    """KinematicPlant.derivative as it was written before the shared formula (numpy, x [5])."""
    if steer_gain != 1.0:
        x = np.concatenate((x[:STEER], [steer_gain * x[STEER]]))
    dx = bicycle_derivative(x, u, wheelbase) + drift
    dx[SPEED] -= drag * x[SPEED] * abs(x[SPEED])
    return dx


def _before_oracle(x, u, wheelbase, drift, steer_gain, drag):
    """OracleModel._oracle as it was written before the shared formula (torch, x [B, 5])."""
    if steer_gain != 1.0:
        x = torch.cat((x[..., :STEER], steer_gain * x[..., STEER:]), -1)
    dx = bicycle_derivative(x, u, wheelbase) + drift
    if drag:
        speed = x[..., SPEED]
        dx = torch.cat((dx[..., :SPEED], (dx[..., SPEED] - drag * speed * speed.abs())[..., None], dx[..., STEER:]), -1)
    return dx


def _bits(a):
    """The array's bits, so that −0.0 and 0.0 differ."""
    a = a if isinstance(a, np.ndarray) else a.numpy()
    return a.view(np.int64 if a.dtype == np.float64 else np.int32)


@pytest.mark.parametrize(("steer_gain", "drag"), [(1.0, 0.0), (0.6, 0.0), (1.0, 0.05), (0.6, 0.05), (1.7, 0.3)])
def test_the_erred_bicycle_is_bit_for_bit_what_the_plant_and_the_oracle_computed(steer_gain, drag):
    """One formula for the kinematic plant's steering gain and drag (numpy) and the oracle's (torch):
    the same bits as the two expressions it replaced, on speeds of both signs, zeros and −0.0."""
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 3.0, (64, 5))
    x[:8, SPEED], x[8:16, STEER] = [0.0, -0.0, 1e-300, -1e-300, 5.0, -5.0, 40.0, -40.0], 0.0
    u = rng.normal(0.0, 1.0, (64, 2))
    u[:4, 0] = -0.0
    for drift in (np.zeros(5), np.r_[rng.normal(0.0, 0.5, 3), 0.0, 0.0]):  # δ(t)'s shape: nothing on v̇, δ̇
        for i in range(len(x)):  # the plant steps one state [5]
            ours = erred_bicycle_derivative(x[i], u[i], P.wheelbase, drift, steer_gain, drag)
            assert np.array_equal(_bits(ours), _bits(_before_plant(x[i], u[i], P.wheelbase, drift, steer_gain, drag)))
        for dtype in (torch.float64, torch.float32):  # the oracle steps a batch [B, 5]
            xt, ut, dt = (torch.as_tensor(a, dtype=dtype) for a in (x, u, drift))
            ours = erred_bicycle_derivative(xt, ut, P.wheelbase, dt, steer_gain, drag)
            before = _before_oracle(xt, ut, P.wheelbase, dt, steer_gain, drag)
            assert ours.dtype == dtype and torch.equal(ours, before) and np.array_equal(_bits(ours), _bits(before))
