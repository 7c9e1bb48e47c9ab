"""A residual kind: ẋ_res = W [φ(x), u] + b, linear in the normalised features and the control.
Registering it gives ``linear-mppi`` and ``linear-dob-mppi`` as well."""

import torch
from torch import nn

from controllers.residuals import Residual, ResidualOptions, register_residual
from mjx_vehicle.conventions import CONTROL_DIM, STATE_DIM


@register_residual
class LinearResidual(Residual):
    kind = "linear"
    summary = "ẋ_res linear in φ(x) and u — from the demo plugin"

    def __init__(self, options: ResidualOptions | None = None):
        super().__init__(options or ResidualOptions())
        self.net = nn.Linear(self.n_in + CONTROL_DIM, STATE_DIM)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        z = torch.cat((self.normalised_state(x), self.normalised_control(u)), -1)
        return self.net(z) * self.y_scale
