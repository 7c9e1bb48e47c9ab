"""The disturbance-observer baseline: an online, filtered residual estimate held over the horizon."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from controllers.cost import TrackingCost
from controllers.models import DriftModel, PredictiveModel
from controllers.mppi import MPPI, MPPIConfig, MPPIWrapper
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.episode import StepInfo
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class ObserverConfig:
    """Section ``[observer]``: the disturbance observer's filter gain α ∈ (0, 1]."""

    alpha: float = 0.3

    def __post_init__(self):
        if not 0 < self.alpha <= 1:
            raise UsageError(f"observer.alpha must be in (0, 1], got {self.alpha}")


class DisturbanceObserverMPPI(MPPIWrapper):
    """MPPI with a disturbance observer: an online, filtered estimate of the residual held constant
    over the horizon.

    After each step the residual ``r = (x_t − F_nom(x_{t−1}, u_{t−1})) / dt`` is low-pass filtered,
    ``d ← (1 − α) d + α r``, and MPPI rolls out ``f_nom + d``.
    """

    def __init__(self, vehicle: VehicleParams, cost: TrackingCost, config: MPPIConfig, seed: int, alpha: float):
        self.model = DriftModel(vehicle)
        self.mppi = MPPI(self.model, cost, config, vehicle, seed)
        self.nominal = PredictiveModel(vehicle).to(device=self.mppi.device, dtype=self.mppi.dtype)
        self.alpha, self.dt = alpha, vehicle.dt
        self.last_info = StepInfo()
        self.reset()

    def reset(self) -> None:
        self.mppi.reset()
        self.model.drift.zero_()
        self.previous: tuple[torch.Tensor, torch.Tensor, float] | None = None

    @torch.no_grad()
    def act(self, state: np.ndarray, t: float, reference) -> np.ndarray:
        x = self.mppi.as_tensor(state)
        if self.previous is not None:
            x_prev, u_prev, t_prev = self.previous
            residual = (x - self.nominal.step(x_prev[None], u_prev[None], t_prev)[0]) / self.dt
            self.model.drift.mul_(1.0 - self.alpha).add_(self.alpha * residual)
        u = self.mppi.act(state, t, reference)
        self.previous = (x, self.mppi.as_tensor(u), t)
        info = self.mppi.last_info
        info.extras["drift_estimate"] = self.model.drift.double().cpu().numpy().copy()
        self.last_info = info
        return u
