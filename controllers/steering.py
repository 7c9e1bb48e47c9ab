"""``sdob-mppi``: the harmonic observer with the bicycle's steering gain estimated in the control
channel — the wheels turn by k·δ, θ̇ = v tan(k δ)/L, and k is fitted online beside δ(t)'s
sinusoids, so that a steering-gain mismatch is predicted by tan's own curve at every steering
angle MPPI samples (where ``kdob-mppi``'s one gain on the bicycle's yaw rate cannot follow it:
docs/learning.md).

The fit is a recursive prediction-error method: each step's residual against the bicycle at the
current k̂, ``r = (x_t − F_k̂(x_{t−1}, u_{t−1})) / dt``, is regressed, with forgetting and a ridge
prior (k = 1, no drift: the bicycle), on the step's sensitivity to k, ``J = ∂F_k/∂k / dt`` (by a
finite difference), and on :class:`~controllers.observers.HarmonicFit`'s features per channel.
"""

from __future__ import annotations

import numpy as np
import torch

from controllers.cost import TrackingCost
from controllers.models import DriftModel, drifts_along
from controllers.mppi import MPPI, MPPIConfig, MPPIWrapper
from controllers.observers import GAIN_BOUNDS, ObserverConfig
from mjx_vehicle.bicycle import bicycle_rk4, bicycle_trajectory
from mjx_vehicle.conventions import STATE_DIM, STATE_NAMES, STEER, VehicleParams
from mjx_vehicle.episode import StepInfo

EPSILON = 1e-4
"""The step in k of the finite difference that gives the sensitivity ∂F_k/∂k."""


def _steered(x: torch.Tensor, k) -> torch.Tensor:
    """``x [..., 5]`` (or a control ``[..., 2]``, or a drift) with its steering component times k."""
    return torch.cat((x[..., :STEER], k * x[..., STEER:]), -1) if x.shape[-1] == STATE_DIM else x * x.new_tensor([1, k])


def _unsteered(x: torch.Tensor, k) -> torch.Tensor:
    return torch.cat((x[..., :STEER], x[..., STEER:] / k), -1)


def steered_step(x, u, vehicle: VehicleParams, k, drift=None) -> torch.Tensor:
    """One RK4 step of the bicycle whose wheels turn by k·δ (the kinematic plant's ``steer_gain``),
    plus a drift ``[5]`` held over the step: the bicycle's own fused step in coordinates where the
    steering is k·δ, its rate k·δ̇ and its bound k·δ_max."""
    held = None if drift is None else _steered(torch.as_tensor(drift).to(x), k)
    out = bicycle_rk4(_steered(x, k), _steered(u, k), vehicle.wheelbase, vehicle.dt, held, k * vehicle.delta_max)
    return _unsteered(out, k)


class SteeringGainFit:
    """k and, per channel c, ``d_c = Θ_cᵀ φ(t)`` (φ as :class:`~controllers.observers.HarmonicFit`'s),
    one recursive least squares on ``p = [k − 1, Θ]``: each estimated channel c adds the equation
    ``r_c + J_c (k̂ − 1) = J_c (k − 1) + φ(t)ᵀ Θ_c`` (the step linearised in k about k̂), with the
    forgetting λ and a ridge prior ``p = 0`` worth r observations; k − 1 is clipped to
    :data:`~controllers.observers.GAIN_BOUNDS` (the wheels turn between a quarter and four times the
    bicycle's angle). Float64 on the CPU."""

    def __init__(self, config: ObserverConfig, vehicle: VehicleParams):
        self.omega = torch.tensor(config.harmonics, dtype=torch.float64)
        self.forgetting, self.ridge, self.vehicle = config.forgetting, config.ridge, vehicle
        self.rows = [i for i, name in enumerate(STATE_NAMES) if name in config.channels]
        self.reset()

    def reset(self) -> None:
        self.width = 1 + 2 * len(self.omega)
        n = 1 + STATE_DIM * self.width
        self.information = (self.ridge + 1.0 / (1.0 - self.forgetting)) * torch.eye(n, dtype=torch.float64)
        self.xi = torch.zeros(n, dtype=torch.float64)
        self.p = torch.zeros(n, dtype=torch.float64)
        self.gain = 1.0

    def features(self, t: float) -> torch.Tensor:
        phase = self.omega * t
        return torch.cat((torch.ones(1, dtype=torch.float64), torch.stack((phase.sin(), phase.cos()), 1).flatten()))

    def update(self, x: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor, t_mid: float) -> torch.Tensor:
        """Take the step ``x_prev → x`` under ``u_prev`` (its middle at ``t_mid``); returns its residual
        against the bicycle at the k̂ it was taken with."""
        dt, k = self.vehicle.dt, self.gain
        x, x_prev, u_prev = (a.detach().double().cpu()[None] for a in (x, x_prev, u_prev))
        at_k = steered_step(x_prev, u_prev, self.vehicle, k)[0]
        sensitivity = (steered_step(x_prev, u_prev, self.vehicle, k + EPSILON)[0] - at_k) / (EPSILON * dt)
        residual = (x[0] - at_k) / dt
        phi, lam = self.features(t_mid), self.forgetting
        a = torch.zeros(len(self.rows), len(self.p), dtype=torch.float64)
        for i, c in enumerate(self.rows):
            a[i, 0] = sensitivity[c]
            a[i, 1 + c * self.width : 1 + (c + 1) * self.width] = phi
        z = residual[self.rows] + sensitivity[self.rows] * (k - 1.0)
        self.information.mul_(lam).add_(a.T @ a).diagonal().add_((1.0 - lam) * self.ridge)
        self.xi.mul_(lam).add_(a.T @ z)
        self.p = torch.linalg.solve(self.information, self.xi)
        self.gain = 1.0 + float(self.p[0].clamp(*GAIN_BOUNDS))
        return residual

    def at(self, t: float) -> torch.Tensor:
        """The sinusoids' drift ``[5]`` at time t."""
        return self.p[1:].reshape(STATE_DIM, self.width) @ self.features(t)


