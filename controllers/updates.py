"""MPPI's update rules (``mppi.update``): how one optimisation turns K scored samples into the new
plan. Each is a small class registered by its name, resolved once when the controller is built, so
the hot path has no branch on the config (as hydrax's variants override only ``update_params``)."""

from __future__ import annotations

import torch


class UpdateRule:
    """How one optimisation turns the scored samples into the new plan (``mppi.update``).

    Args:
        lam: the temperature λ.
        sigma_inv: Σ⁻¹'s diagonal ``[2]``.
    """

    def __init__(self, lam: float, sigma_inv: torch.Tensor):
        self.lam, self.sigma_inv = lam, sigma_inv

    def update(
        self, U: torch.Tensor, v: torch.Tensor, eps: torch.Tensor, total: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The new plan ``[P, 2]`` and the samples' weights ``[K]`` (for the ESS), from the plan
        ``U [P, 2]``, the samples ``v [P, K, 2]``, their noise ``ε = v − U [P, K, 2]`` and their
        rollout costs ``total [K]`` — which a rule may add to in place (the step reports it)."""
        raise NotImplementedError


UPDATES: dict[str, type[UpdateRule]] = {}
"""The update rules by ``mppi.update`` name, in the order the error message lists them."""


def update_rule(name: str):
    """Register an :class:`UpdateRule` as ``mppi.update = name``."""

    def register(cls: type[UpdateRule]) -> type[UpdateRule]:
        UPDATES[name] = cls
        return cls

    return register


def _weights(total: torch.Tensor, lam: float) -> torch.Tensor:
    shifted = total - total.min()  # ρ = min_k S (Eq. 7)
    return torch.softmax(-shifted / lam, dim=0)  # Eqs. 7–8


@update_rule("mppi")
class WeightedAverage(UpdateRule):
    """The paper's MPPI: costs gain λ Σ_t U_tᵀ Σ⁻¹ ε_t, and U ← U + Σ_k w_k ε_k (Eq. 9)."""

    def update(self, U, v, eps, total):
        total += self.lam * torch.einsum("hkc,hc->k", eps, U * self.sigma_inv)  # λ Σ_t U_tᵀ Σ⁻¹ ε_t
        w = _weights(total, self.lam)
        return U + torch.einsum("k,hkc->hc", w, eps), w  # Eq. 9


@update_rule("predictive")
class PredictiveSampling(UpdateRule):
    """Predictive sampling: the plan becomes the lowest-cost sample, ranked by rollout cost alone
    (no control cost); the weights are only reported."""

    def update(self, U, v, eps, total):
        w = _weights(total, self.lam)
        return v[:, int(torch.argmin(total))], w
