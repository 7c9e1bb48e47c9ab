"""How wrong the nominal kinematic bicycle is about a plant, from an episode log.

For every step t of a log the nominal model predicts the state one step ahead and H steps ahead
(the bicycle rolled out open loop under the controls the plant actually received), and the same
with the realised δ(t) added to ẋ (the "δ-known" model, what ``oracle-mppi`` rolls out). The
nominal model's error is the whole mismatch; what is left when δ(t) is known is the part that is a
property of the plant (tyre slip, servo lag, actuator limits) rather than of the clock.
"""

from __future__ import annotations

import itertools

import numpy as np

from mjx_vehicle.bicycle import bicycle_derivative, clamp_steer
from mjx_vehicle.conventions import SPEED, STATE_DIM, YAW, VehicleParams, wrap_angle
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.integrators import rk4_step


def predict(states, controls, times, vehicle: VehicleParams, disturbance: Disturbance | None = None, steps=1):
    """The bicycle's prediction ``[M, 5]`` of ``states[i + steps]`` from ``states[i]`` under
    ``controls[i : i + steps]``, for every i with i + steps ≤ N (N controls; the controls clamped to
    the bounds, as the plants clamp them). With ``disturbance`` its δ(t) is added to ẋ."""
    n = len(controls) - steps + 1
    x = np.array(states[:n], dtype=float)

    def f(s, a, t):
        dx = bicycle_derivative(s, a, vehicle.wheelbase)
        return dx if disturbance is None else dx + disturbance.drift_at(t)

    for k in range(steps):
        u = np.clip(controls[k : k + n], vehicle.u_min, vehicle.u_max)
        x = clamp_steer(rk4_step(f, x, u, times[k : k + n], vehicle.dt), vehicle.delta_max)
    return x


def prediction_errors(
    log: EpisodeLog, vehicle: VehicleParams, disturbance: Disturbance | None = None, steps: int = 1
) -> np.ndarray:
    """``[M, 5]`` errors x_{t+steps} − prediction (yaw wrapped) over the log; with ``disturbance``
    the prediction knows the realised δ(t)."""
    pred = predict(log.state, log.control, log.t, vehicle, disturbance, steps)
    err = log.state[steps : steps + len(pred)] - pred
    err[:, YAW] = wrap_angle(err[:, YAW])
    return err


def lateral_acceleration(log: EpisodeLog) -> np.ndarray:
    """``[N]`` v·θ̇ at each control step (m/s²), from the logged speed and yaw."""
    dt = float(log.meta.get("dt", np.diff(log.t).mean()))
    yaw_rate = np.diff(log.state[:, YAW]) / dt
    return log.state[:-1, SPEED] * yaw_rate


def binned_rms(values: np.ndarray, errors: np.ndarray, edges: np.ndarray) -> list[dict]:
    """RMS of ``errors [M, 5]`` per bin of ``values [M]`` (bins ``[edges[i], edges[i+1])``)."""
    rows = []
    for lo, hi in itertools.pairwise(edges):
        mask = (values >= lo) & (values < hi)
        rms = np.sqrt(np.mean(errors[mask] ** 2, axis=0)) if mask.any() else np.full(STATE_DIM, np.nan)
        rows.append({"low": float(lo), "high": float(hi), "count": int(mask.sum()), "rms": rms.tolist()})
    return rows
