"""ICODE, the input-concomitant neural ODE (paper Eq. 10), and ``icode-time`` (a probe, not the
paper's method).

The control u enters ICODE linearly and is not clamped, which keeps ICODE exactly affine in u.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from controllers.residuals.base import ACTIVATIONS, Residual, ResidualOptions, mlp, register_residual
from mjx_vehicle.conventions import CONTROL_DIM, STATE_DIM


@dataclass(frozen=True)
class ICODEOptions(ResidualOptions):
    """ICODE's ``[residual]`` keys: the common ones, and ``shared`` — separate f and g networks
    (False, the paper's Fig. 1) or one trunk with two heads (True; cheaper, less accurate —
    docs/results.md of eb31983)."""

    shared: bool = False


@register_residual
class ICODE(Residual):
    """ẋ_res = f_θ(x) + Σ_j g_θ,j(x) u_j (paper Eq. 10).

    ``shared=False`` (default): two separate networks, as drawn in the paper's Fig. 1.
    ``shared=True``: one trunk, two linear heads for f and g. Either way each output passes three
    linear layers and the input-affine structure is exact. Measured (docs/results.md of eb31983): separate
    networks fit a known input-affine residual about 3× more accurately and track better inside
    MPPI on all three kinematic paths, at 1.4× ([64, 64]) to 1.8× ([256, 256]) the cost per MPPI
    rollout.
    """

    kind = "icode"
    summary = "f(x) + Σ g_j(x) u_j, input-affine neural ODE (paper Eq. 10)"
    Options = ICODEOptions

    def __init__(self, options: ICODEOptions | None = None, extra_inputs: int = 0):
        options = options or ICODEOptions()
        super().__init__(options, extra_inputs)
        self.shared = options.shared
        hidden, activation = self.hidden, self.activation
        if self.shared:
            self.trunk = mlp([self.n_in, *hidden], activation)
            self.trunk.append(ACTIVATIONS[activation]())
            self.f_head = nn.Linear(hidden[-1], STATE_DIM)
            self.g_head = nn.Linear(hidden[-1], STATE_DIM * CONTROL_DIM)
        else:
            self.f_net = mlp([self.n_in, *hidden, STATE_DIM], activation)
            self.g_net = mlp([self.n_in, *hidden, STATE_DIM * CONTROL_DIM], activation)

    def output_layers(self) -> list[nn.Linear]:
        if self.shared:
            return [self.f_head, self.g_head]
        return [self.f_net[-1], self.g_net[-1]]

    def _drift_and_gain(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.shared:
            h = self.trunk(z)
            f, g = self.f_head(h), self.g_head(h)
        else:
            f, g = self.f_net(z), self.g_net(z)
        return f * self.y_scale, g.view(-1, STATE_DIM, CONTROL_DIM) * self.y_scale[:, None]

    def _affine(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        f, g = self._drift_and_gain(z)
        un = (u - self.u_mean) / self.u_std  # affine in u: no clamp here
        return torch.baddbmm(f[:, :, None], g, un[:, :, None])[:, :, 0]  # f + Σ_j g_j ū_j

    def drift_and_gain(self, x: torch.Tensor, *ground) -> tuple[torch.Tensor, torch.Tensor]:
        """f(x) ``[B, 5]`` and g(x) ``[B, 5, 2]`` in physical units (per unit of *normalised* u)."""
        return self._drift_and_gain(self.normalised_state(x, *ground))

    def forward(self, x: torch.Tensor, u: torch.Tensor, *ground) -> torch.Tensor:
        """ẋ_res ``[B, 5]`` at ``x [B, 5]``, ``u [B, 2]`` (and the ground ``[B, 2]`` with ``car`` inputs)."""
        return self._affine(self.normalised_state(x, *ground), u)

    def _net_input(self, x: torch.Tensor, *ground) -> torch.Tensor:
        return self.normalised_state(x, *ground)

    def basis(self, x: torch.Tensor, u: torch.Tensor, *t) -> torch.Tensor:
        """The inputs of ICODE's last layers: ``[h_f, h_g ⊗ ū, ū, 1]`` (h the last hidden features
        of f and g, or of the shared trunk twice over; ū the normalised control), so that the
        residual is exactly linear in them and a head on them is its last layer (affine in u)."""
        z = self._net_input(x, *t)
        if self.shared:
            h_f = h_g = self.trunk(z)
        else:
            h_f, h_g = self.f_net[:-1](z), self.g_net[:-1](z)
        un = (u - self.u_mean) / self.u_std
        outer = (h_g[:, :, None] * un[:, None, :]).flatten(1)
        return torch.cat((h_f, outer, un, torch.ones_like(un[:, :1])), -1)

    def basis_width(self) -> int:
        return 3 * self.hidden[-1] + CONTROL_DIM + 1

    def basis_product(self, x: torch.Tensor, u: torch.Tensor, weights: torch.Tensor, *t) -> tuple:
        """:meth:`basis` ``@ weights`` and ``|φ|`` without forming φ: ``h_f W_f + Σ_j ū_j (h_g W_gj)
        + ū W_u + w_1`` and ``|φ|² = |h_f|² + |h_g|²|ū|² + |ū|² + 1`` (the same numbers to
        rounding, a test; the online head's hot path)."""
        z = self._net_input(x, *t)
        if self.shared:
            h_f = h_g = self.trunk(z)
        else:
            h_f, h_g = self.f_net[:-1](z), self.g_net[:-1](z)
        width, c = h_f.shape[1], weights.shape[1]
        w_f, w_g, w_u, w_1 = weights.split((width, width * CONTROL_DIM, CONTROL_DIM, 1))
        un = (u - self.u_mean) / self.u_std
        per_u = (h_g @ w_g.reshape(width, CONTROL_DIM * c)).view(-1, CONTROL_DIM, c)  # [B, 2, C]
        out = torch.addmm(torch.baddbmm(w_1, un[:, None], per_u)[:, 0], h_f, w_f) + un @ w_u
        squares = h_f.square().sum(-1) + h_g.square().sum(-1) * un.square().sum(-1) + un.square().sum(-1) + 1.0
        return out, squares.sqrt()[:, None]

    def inference(self) -> nn.Module:
        """The fused forward (:class:`FusedICODE`) for two networks; the trunk ICODE as it is."""
        return self if self.shared else FusedICODE(self)


@register_residual
class TimeICODE(ICODE):
    """``icode-time``: ẋ_res = f_θ(x, t) + Σ_j g_θ,j(x, t) u_j — ICODE with the episode time t as
    one more (normalised, clamped) input. Still exactly affine in u. ``forward(x, u, t)``; t is a
    float (one time for the batch, as in MPPI) or a tensor ``[B]`` (training on transitions)."""

    kind = "icode-time"
    summary = "ICODE that also sees the episode time (not the paper's method; a probe of δ(t))"
    uses_time = True

    def __init__(self, options: ICODEOptions | None = None):
        super().__init__(options, extra_inputs=1)
        self.register_buffer("t_mean", torch.zeros(1))
        self.register_buffer("t_std", torch.ones(1))

    @torch.no_grad()
    def fit_times(self, t: torch.Tensor) -> None:
        self.t_mean.copy_(t.mean().reshape(1))
        self.t_std.copy_(t.std().clamp_min(1e-6).reshape(1))

    def _net_input(self, x: torch.Tensor, t=0.0) -> torch.Tensor:
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device).expand(x.shape[0])
        tz = ((t - self.t_mean) / self.t_std).clamp(-self.clip, self.clip)[:, None]
        return torch.cat((self.normalised_state(x), tz), -1)

    def forward(self, x: torch.Tensor, u: torch.Tensor, t=0.0) -> torch.Tensor:
        return self._affine(self._net_input(x, t), u)

    def inference(self) -> nn.Module:
        return self  # the time input is not fused


