"""Online adaptation (the ``KIND-adapt-mppi`` controllers): a linear head on a basis φ(x, u),
adapted after every step by recursive least squares with forgetting, on what the learned model
did not predict — "learn the vehicle offline, adapt to the disturbance online" (Neural-Fly,
O'Connell et al. 2022).

The basis is the trained residual's own (:meth:`~controllers.residuals.Residual.basis`: for ICODE
the last hidden features of f and g, with g's times the control, so the head is its last layer),
or the identity (a constant): then the head is one drift per state component, and it is exactly
the disturbance observer's low-pass (:class:`~controllers.observers.DriftFilter` with α = 1 − λ),
the ablation that tells what the basis adds.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator

import torch

from controllers.models import PlanHeldModel, PredictiveModel
from controllers.observers import ObserverConfig
from controllers.residuals import Residual
from mjx_vehicle.bicycle import clamp_steer
from mjx_vehicle.conventions import STATE_DIM, STATE_NAMES

Basis = Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor]
"""``basis(x [B, 5], u [B, 2], t) -> φ [B, F]``."""


def constant_basis(x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
    """The identity basis: φ = 1 (the head is a drift per state component)."""
    return torch.ones(x.shape[0], 1, dtype=x.dtype, device=x.device)


@torch.no_grad()
def basis_weights(residual: Residual, samples: int = 2048) -> torch.Tensor | None:
    """W ``[F, 5]`` with ``residual(x, u) = residual.basis(x, u) @ W`` (before its gate and frame),
    by least squares on random states and controls in float64, or None when the residual is not
    linear in its basis to 1e-6 (then the model evaluates both)."""
    r = copy.deepcopy(residual).double()
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(samples, STATE_DIM, generator=gen, dtype=torch.float64)
    x = x * torch.tensor([10.0, 10.0, 2.0, 2.0, 0.3], dtype=torch.float64) + torch.tensor([0, 0, 0, 3.0, 0])
    u = torch.randn(samples, 2, generator=gen, dtype=torch.float64)
    if r.uses_time:
        context = (torch.rand(samples, generator=gen, dtype=torch.float64) * 30.0,)
    elif r.grounded:  # grades and banks of a few per cent
        context = (0.05 * torch.randn(samples, 2, generator=gen, dtype=torch.float64),)
    else:
        context = ()
    phi, out = r.basis(x, u, *context), r(x, u, *context)
    if phi.shape[0] <= phi.shape[1]:
        return None
    weights = torch.linalg.lstsq(phi, out).solution
    error = float((phi @ weights - out).abs().max())
    return weights if error <= 1e-6 * max(float(out.abs().max()), 1e-12) else None


class RLSHead(torch.nn.Module):
    """``d(φ) = Θᵀ φ̂`` with ``φ̂ = φ / |φ|``, Θ ``[F, 5]``, fitted online by recursive least squares
    with exponential forgetting λ on the ``channels`` (the others stay 0).

    In information form, with the forgetting stabilised toward a ridge prior (Kulhavý & Zarrop
    1993): each observation ``(φ̂, y)`` makes ``Λ ← λΛ + (1 − λ)·r·I + φ̂φ̂ᵀ``, ``ξ ← λξ + φ̂yᵀ`` and
    ``Θ = Λ⁻¹ξ`` — the ridge regression of the residuals weighted λ^age, with a prior Θ = 0 worth
    ``r`` observations. Directions the data stop visiting forget back to the prior instead of
    winding the covariance up (plain forgetting turns RLS into a high-gain estimator there); the
    directions they visit are fitted as by RLS. One Λ serves every channel (they share the
    regressor). Λ starts at its stationary value for a constant regressor, ``(r + 1/(1 − λ))·I``:
    with the identity basis and ``r = 0`` the head is then exactly the observer's low-pass with
    α = 1 − λ (with r > 0, a low-pass that shrinks toward 0 by r(1 − λ)/(1 + r(1 − λ))). With more
    than one feature r must be > 0: forgetting alone leaves Λ singular in the directions not
    visited. Λ and ξ are float64 on the CPU whatever the model's dtype and device (one small solve
    per control step); Θ follows the model.
    """

    def __init__(self, features: int, channels: tuple[str, ...], forgetting: float, ridge: float = 0.0):
        super().__init__()
        if not 0 < forgetting < 1 or ridge < 0 or (features > 1 and ridge == 0):
            raise ValueError(f"RLS needs 0 < λ < 1 and a ridge > 0 for {features} features, got {forgetting}, {ridge}")
        self.forgetting, self.ridge = forgetting, ridge
        self.mask = torch.tensor([n in channels for n in STATE_NAMES], dtype=torch.float64)
        self.register_buffer("theta", torch.zeros(features, STATE_DIM, dtype=torch.float64))
        self.xi = torch.zeros(features, STATE_DIM, dtype=torch.float64)
        self.information = torch.zeros(features, features, dtype=torch.float64)
        self.reset()

    @torch.no_grad()
    def reset(self) -> None:
        n = self.theta.shape[0]
        self.theta.zero_()
        self.xi.zero_()
        self.information.copy_((self.ridge + 1.0 / (1.0 - self.forgetting)) * torch.eye(n, dtype=torch.float64))

    @staticmethod
    def unit(phi: torch.Tensor) -> torch.Tensor:
        return phi / phi.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    @torch.no_grad()
    def update(self, phi: torch.Tensor, y: torch.Tensor) -> None:
        """One observation: regressor ``phi [F]``, target ``y [5]`` (the drift to explain)."""
        lam, info = self.forgetting, self.information
        phi = self.unit(phi.detach().cpu().double())
        info.mul_(lam).add_(torch.outer(phi, phi))
        if self.ridge:
            info.diagonal().add_((1.0 - lam) * self.ridge)
        self.xi.mul_(lam).add_(torch.outer(phi, y.detach().cpu().double() * self.mask))
        self.theta.copy_(torch.cholesky_solve(self.xi, torch.linalg.cholesky(info)))

    def forward(self, phi: torch.Tensor) -> torch.Tensor:
        """``[B, F] → [B, 5]``: the adapted drift at each regressor."""
        return self.unit(phi) @ self.theta.to(phi.dtype)


class AdaptiveModel(PredictiveModel):
    """A model plus the adapted drift: ``x_{t+1} = clamp_δ(F(x_t, u_t) + dt·Θᵀφ̂(x_t, u_t))``, with
    Θ fitted by :class:`RLSHead` on ``(x_t − F(x_{t−1}, u_{t−1})) / dt`` — what ``inner`` did not
    predict, as for :class:`~controllers.guard.ObservedModel`, which it equals with the constant
    basis (and α = 1 − λ, the same channels).

    Args:
        inner: the learned (or nominal) model.
        basis: ``φ(x, u, t)``; ``features`` its width.
        observer: the channels it adapts; λ = 1 − ``observer.alpha`` unless ``forgetting`` is given.
        ridge: the prior's weight r (:class:`RLSHead`).
        one_pass: ``inner`` holds its residual over the step (``hold = "step"``) and ``basis`` is
            that residual's own: then the residual is computed from the basis
            (:func:`basis_weights`), one network pass per sample and step instead of two; the
            result is ``inner.step``'s to rounding (tested). Ignored when the residual is not
            linear in its basis.
    """

    def __init__(
        self,
        inner: PredictiveModel,
        basis: Basis,
        features: int,
        observer: ObserverConfig,
        forgetting: float = 0.0,
        ridge: float = 0.0,
        one_pass: bool = False,
    ):
        super().__init__(inner.vehicle)
        self.inner = inner
        self.basis = basis
        self.head = RLSHead(features, observer.channels, forgetting or 1.0 - observer.alpha, ridge)
        self.last_phi: torch.Tensor | None = None
        weights = basis_weights(inner.residual) if one_pass else None
        self.one_pass = weights is not None
        if self.one_pass:  # the held residual from the basis the head needs anyway
            self.register_buffer("weights", weights.to(inner.residual.y_scale.dtype))  # moves with the model

    def _inner_step(self, x: torch.Tensor, u: torch.Tensor, t: float, phi: torch.Tensor) -> torch.Tensor:
        if not self.one_pass:
            return self.inner.step(x, u, t)
        return self.inner.held_step(x, u, t, self.inner.oriented(x, phi @ self.weights.to(phi.dtype)))

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        if self.one_pass:  # the held residual and the head from one product with the basis
            inner, theta = self.inner, self.head.theta.to(self.weights.dtype)
            out, norm = inner.residual.basis_product(x, u, torch.cat((self.weights, theta), 1), *inner.context(x, t))
            nxt = inner.held_step(x, u, t, inner.oriented(x, out[:, :STATE_DIM]))
            drift = out[:, STATE_DIM:] / norm.clamp_min(1e-12)
            return clamp_steer(nxt + self.vehicle.dt * drift, self.vehicle.delta_max)
        phi = self.basis(x, u, t)
        nxt = self._inner_step(x, u, t, phi)
        return clamp_steer(nxt + self.vehicle.dt * self.head(phi), self.vehicle.delta_max)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        """A plan-held ``inner`` (``controller.hold = "plan"``) rolls out about its plan, with the
        head's drift expanded about the plan as its residual is; any other, step by step."""
        if isinstance(self.inner, PlanHeldModel):
            return self.inner.rollout(x, v, t, after=self._head_drift)
        return super().rollout(x, v, t)

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
        if isinstance(self.inner, PlanHeldModel):  # the whole horizon at once, not restacked from its steps
            return self.inner.trajectory(x, v, t, after=self._head_drift)
        return super().trajectory(x, v, t)

    def _head_drift(self, x: torch.Tensor, u: torch.Tensor, t) -> torch.Tensor:
        return self.head(self.basis(x, u, t))

    def reset_estimate(self) -> None:
        self.head.reset()
        self.last_phi = None

    @torch.no_grad()
    def observe(self, x: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor, t_prev: float) -> None:
        """Fit the head on the last step: ``(x − F(x_prev, u_prev)) / dt`` at ``φ(x_prev, u_prev)``."""
        phi = self.basis(x_prev[None], u_prev[None], t_prev)
        residual = (x - self._inner_step(x_prev[None], u_prev[None], t_prev, phi)[0]) / self.vehicle.dt
        self.head.update(phi[0], residual)
        self.last_phi = phi[0]

    def estimate(self) -> torch.Tensor:
        """``[5]``: the adapted drift at the last observed point (0 before any)."""
        if self.last_phi is None:
            return torch.zeros(STATE_DIM, dtype=torch.float64)
        return self.head(self.last_phi[None].to(self.head.theta.dtype))[0]
