"""Black-box residuals, the baselines ICODE is compared with: one MLP on concat(φ(x), u)."""

from __future__ import annotations

import torch

from controllers.residuals.base import Residual, ResidualOptions, mlp, register_residual
from mjx_vehicle.conventions import CONTROL_DIM, STATE_DIM


class BlackBox(Residual):
    """h_θ(φ(x), u): one MLP on the normalised (clamped) features and control."""

    def __init__(self, options: ResidualOptions | None = None):
        super().__init__(options or ResidualOptions())
        self.net = mlp([self.n_in + CONTROL_DIM, *self.hidden, STATE_DIM], self.activation)

    def forward(self, x: torch.Tensor, u: torch.Tensor, *ground) -> torch.Tensor:
        z = torch.cat((self.normalised_state(x, *ground), self.normalised_control(u)), -1)
        return self.net(z) * self.y_scale


@register_residual
class NODEResidual(BlackBox):
    """``node``: ẋ_res = h_θ(φ(x), u), a black-box neural-ODE residual."""

    kind = "node"
    summary = "black-box neural ODE h(x, u)"


@register_residual
class MLPResidual(BlackBox):
    """``mlp``: Δx = h_θ(φ(x), u), a discrete-time residual on the next state (Nagabandi et al. 2018)."""

    kind = "mlp"
    summary = "discrete-time residual on the next state (Nagabandi et al. 2018)"
    discrete = True