class FusedICODE(nn.Module):
    """ICODE's forward for inference with the two networks fused: f and g share one batched matmul
    per layer (their weights stacked), and the last layers and the input-affine sum
    f + Σ_j g_j u_j are one matmul (the "affine head"): with h_f, h_g the last hidden layers,
    ``[h_f, h_g ⊗ ū, ū] @ W`` where ū is the normalised control. The output scaling is folded into
    W. A snapshot of the weights when it is built (after training); equal to ``ICODE.forward`` to
    float rounding (a test checks it).

    Args:
        icode: a two-network ICODE (``shared=False``).
    """

    def __init__(self, icode: ICODE):
        super().__init__()
        self.icode = icode  # its normalisation buffers; moves with this module
        f = [m for m in icode.f_net if isinstance(m, nn.Linear)]
        g = [m for m in icode.g_net if isinstance(m, nn.Linear)]
        self.act = ACTIVATIONS[icode.activation]()
        with torch.no_grad():
            self.register_buffer("w_in", torch.stack((f[0].weight.T, g[0].weight.T)))  # [2, in, h]
            self.register_buffer("b_in", torch.stack((f[0].bias, g[0].bias))[:, None])  # [2, 1, h]
            self.hidden_layers = len(f) - 2
            for i, (a, b) in enumerate(zip(f[1:-1], g[1:-1], strict=True)):  # [2, h_in, h_out], [2, 1, h_out]
                self.register_buffer(f"w_hidden{i}", torch.stack((a.weight.T, b.weight.T)))
                self.register_buffer(f"b_hidden{i}", torch.stack((a.bias, b.bias))[:, None])
            y = icode.y_scale
            width = f[-1].in_features
            w_f = (f[-1].weight * y[:, None]).T  # [h, 5]
            w_g = (g[-1].weight.view(STATE_DIM, CONTROL_DIM, width) * y[:, None, None]).permute(2, 1, 0)  # [h, 2, 5]
            b_g = (g[-1].bias.view(STATE_DIM, CONTROL_DIM) * y[:, None]).T  # [2, 5]
            self.register_buffer("w_head", torch.cat((w_f, w_g.reshape(width * CONTROL_DIM, STATE_DIM), b_g)))
            self.register_buffer("b_head", f[-1].bias * y)

    def forward(self, x: torch.Tensor, u: torch.Tensor, *ground) -> torch.Tensor:
        icode = self.icode
        z = icode.normalised_state(x, *ground)
        h = self.act(torch.baddbmm(self.b_in, z.expand(2, -1, -1), self.w_in))  # [2, B, h]
        for i in range(self.hidden_layers):
            h = self.act(torch.baddbmm(getattr(self, f"b_hidden{i}"), h, getattr(self, f"w_hidden{i}")))
        un = (u - icode.u_mean) / icode.u_std
        outer = (h[1][:, :, None] * un[:, None, :]).flatten(1)  # h_g ⊗ ū, [B, 2h]
        return torch.addmm(self.b_head, torch.cat((h[0], outer, un), 1), self.w_head)
