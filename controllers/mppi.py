"""Batched MPPI (paper Eqs. 5–9) with Savitzky–Golay smoothing, control bounds and warm start.

Noise convention: samples are drawn as ``v = clamp(U + ε)`` and the noise is then *recomputed* as
``ε ← v − U`` (as pytorch-mppi does). The update ``U + Σ_k w_k ε_k = Σ_k w_k v_k`` is then a convex
combination of feasible sequences, so it never leaves the bounds, and the control cost
``λ Σ_t U_tᵀ Σ⁻¹ ε_t`` does not charge for exploration that the bounds cut off.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.signal import savgol_filter

from controllers.cost import TrackingCost
from controllers.models import PredictiveModel
from controllers.plans import INTERPOLATIONS, SplinePlan
from controllers.updates import UPDATES
from mjx_vehicle.conventions import CONTROL_DIM, STATE_DIM, VehicleParams
from mjx_vehicle.episode import Controller, StepInfo
from mjx_vehicle.errors import UsageError

DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI hyper-parameters (config section ``[mppi]``); defaults are the paper's Table I.

    Attributes:
        num_samples: K.
        horizon: H (control periods).
        temperature: λ.
        noise_cov: diagonal of Σ, ordered (a, ω).
        smoothing_window: Savitzky–Golay window (odd, ≤ H); 0 turns smoothing off.
        smoothing_order: Savitzky–Golay polynomial order (< window).
        device: torch device for rollouts ("cpu", "cuda").
        dtype: "float32" or "float64".
        knots: 0 (the paper's MPPI: a control per step), or P ≥ 1 knots of a spline plan
            (:mod:`controllers.plans`): the samples perturb the knots, and the per-step controls
            are the spline through them (Savitzky–Golay smoothing is then off: the spline is smooth).
        interpolation: the spline's kind with knots: "zero", "linear" or "cubic".
        keep_plan: sample 0 is the current plan, unperturbed (MJPC's): a good plan is never lost
            to sampling noise.
        update: "mppi" (the weighted average, Eq. 9) or "predictive" (predictive sampling: the plan
            becomes the lowest-cost sample).
        iterations: optimisations per control step, each with fresh samples (each costs K rollouts).
        anneal: the noise's standard deviation is scaled by anneal^i in iteration i (1: no annealing).
    """

    num_samples: int = 3000
    horizon: int = 20
    temperature: float = 0.05
    noise_cov: tuple[float, float] = (0.1, 0.5)
    smoothing_window: int = 7
    smoothing_order: int = 2
    device: str = "cpu"
    dtype: str = "float32"
    knots: int = 0
    interpolation: str = "cubic"
    keep_plan: bool = False
    update: str = "mppi"
    iterations: int = 1
    anneal: float = 1.0

    def __post_init__(self):
        if self.num_samples < 1:
            raise UsageError(f"mppi.num_samples must be ≥ 1, got {self.num_samples}")
        if self.horizon < 1:
            raise UsageError(f"mppi.horizon must be ≥ 1, got {self.horizon}")
        if not self.temperature > 0:
            raise UsageError(f"mppi.temperature must be > 0, got {self.temperature}")
        if len(self.noise_cov) != CONTROL_DIM or any(not c > 0 for c in self.noise_cov):
            raise UsageError(f"mppi.noise_cov must be {CONTROL_DIM} positive variances, got {list(self.noise_cov)}")
        w, p = self.smoothing_window, self.smoothing_order
        if w != 0 and (w < 3 or w % 2 == 0 or w > self.horizon or not 0 <= p < w):
            raise UsageError(
                f"mppi.smoothing_window must be 0 or an odd number in [3, horizon={self.horizon}] "
                f"with 0 ≤ smoothing_order < window; got window={w}, order={p}"
            )
        if self.dtype not in DTYPES:
            raise UsageError(f"mppi.dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if not 0 <= self.knots <= self.horizon:
            raise UsageError(
                f"mppi.knots must be 0 (a control per step) or in [1, horizon={self.horizon}], got {self.knots}"
            )
        if self.interpolation not in INTERPOLATIONS:
            raise UsageError(
                f"mppi.interpolation must be one of {', '.join(INTERPOLATIONS)}, got {self.interpolation!r}"
            )
        if self.update not in UPDATES:
            raise UsageError(f"mppi.update must be one of {', '.join(UPDATES)}, got {self.update!r}")
        if self.iterations < 1 or not 0 < self.anneal <= 1:
            raise UsageError(
                f"mppi.iterations must be ≥ 1 and mppi.anneal in (0, 1], got {self.iterations}, {self.anneal}"
            )
        check_rollout_memory(self)


def rollout_bytes(config: MPPIConfig) -> int:
    """The bytes of a step's biggest tensors, K × H × (state + control) of the dtype: the sampled
    controls ``[H, K, 2]`` are held in several copies (noise, v, ε, the spline's controls) and a
    physics rollout returns its states ``[H, K, 5]`` at once — a lower bound of the step's peak."""
    itemsize = torch.empty((), dtype=DTYPES[config.dtype]).element_size()
    return config.num_samples * config.horizon * (STATE_DIM + CONTROL_DIM) * itemsize


def available_memory() -> int | None:
    """This machine's free memory in bytes, or None where the system does not tell it."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_rollout_memory(config: MPPIConfig) -> None:
    """Refuse a K × H that cannot fit in the machine's free memory (CPU rollouts) before anything is
    allocated, instead of letting it swap the machine to death."""
    free = available_memory() if config.device == "cpu" else None
    need = rollout_bytes(config)
    if free is not None and need > free:
        raise UsageError(
            f"mppi.num_samples = {config.num_samples} needs at least {need} bytes for its rollouts "
            f"(K × H × (state + control) × {config.dtype}), more than the {free} bytes free on this machine"
        )


def savgol_matrix(horizon: int, window: int, order: int) -> np.ndarray:
    """The ``[H, H]`` matrix M with ``M @ U == scipy.signal.savgol_filter(U, window, order, axis=0)``.

    The filter is linear, so filtering the identity's columns gives it once; the hot path is then
    one small matmul.
    """
    return savgol_filter(np.eye(horizon), window, order, axis=0, mode="interp")


class MPPI(Controller):
    """Model Predictive Path Integral control over a :class:`PredictiveModel`.

    Args:
        model: the discrete model to roll out, ``step(x [K, 5], u [K, 2], t) -> [K, 5]``.
        cost: running and terminal tracking cost.
        config: hyper-parameters.
        vehicle: control bounds and period.
        seed: seeds the controller's own ``torch.Generator`` (reset() re-seeds it).
    """

    def __init__(
        self, model: PredictiveModel, cost: TrackingCost, config: MPPIConfig, vehicle: VehicleParams, seed: int = 0
    ):
        self.model = model
        self.cost = cost
        self.config = config
        self.vehicle = vehicle
        self.seed = seed
        self.device = torch.device(config.device)
        self.dtype = DTYPES[config.dtype]
        self.K, self.H = config.num_samples, config.horizon
        self.dt = vehicle.dt
        self.lam = config.temperature
        tensor = self.as_tensor
        self.sigma_sqrt = tensor(np.sqrt(config.noise_cov))
        self.sigma_inv = tensor(1.0 / np.asarray(config.noise_cov))
        self.u_min, self.u_max = tensor(vehicle.u_min), tensor(vehicle.u_max)
        self.horizon_offsets = vehicle.dt * np.arange(1, self.H + 1)
        self.spline = SplinePlan(self.H, config.knots, config.interpolation) if config.knots else None
        self.P = config.knots or self.H  # the plan's knots (per-step: one per step)
        self.basis = tensor(self.spline.basis) if self.spline else None
        self.shift = tensor(self.spline.shift) if self.spline else None
        self.smoother = (
            tensor(savgol_matrix(self.H, config.smoothing_window, config.smoothing_order))
            if config.smoothing_window and self.spline is None
            else None
        )
        self.update_rule = UPDATES[config.update](self.lam, self.sigma_inv)
        self.generator = torch.Generator(device=self.device)
        self.model.to(device=self.device, dtype=self.dtype)
        self.last_info = StepInfo()
        self.record_horizon = False  # set to log the predicted trajectory (for videos); costs one rollout
        self.reset()

    def as_tensor(self, value) -> torch.Tensor:
        """``value`` (numbers, numpy) as a tensor of this controller's dtype and device — what its
        model and cost take; wrappers use it too."""
        return torch.as_tensor(np.asarray(value, dtype=float), dtype=self.dtype, device=self.device)

    def reset(self) -> None:
        """Zero the plan (U and its knots) and re-seed the noise generator."""
        self.U = torch.zeros(self.H, CONTROL_DIM, dtype=self.dtype, device=self.device)
        self.knots = (
            self.U if self.basis is None else torch.zeros(self.P, CONTROL_DIM, dtype=self.dtype, device=self.device)
        )
        self.generator.manual_seed(self.seed)
        self.last_info = StepInfo()

    def sample_noise(self) -> torch.Tensor:
        """ε ~ N(0, Σ), ``[P, K, 2]`` on the plan's knots (P = H per-step; time-major so that each
        horizon step reads contiguous memory)."""
        z = torch.randn(self.P, self.K, CONTROL_DIM, generator=self.generator, dtype=self.dtype, device=self.device)
        return z * self.sigma_sqrt

    def _controls(self, knots: torch.Tensor) -> torch.Tensor:
        """Per-step controls ``[H, ...]`` of knot values ``[P, ...]`` (the spline, within the bounds)."""
        if self.basis is None:
            return knots
        return torch.clamp(torch.tensordot(self.basis, knots, dims=1), self.u_min, self.u_max)

    @torch.no_grad()
    def optimize(self, x0: torch.Tensor, t: float, ref: torch.Tensor, noise: torch.Tensor) -> StepInfo:
        """One MPPI update of ``self.U`` (Eqs. 5–9), without shifting.

        With a spline plan everything below acts on its knots (U ← the knots, ε ``[P, K, 2]``) and
        the rollouts get the spline's per-step controls.

        Args:
            x0: current state ``[5]``.
            t: current time (s).
            ref: reference ``[H, 4]`` at times t + dt, …, t + H·dt.
            noise: ε ``[P, K, 2]``.

        Returns:
            Diagnostics: cost statistics and effective sample size (the rest of the StepInfo unset).
        """
        U = self.U if self.basis is None else self.knots
        v = torch.clamp(U[:, None, :] + noise, self.u_min, self.u_max)  # Eq. 5, then the bounds
        if self.config.keep_plan:
            v[:, 0] = U
        eps = v - U[:, None, :]
        # all K samples advance together (the bicycle's over the whole horizon at once)
        total = self.cost.total(self.model.trajectory(x0.expand(self.K, -1), self._controls(v), t), ref)
        U, w = self.update_rule.update(U, v, eps, total)
        if self.smoother is not None:
            U = torch.clamp(self.smoother @ U, self.u_min, self.u_max)
        self.knots, self.U = U, self._controls(U)
        return StepInfo(ess=float(1.0 / w.square().sum()), cost_min=float(total.min()), cost_mean=float(total.mean()))

    @torch.no_grad()
    def predict(self, x0: torch.Tensor, t: float, U: torch.Tensor) -> torch.Tensor:
        """The model's trajectory ``[H+1, 5]`` from ``x0 [5]`` under the sequence ``U [H, 2]``."""
        return torch.cat([x0[None], *self.model.rollout(x0[None], U[:, None, :], t)])

    def reference_horizon(self, t: float, reference) -> torch.Tensor:
        """``[H, 4]`` reference at t + dt … t + H·dt."""
        return self.as_tensor(reference.sample(t + self.horizon_offsets))

    @torch.no_grad()
    def act(self, state: np.ndarray, t: float, reference) -> np.ndarray:
        """Optimise, return the first control ``[2]`` (m/s², rad/s), then shift U for the warm start.

        ``last_info`` afterwards holds ``time_ms``, ``ess``, ``cost_min``, ``cost_mean`` and
        ``predicted_next`` — the model's one-step prediction ``[5]`` under the returned control.
        """
        start = time.perf_counter()
        x0 = self.as_tensor(state)
        ref = self.reference_horizon(t, reference)
        for i in range(self.config.iterations):  # more than one: each with its noise annealed
            info = self.optimize(x0, t, ref, self.sample_noise() * self.config.anneal**i)
        u = self.U[0].clone()
        predicted = self.model.step(x0[None], u[None], t)[0]
        if self.record_horizon:
            info.horizon = self.predict(x0, t, self.U).cpu().numpy().astype(float)
        if self.shift is None:  # warm start for the next call (per-step: the plan is U itself)
            self.knots = self.U = torch.cat((self.U[1:], torch.zeros_like(self.U[:1])))
        else:  # the same spline one period later (holding its last value beyond the last knot)
            self.knots = self.shift @ self.knots
            self.U = self._controls(self.knots)
        u_np = u.cpu().numpy().astype(float)
        info.predicted_next = predicted.cpu().numpy().astype(float)
        info.time_ms = 1e3 * (time.perf_counter() - start)
        self.last_info = info
        return u_np


class MPPIWrapper(Controller):
    """Base of controllers that adapt the model of an inner :class:`MPPI` (``self.mppi``) online;
    options meant for MPPI (``record_horizon``) reach it through here."""

    mppi: MPPI

    @property
    def record_horizon(self) -> bool:
        return self.mppi.record_horizon

    @record_horizon.setter
    def record_horizon(self, value: bool) -> None:
        self.mppi.record_horizon = value