class SteeredDriftModel(DriftModel):
    """The bicycle with the fitted steering gain k (``gain()``) plus the fitted drift held over each
    period: :func:`steered_step`, the whole horizon at once by the bicycle's fused trajectory."""

    def __init__(self, vehicle: VehicleParams, drift_at, gain):
        super().__init__(vehicle, drift_at)
        self.gain = gain

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return steered_step(x, u, self.vehicle, self.gain(), self.drift_at(t))

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
        k, vehicle = self.gain(), self.vehicle
        drift = _steered(drifts_along(self.drift_at, t, vehicle.dt, len(v)).to(x), k)[:, None]
        bound, wheelbase = k * vehicle.delta_max, vehicle.wheelbase
        return _unsteered(bicycle_trajectory(_steered(x, k), _steered(v, k), wheelbase, vehicle.dt, drift, bound), k)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float):
        yield from self.trajectory(x, v, t)


class SteeringObserverMPPI(MPPIWrapper):
    """MPPI on :class:`SteeredDriftModel`, its k and drift fitted after every step
    (:class:`SteeringGainFit`). Logs ``drift_estimate`` (the last step's fitted drift against the
    bicycle: the gain's part and the sinusoids') and ``gain_estimate`` (k)."""

    def __init__(
        self, vehicle: VehicleParams, cost: TrackingCost, config: MPPIConfig, seed: int, observer: ObserverConfig
    ):
        self.fit = SteeringGainFit(observer, vehicle)
        self.dt = vehicle.dt
        self.model = SteeredDriftModel(vehicle, lambda t: self.fit.at(t + 0.5 * self.dt), lambda: self.fit.gain)
        self.mppi = MPPI(self.model, cost, config, vehicle, seed)
        self.last_info = StepInfo()
        self.reset()

    def reset(self) -> None:
        self.mppi.reset()
        self.fit.reset()
        self.previous: tuple[torch.Tensor, torch.Tensor, float] | None = None
        self.estimate = np.zeros(STATE_DIM)

    @torch.no_grad()
    def act(self, state: np.ndarray, t: float, reference) -> np.ndarray:
        x = self.mppi.as_tensor(state)
        if self.previous is not None:
            x_prev, u_prev, t_prev = self.previous
            t_mid = t_prev + 0.5 * self.dt
            self.fit.update(x, x_prev, u_prev, t_mid)
            bare, vehicle = (x_prev.double().cpu()[None], u_prev.double().cpu()[None]), self.model.vehicle
            fitted = steered_step(*bare, vehicle, self.fit.gain) - steered_step(*bare, vehicle, 1.0)
            self.estimate = (fitted[0] / self.dt + self.fit.at(t_mid)).numpy()
        u = self.mppi.act(state, t, reference)
        self.previous = (x, self.mppi.as_tensor(u), t)
        info = self.mppi.last_info
        info.extras["drift_estimate"] = self.estimate.copy()
        info.extras["gain_estimate"] = np.array([self.fit.gain])
        self.last_info = info
        return u
