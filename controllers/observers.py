"""The disturbance-observer baseline: an online, filtered residual estimate, held over the horizon
or extrapolated along it."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from controllers.cost import TrackingCost
from controllers.ground import logged
from controllers.models import CoupledDriftModel, DriftModel, PredictiveModel
from controllers.mppi import MPPI, MPPIConfig, MPPIWrapper
from mjx_vehicle.conventions import STATE_DIM, STATE_NAMES, VehicleParams
from mjx_vehicle.episode import StepInfo
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class ObserverConfig:
    """Section ``[observer]``.

    Attributes:
        alpha: the filter's gain α ∈ (0, 1] on the drift.
        channels: the state components it estimates (``x``, ``y``, ``yaw``, ``speed``, ``steer``);
            the others' drift stays 0.
        extrapolate: also estimate the drift's rate (an α-β filter: the steady-state Kalman filter
            of a drift that changes at a constant rate) and roll the drift forward over the horizon.
        beta: the rate's gain β ∈ (0, 1] (with ``extrapolate``).
        harmonic: the harmonic observer instead (``hdob-mppi`` sets it): the drift of each channel
            as a constant plus a sine and a cosine at each of ``harmonics``, fitted by recursive
            least squares with forgetting ``forgetting`` (a ridge prior worth ``ridge``
            observations toward 0) and evaluated at each step of the horizon — δ(t)'s sinusoids
            predicted along it instead of held.
        harmonics: the angular frequencies (rad/s) of the harmonic observer: the task's δ(t)'s
            (the paper's 0.5 rad/s), given; their amplitudes and phases are estimated.
        forgetting: the harmonic fit's λ ∈ (0, 1) (its memory ≈ dt / (1 − λ) s).
        ridge: the harmonic fit's prior weight r ≥ 0 (r > 0 keeps the fit defined while the
            sinusoids have not yet been seen over a period).
        paths, path_alpha, path_beta: α and β per path, where a tuning chose them per path
            (``mjx-vehicle tune-observer``): on a path named in ``paths`` the filter's gains are
            the matching ``path_alpha`` and ``path_beta``; on any other (a held-out CSV path, a
            user's own) ``alpha`` and ``beta``. Controllers get them through :meth:`on`.
    """

    alpha: float = 0.3
    channels: tuple[str, ...] = ("x", "y", "yaw")
    extrapolate: bool = False
    beta: float = 0.05
    harmonic: bool = False
    harmonics: tuple[float, ...] = (0.5,)
    forgetting: float = 0.99
    ridge: float = 1.0
    paths: tuple[str, ...] = ()
    path_alpha: tuple[float, ...] = ()
    path_beta: tuple[float, ...] = ()

    def on(self, path: str) -> ObserverConfig:
        """The observer on ``path``: its own α and β where they were chosen for it, and no per-path
        table (what a filter is built from)."""
        i = self.paths.index(path) if path in self.paths else None
        alpha, beta = (self.alpha, self.beta) if i is None else (self.path_alpha[i], self.path_beta[i])
        return dataclasses.replace(self, alpha=alpha, beta=beta, paths=(), path_alpha=(), path_beta=())

    def __post_init__(self):
        n = len(self.paths)
        if len(set(self.paths)) != n or len(self.path_alpha) != n or len(self.path_beta) != n:
            raise UsageError(
                f"observer.paths, .path_alpha and .path_beta must be as long (distinct paths), got "
                f"{list(self.paths)}, {list(self.path_alpha)} and {list(self.path_beta)}"
            )
        if not all(0 < a <= 1 for a in (*self.path_alpha, *self.path_beta)):
            raise UsageError(
                f"observer.path_alpha and .path_beta must be in (0, 1], got {list(self.path_alpha)}, "
                f"{list(self.path_beta)}"
            )
        if not 0 < self.alpha <= 1:
            raise UsageError(f"observer.alpha must be in (0, 1], got {self.alpha}")
        if not 0 < self.beta <= 1:
            raise UsageError(f"observer.beta must be in (0, 1], got {self.beta}")
        if not 0 < self.forgetting < 1 or not self.ridge >= 0:
            raise UsageError(
                f"observer.forgetting must be in (0, 1) and .ridge ≥ 0, got {self.forgetting}, {self.ridge}"
            )
        if any(not (w > 0 and np.isfinite(w)) for w in self.harmonics) or (self.harmonic and not self.harmonics):
            raise UsageError(f"observer.harmonics must be angular frequencies > 0 (rad/s), got {list(self.harmonics)}")
        unknown = [c for c in self.channels if c not in STATE_NAMES]
        if unknown or not self.channels or len(set(self.channels)) != len(self.channels):
            raise UsageError(
                f"observer.channels must be distinct names among {', '.join(STATE_NAMES)}, got {list(self.channels)}"
            )


class DriftFilter(torch.nn.Module):
    """The observer's estimate of the drift d ``[5]`` (state units per s) from the residuals of the
    steps just taken.

    Each residual ``r = (x_t − F(x_{t−1}, u_{t−1})) / dt`` is the mean drift over the last step.
    Without ``extrapolate``, ``d ← (1 − α) d + α r``, held constant over the horizon. With it, an
    α-β filter: the prediction ``d + ḋ·dt`` is corrected by ``α e`` and the rate by ``β e / dt``
    (e = r − prediction), and the drift at a time τ after the last residual's step is
    ``d + ḋ·τ``. It follows a ramp with no lag once settled: a constant rate is its fixed point.
    Only ``channels`` are estimated. With ``harmonic``, :class:`HarmonicFit`; with ``coupled``
    (``kdob-mppi``), :class:`CoupledFit`, whose gains :meth:`gain` returns. A module, so that its
    estimate follows the model that holds it to a device and dtype.
    """

    def __init__(self, config: ObserverConfig, dt: float, coupled: bool = False):
        super().__init__()
        self.alpha, self.beta, self.extrapolate, self.dt = config.alpha, config.beta, config.extrapolate, dt
        mask = torch.tensor([name in config.channels for name in STATE_NAMES], dtype=torch.float64)
        self.register_buffer("mask", mask)
        self.register_buffer("drift", torch.zeros(STATE_DIM, dtype=torch.float64))
        self.register_buffer("rate", torch.zeros(STATE_DIM, dtype=torch.float64))
        self.time = 0.0  # the middle of the last residual's step: where the estimate stands
        self.harmonic = CoupledFit(config) if coupled else HarmonicFit(config) if config.harmonic else None

    def reset(self) -> None:
        self.drift.zero_()
        self.rate.zero_()
        self.time = 0.0
        if self.harmonic is not None:
            self.harmonic.reset()

    def update(self, residual: torch.Tensor, t_prev: float, change: torch.Tensor | None = None) -> None:
        """Take the residual of the step that began at ``t_prev`` (and, for the coupled fit, the
        bicycle's own rate of change over that step, ``change [5]``: its regressor)."""
        residual = residual * self.mask
        if self.harmonic is not None:  # the fit at the step's middle, where the residual is its mean
            self.time = t_prev + 0.5 * self.dt
            self.harmonic.update(self.time, residual, change)
            drift = self.harmonic.at(self.time)
            if isinstance(self.harmonic, CoupledFit):  # the last step's whole fitted drift, its gains' part too
                drift = drift + self.harmonic.gain * change.double().cpu()
            self.drift = drift.to(self.drift.dtype)
            return
        if self.extrapolate:
            predicted = self.drift + self.rate * self.dt
            error = residual - predicted
            self.drift = predicted + self.alpha * error
            self.rate = self.rate + (self.beta / self.dt) * error
        else:
            self.drift = (1.0 - self.alpha) * self.drift + self.alpha * residual
        self.time = t_prev + 0.5 * self.dt

    def gain(self) -> torch.Tensor:
        """κ ``[5]``: the coupled fit's gain on the bicycle's own change of each channel (0 for any
        other filter)."""
        if isinstance(self.harmonic, CoupledFit):
            return self.harmonic.gain.to(self.drift.dtype)
        return torch.zeros_like(self.drift)

    def at(self, t: float) -> torch.Tensor:
        """The drift ``[5]`` over the step that begins at time t (its middle, extrapolated)."""
        if self.harmonic is not None:
            return self.harmonic.at(t + 0.5 * self.dt).to(self.drift.dtype)
        if not self.extrapolate:
            return self.drift
        return self.drift + self.rate * (t + 0.5 * self.dt - self.time)


class HarmonicFit:
    """``d(t) = Θᵀ φ(t)``, ``φ(t) = [1, sin ω₁t, cos ω₁t, …]``, fitted to the residuals by recursive
    least squares with exponential forgetting λ, in information form with the forgetting
    stabilised toward a ridge prior Θ = 0 worth r observations (as
    :class:`~controllers.adaptation.RLSHead`): ``Λ ← λΛ + (1 − λ)·r·I + φφᵀ``, ``ξ ← λξ + φrᵀ``,
    ``Θ = Λ⁻¹ξ``. Float64 on the CPU (one 3×3 to 7×7 solve per control step)."""

    def __init__(self, config: ObserverConfig):
        self.omega = torch.tensor(config.harmonics, dtype=torch.float64)
        self.forgetting, self.ridge = config.forgetting, config.ridge
        self.reset()

    def reset(self) -> None:
        n = 1 + 2 * len(self.omega)
        self.theta = torch.zeros(n, STATE_DIM, dtype=torch.float64)
        self.xi = torch.zeros(n, STATE_DIM, dtype=torch.float64)
        self.information = (self.ridge + 1.0 / (1.0 - self.forgetting)) * torch.eye(n, dtype=torch.float64)

    def features(self, t: float) -> torch.Tensor:
        phase = self.omega * t
        return torch.cat((torch.ones(1, dtype=torch.float64), torch.stack((phase.sin(), phase.cos()), 1).flatten()))

    def update(self, t: float, residual: torch.Tensor, change: torch.Tensor | None = None) -> None:
        """One residual ``[5]``, the mean drift over a step whose middle is ``t`` (``change``: unused)."""
        lam, phi = self.forgetting, self.features(t)
        self.information.mul_(lam).add_(torch.outer(phi, phi)).diagonal().add_((1.0 - lam) * self.ridge)
        self.xi.mul_(lam).add_(torch.outer(phi, residual.detach().double().cpu()))
        self.theta = torch.linalg.solve(self.information, self.xi)

    def at(self, t: float) -> torch.Tensor:
        """The fitted drift ``[5]`` at time t."""
        return self.features(t) @ self.theta


GAIN_BOUNDS = (-0.75, 3.0)
"""Where the coupled fit's κ is clipped: the coupled change ``(1 + κ)·g`` stays between a quarter and
four times the bicycle's own (a model that the data say barely steers would let MPPI saturate it)."""


class CoupledFit(HarmonicFit):
    """Per channel c, ``d_c = Θ_cᵀ φ(t) + κ_c g_c``: :class:`HarmonicFit`'s sinusoids plus a gain κ_c
    on ``g = (F(x, u) − x) / dt``, the bicycle's own mean rate of change over the step (its yaw
    rate, its acceleration: what a steering or an actuator gain scales). One recursive least
    squares per channel on ``ψ_c = [φ(t), g_c]``, with the forgetting λ and the ridge prior
    (Θ = 0, κ = 0: the bicycle) of :class:`HarmonicFit`; κ is then clipped to
    :data:`GAIN_BOUNDS`. The drift over a predicted step is ``Θᵀφ(t) + κ ⊙ g`` at that sample's own
    state and control (:class:`~controllers.models.CoupledDriftModel`)."""

    def reset(self) -> None:
        n = 2 + 2 * len(self.omega)
        self.theta = torch.zeros(STATE_DIM, n, dtype=torch.float64)
        self.xi = torch.zeros(STATE_DIM, n, dtype=torch.float64)
        prior = (self.ridge + 1.0 / (1.0 - self.forgetting)) * torch.eye(n, dtype=torch.float64)
        self.information = prior.expand(STATE_DIM, n, n).clone()
        self.gain = torch.zeros(STATE_DIM, dtype=torch.float64)

    def update(self, t: float, residual: torch.Tensor, change: torch.Tensor | None = None) -> None:
        """One residual ``[5]`` over a step whose middle is ``t``, and the bicycle's ``change [5]`` over it."""
        if change is None:
            raise ValueError("the coupled fit needs the bicycle's change over each step")
        lam, r = self.forgetting, residual.detach().double().cpu()
        psi = torch.cat((self.features(t).expand(STATE_DIM, -1), change.detach().double().cpu()[:, None]), 1)
        self.information.mul_(lam).add_(psi[:, :, None] * psi[:, None, :])
        self.information.diagonal(dim1=1, dim2=2).add_((1.0 - lam) * self.ridge)
        self.xi.mul_(lam).add_(psi * r[:, None])
        self.theta = torch.linalg.solve(self.information, self.xi[..., None])[..., 0]
        self.gain = self.theta[:, -1].clamp(*GAIN_BOUNDS)

    def at(self, t: float) -> torch.Tensor:
        """The sinusoids' part of the drift ``[5]`` at time t (κ's part depends on the state)."""
        return self.theta[:, :-1] @ self.features(t)


class DisturbanceObserverMPPI(MPPIWrapper):
    """MPPI with a disturbance observer: an online, filtered estimate of the residual, held
    constant over the horizon or extrapolated along it (:class:`DriftFilter`).

    After each step the residual ``r = (x_t − F_nom(x_{t−1}, u_{t−1})) / dt`` updates the filter,
    and MPPI rolls out ``f_nom + d(t)``.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        cost: TrackingCost,
        config: MPPIConfig,
        seed: int,
        observer: ObserverConfig,
        coupled: bool = False,
    ):
        self.filter = DriftFilter(observer, vehicle.dt, coupled)
        self.model = (
            CoupledDriftModel(vehicle, self.filter.at, self.filter.gain)
            if coupled
            else DriftModel(vehicle, self.filter.at)
        )
        self.mppi = MPPI(self.model, cost, config, vehicle, seed)
        self.filter.to(device=self.mppi.device, dtype=self.mppi.dtype)
        self.nominal = PredictiveModel(vehicle).to(device=self.mppi.device, dtype=self.mppi.dtype)
        self.dt = vehicle.dt
        self.last_info = StepInfo()
        self.reset()

    def reset(self) -> None:
        self.mppi.reset()
        self.filter.reset()
        self.previous: tuple[torch.Tensor, torch.Tensor, float] | None = None

    @torch.no_grad()
    def act(self, state: np.ndarray, t: float, reference) -> np.ndarray:
        x = self.mppi.as_tensor(state)
        if self.previous is not None:
            x_prev, u_prev, t_prev = self.previous
            predicted = self.nominal.step(x_prev[None], u_prev[None], t_prev)[0]
            self.filter.update((x - predicted) / self.dt, t_prev, (predicted - x_prev) / self.dt)
        u = self.mppi.act(state, t, reference)
        self.previous = (x, self.mppi.as_tensor(u), t)
        info = self.mppi.last_info
        info.extras["drift_estimate"] = self.filter.drift.double().cpu().numpy().copy()
        if isinstance(self.model, CoupledDriftModel):
            info.extras["gain_estimate"] = self.filter.gain().double().cpu().numpy().copy()
        self.last_info = info
        return u


@torch.no_grad()
def replay_drift(
    data, observer: ObserverConfig, vehicle: VehicleParams, model: PredictiveModel | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observer replayed along logged episodes: for each transition i of ``data`` (a
    :class:`~controllers.transitions.Transitions`, each episode's steps in order), the filter's
    state when x_i is reached — fed the residuals ``(x_{j+1} − F(x_j, u_j))/dt`` of that episode's
    steps j before i, F the nominal model (as ``dob-mppi`` would have been) or ``model`` (a learned
    model: what the observer inside ``KIND-dob-mppi`` sees). Returns ``(drift [N, 5], rate [N, 5],
    anchor [N])``: the drift over a step beginning at t is ``drift + rate·(t + dt/2 − anchor)``
    (rate 0 unless ``extrapolate``), held over the horizon from x_i as MPPI holds it."""
    dt = vehicle.dt
    model = copy.deepcopy(model).double() if model is not None else PredictiveModel(vehicle).double()
    x, u, xn, t = (torch.as_tensor(np.asarray(a), dtype=torch.float64) for a in (data.x, data.u, data.x_next, data.t))
    with logged(model, data.ground):
        model.locate(torch.arange(len(data)))
        residuals = ((xn - model.step(x, u, t)) / dt).numpy()
    n = len(data)
    drift, rate, anchor = np.zeros((n, STATE_DIM)), np.zeros((n, STATE_DIM)), np.zeros(n)
    keys = np.stack([data.source, data.episode], 1)
    for key in np.unique(keys, axis=0):
        rows = np.flatnonzero((keys == key).all(1))
        rows = rows[np.argsort(data.step[rows], kind="stable")]
        f = DriftFilter(observer, dt)
        f.time = float(data.t[rows[0]]) - 0.5 * dt
        for i in rows:
            drift[i], rate[i], anchor[i] = f.drift.numpy(), f.rate.numpy(), f.time
            f.update(torch.as_tensor(residuals[i]), float(data.t[i]))
    return drift, rate, anchor
