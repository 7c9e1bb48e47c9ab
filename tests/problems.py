"""Test problems with known answers, shared by the test modules (the torchdiffeq way)."""

from __future__ import annotations

import numpy as np
import torch

from controllers.residuals import RESIDUALS
from controllers.transitions import RANDOM, Transitions
from mjx_vehicle.bicycle import bicycle_derivative
from mjx_vehicle.conventions import SPEED, STEER, YAW, VehicleParams, X, Y

P = VehicleParams()

TINY_TRAINING = (
    "--duration", "3.0", "--set", "collection.rand_episodes=2", "--set", "collection.rand_duration=2.0",
    "--set", "training.epochs=3", "--set", "collection.rounds=1", "--set", "mppi.num_samples=64",
    "--set", "residual.hidden=[16,16]",
)  # fmt: skip
"""``mjx-vehicle train`` flags for a training of a few seconds: 2 D_rand episodes, one round, 3 epochs."""


def affine_truth(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A known input-affine residual ẋ_res(x, u) ``[N, 5]``: a drift along the heading that grows
    with speed, an actuator-gain error on a and ω, a yaw bias."""
    out = np.zeros_like(x)
    out[:, X] = 0.4 * np.cos(x[:, YAW]) * np.tanh(x[:, SPEED] / 3) + 0.2 * u[:, 0]
    out[:, Y] = -0.3 * np.sin(x[:, YAW])
    out[:, YAW] = 0.1 * x[:, STEER] * u[:, 1] + 0.05
    out[:, SPEED] = -0.25 * u[:, 0]
    return out


def random_states(rng: np.random.Generator, n: int, speed=(0.5, 5.0), steer: float = 0.5) -> np.ndarray:
    """``[n, 5]`` states uniform over ±10 m, all headings, ``speed`` (m/s) and ±``steer`` (rad)."""
    return np.column_stack(
        (
            rng.uniform(-10, 10, n),
            rng.uniform(-10, 10, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(*speed, n),
            rng.uniform(-steer, steer, n),
        )
    )


def synthetic_transitions(n: int, seed: int, residual=affine_truth) -> Transitions:
    """Transitions of ẋ = f_nom + residual(x, u) (RK4 over dt) from random states and controls."""
    from mjx_vehicle.integrators import rk4_step

    rng = np.random.default_rng(seed)
    x = random_states(rng, n)
    u = rng.uniform(P.u_min, P.u_max, size=(n, 2))
    xn = rk4_step(lambda s, a, t: bicycle_derivative(s, a, P.wheelbase) + residual(s, a), x, u, 0.0, P.dt)
    return Transitions(x, u, xn, np.zeros(n), np.full(n, RANDOM), np.arange(n), np.zeros(n, dtype=int))


def com_velocity(plant):
    """(the CoM velocity [3] in the world frame, the yaw rate) of a MuJoCo car plant now."""
    import mujoco

    model, data = plant.physics.batch.get_model(0), plant.physics.batch.get_data(0)
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    chassis = plant.geometry.chassis
    return data.subtree_linvel[chassis].copy(), data.qvel[plant.geometry.dof_adr + 5]


def fitted_residual(kind: str, n: int = 64, features=("xy", "heading", "speed", "steer")):
    """A float64 residual of ``kind`` with [32, 32] layers, its normalisation fitted to random
    states (its weights are random)."""
    torch.manual_seed(0)
    cls = RESIDUALS.get(kind)
    r = cls(cls.Options(hidden=(32, 32), features=tuple(features)))
    x = torch.randn(n, 5) * torch.tensor([10.0, 10.0, 2.0, 2.0, 0.3])
    r.fit_normalisation(x, torch.randn(n, 2), torch.randn(n, 5))
    return r.double()
