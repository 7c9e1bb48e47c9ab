"""The learned-model guard: MPPI that falls back to the nominal model when the learned one predicts worse."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from controllers.cost import TrackingCost
from controllers.models import PlanHeldModel, PredictiveModel
from controllers.mppi import MPPI, MPPIConfig, MPPIWrapper
from controllers.observers import DriftFilter, ObserverConfig
from mjx_vehicle.bicycle import clamp_steer
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.episode import StepInfo
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class GuardConfig:
    """Section ``[guard]``: the learned-model guard (see :class:`GuardedMPPI`)."""

    enabled: bool = True
    window: int = 20
    margin: float = 0.0

    def __post_init__(self):
        if self.window < 2:
            raise UsageError(f"guard.window must be ≥ 2, got {self.window}")
        if self.margin < 0:
            raise UsageError(f"guard.margin must be ≥ 0, got {self.margin}")


class ObservedModel(PredictiveModel):
    """A model plus a drift d(t) ``[5]`` estimated online (:class:`DriftFilter`: held over the
    horizon, or extrapolated): ``x_{t+1} = clamp_δ(F(x_t, u_t) + d(t)·dt)`` — the observer's share
    of the mismatch on top of what ``inner`` predicts (a learned model: the observer estimates the
    remainder)."""

    def __init__(self, inner: PredictiveModel, observer: ObserverConfig):
        super().__init__(inner.vehicle)
        self.inner = inner
        self.filter = DriftFilter(observer, inner.vehicle.dt)  # a submodule: it moves with the model

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return clamp_steer(self.inner.step(x, u, t) + self.vehicle.dt * self.filter.at(t), self.vehicle.delta_max)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        """A plan-held inner model rolls out about its plan with the estimate added each period
        (the same states as :meth:`step` along the plan); any other, step by step."""
        if isinstance(self.inner, PlanHeldModel):
            return self.inner.rollout(x, v, t, drift_at=self.filter.at)
        return super().rollout(x, v, t)

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
        if isinstance(self.inner, PlanHeldModel):  # the whole horizon at once, not restacked from its steps
            return self.inner.trajectory(x, v, t, drift_at=self.filter.at)
        return super().trajectory(x, v, t)

    def observe(self, x: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor, t_prev: float) -> None:
        """Update the filter with ``(x − F(x_prev, u_prev)) / dt``: the part of the last step that
        ``inner`` did not predict."""
        residual = (x - self.inner.step(x_prev[None], u_prev[None], t_prev)[0]) / self.vehicle.dt
        self.filter.update(residual, t_prev)

    def reset_estimate(self) -> None:
        self.filter.reset()

    def estimate(self) -> torch.Tensor:
        """``[5]``: the drift the filter holds."""
        return self.filter.drift


class GuardedMPPI(MPPIWrapper):
    """MPPI over a learned model that falls back to the nominal model while the learned model's
    recent one-step prediction error is larger than the nominal model's.

    With ``observer`` (the ``KIND-dob-mppi`` controllers) both models carry a disturbance
    observer (:class:`ObservedModel`): the learned model predicts the part of the mismatch that
    depends on the state and the control, the observer holds the remainder over the horizon; the
    guard compares the two observed models, so its fallback is the plain observer (``dob-mppi``).
    Models that estimate online by themselves (an ``observe`` method, such as
    :class:`~controllers.adaptation.AdaptiveModel` for ``KIND-adapt-mppi``) are fed each step the
    same way.

    After every step both models' predictions of the state just reached are scored (weighted
    squared error, weights 1/``scale``); over the last ``window`` steps, if the learned model's mean
    error exceeds the nominal's by more than ``margin`` (relative), MPPI rolls out the nominal model
    until the learned one is better again. ``last_info.extras["fallback"]`` says which model was
    used; the episode log keeps it and ``metrics.json`` counts it.
    """

    def __init__(
        self,
        learned: PredictiveModel,
        nominal: PredictiveModel,
        cost: TrackingCost,
        config: MPPIConfig,
        vehicle: VehicleParams,
        seed: int,
        scale: np.ndarray,
        window: int = 20,
        margin: float = 0.0,
        enabled: bool = True,
        observer: ObserverConfig | None = None,
    ):
        if observer is not None:
            learned, nominal = ObservedModel(learned, observer), ObservedModel(nominal, observer)
        self.learned, self.nominal = learned, nominal
        self.online = [m for m in (learned, nominal) if hasattr(m, "observe")]
        self.mppi = MPPI(learned, cost, config, vehicle, seed)
        self.nominal.to(device=self.mppi.device, dtype=self.mppi.dtype)
        self.weights = 1.0 / np.maximum(np.asarray(scale, dtype=float), 1e-6)
        self.window, self.margin, self.enabled = window, margin, enabled
        self.last_info = StepInfo()
        self.reset()

    def reset(self) -> None:
        self.mppi.reset()
        self.mppi.model = self.learned
        self.fallback = False
        self.errors_learned: deque = deque(maxlen=self.window)
        self.errors_nominal: deque = deque(maxlen=self.window)
        self.pending: tuple[np.ndarray, np.ndarray] | None = None
        self.previous: tuple[torch.Tensor, torch.Tensor, float] | None = None
        for model in self.online:
            model.reset_estimate()

    def _score(self, state: np.ndarray) -> None:
        if self.pending is None:
            return
        pred_l, pred_n = self.pending
        self.errors_learned.append(float((((state - pred_l) * self.weights) ** 2).sum()))
        self.errors_nominal.append(float((((state - pred_n) * self.weights) ** 2).sum()))
        if not self.enabled or len(self.errors_learned) < max(2, self.window // 2):
            return
        worse = np.mean(self.errors_learned) > (1.0 + self.margin) * np.mean(self.errors_nominal)
        if worse != self.fallback:
            self.fallback = worse
            self.mppi.model = self.nominal if worse else self.learned

    @torch.no_grad()
    def act(self, state: np.ndarray, t: float, reference) -> np.ndarray:
        self._score(state)
        x0 = self.mppi.as_tensor(state)[None]
        if self.previous is not None:
            for model in self.online:
                model.observe(x0[0], *self.previous)
        u = self.mppi.act(state, t, reference)
        u_t = self.mppi.as_tensor(u)[None]
        self.previous = (x0[0], u_t[0], t)
        # MPPI already predicted with the model it used; compute only the other one
        info = self.mppi.last_info
        other = (self.learned if self.fallback else self.nominal).step(x0, u_t, t)[0].double().cpu().numpy()
        self.pending = (other, info.predicted_next) if self.fallback else (info.predicted_next, other)
        info.predicted_next = self.pending[0]  # the learned model's prediction, also while falling back
        info.extras["fallback"] = float(self.fallback)
        if self.mppi.model in self.online:
            info.extras["drift_estimate"] = self.mppi.model.estimate().double().cpu().numpy().copy()
        self.last_info = info
        return u
