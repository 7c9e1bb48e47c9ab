"""A model of the bicycle's one-step residual on states, fitted by regression: the strong
state-only regressor against which the mismatch decomposition (``mjx-vehicle mismatch``)
measures how much of the nominal model's error a learned state-only residual could ever remove. It sees states,
controls and times, never a plant.

Shapes: N transitions, W windows of H steps; states ``[·, 5]`` (m, m, rad, m/s, rad), controls
``[·, 2]`` (m/s², rad/s), times (s).
"""

from __future__ import annotations

import numpy as np
import torch

from controllers.residuals.inputs import body_to_world, world_to_body
from mjx_vehicle.bicycle import clamp_steer
from mjx_vehicle.conventions import SPEED, STEER, YAW, X, Y, wrap_angle
from mjx_vehicle.mismatch import predict

REGRESSOR = "scikit-learn HistGradientBoostingRegressor per state component (max_iter 300), targets in the car's frame"


def features(x: np.ndarray, u: np.ndarray, pose: bool) -> np.ndarray:
    """``[N, F]``: (v, δ, a, ω), with ``pose`` also (x, y, sin θ, cos θ) before them."""
    own = (x[:, SPEED], x[:, STEER], u[:, 0], u[:, 1])
    if pose:
        return np.column_stack((x[:, X], x[:, Y], np.sin(x[:, YAW]), np.cos(x[:, YAW]), *own))
    return np.column_stack(own)


def _rotate(x: np.ndarray, vec: np.ndarray, into_body: bool) -> np.ndarray:
    """``vec``'s x, y turned into the car's frame (``into_body``) or back into the world's: the
    residuals' own rotations (:func:`~controllers.residuals.inputs.world_to_body`), on numpy arrays."""
    turn = world_to_body if into_body else body_to_world
    return turn(torch.as_tensor(x), torch.as_tensor(vec)).numpy()


class ResidualRegressor:
    """x_{t+1} = F_bicycle(x_t, u_t) + r(x_t, u_t), r fitted by gradient boosting on the one-step
    residuals of some transitions (x, y in the car's frame, so that a road that is the same
    everywhere is one function of (v, δ, u)); deterministic (fixed ``random_state``)."""

    def __init__(self, vehicle, pose: bool, seed: int = 0):
        self.vehicle, self.pose, self.seed, self.models = vehicle, pose, seed, []

    def fit(self, x: np.ndarray, u: np.ndarray, t: np.ndarray, x_next: np.ndarray) -> ResidualRegressor:
        from sklearn.ensemble import HistGradientBoostingRegressor

        err = x_next - predict(x, u, t, self.vehicle)
        err[:, YAW] = wrap_angle(err[:, YAW])
        target = _rotate(x, err, into_body=True)
        self.scale = target.std(0) + 1e-12
        phi = features(x, u, self.pose)
        self.models = [
            HistGradientBoostingRegressor(max_iter=300, random_state=self.seed).fit(phi, target[:, c] / self.scale[c])
            for c in range(target.shape[1])
        ]
        return self

    def residual(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        phi = features(x, u, self.pose)
        body = np.column_stack([m.predict(phi) * s for m, s in zip(self.models, self.scale, strict=True)])
        return _rotate(x, body, into_body=False)

    def step(self, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        u = np.clip(u, self.vehicle.u_min, self.vehicle.u_max)
        return clamp_steer(predict(x, u, t, self.vehicle) + self.residual(x, u), self.vehicle.delta_max)


def rollout(x0, controls, t0, vehicle, disturbance=None, regressor: ResidualRegressor | None = None) -> np.ndarray:
    """Where the bicycle (plus the realised δ(t) when ``disturbance`` is given, plus the regressor's
    residual when ``regressor`` is) ends ``[W, 5]`` after the controls ``[W, H, 2]`` from ``x0
    [W, 5]`` at times ``t0 [W]``: W windows at once."""
    x = np.array(x0, dtype=float)
    for k in range(controls.shape[1]):
        t = t0 + k * vehicle.dt
        if regressor is not None:
            x = regressor.step(x, controls[:, k], t)
        else:
            x = predict(x, controls[:, k], t, vehicle, disturbance, 1)
    return x
