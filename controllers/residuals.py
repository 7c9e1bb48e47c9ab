"""Learned residuals: ICODE (paper Eq. 10), a black-box neural ODE, and a discrete MLP.

All are ``torch.nn.Module`` with ``forward(x [B, 5], u [B, 2])``:

- ``icode``: ẋ_res = f_θ(φ(x)) + Σ_j g_θ,j(φ(x)) u_j — input-affine by construction.
- ``node``: ẋ_res = h_θ(φ(x), u) — a black-box continuous-time residual.
- ``mlp``: Δx = h_θ(φ(x), u) — a discrete-time residual on the next state (Nagabandi et al. 2018).
- ``icode-time``: ICODE whose f and g also see the episode time t — *not* the paper's ICODE,
  which is autonomous; a separate kind that measures how much of δ(t) a time input recovers.

φ(x) are the features the config names (``residual.features``): ``xy`` (position), ``heading``
(sin θ, cos θ — never the raw, unbounded yaw), ``speed``, ``steer``. Normalisation statistics come
from the training data and live in the module's buffers (saved with its weights). Normalised
inputs are clamped to ±``clip`` standard deviations, so a network queried far outside its data (as
MPPI will do) sees the edge of its data, not an extrapolation; the control u enters ICODE linearly
and is not clamped, which keeps ICODE exactly affine in u.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

from mjx_vehicle.errors import UsageError

FEATURES = {"xy": 2, "heading": 2, "speed": 1, "steer": 1}
ACTIVATIONS = {"softplus": nn.Softplus, "tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}
KINDS = ("icode", "node", "mlp", "icode-time")
CONTINUOUS = ("icode", "node", "icode-time")


def mlp(sizes: list[int], activation: str) -> nn.Sequential:
    """Linear layers with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


def state_features(x: torch.Tensor, features: tuple[str, ...]) -> torch.Tensor:
    """φ(x): ``[B, 5] → [B, F]`` in the order of ``features``."""
    parts = []
    for name in features:
        if name == "xy":
            parts.append(x[:, 0:2])
        elif name == "heading":
            parts.append(torch.stack((torch.sin(x[:, 2]), torch.cos(x[:, 2])), -1))
        elif name == "speed":
            parts.append(x[:, 3:4])
        elif name == "steer":
            parts.append(x[:, 4:5])
    return torch.cat(parts, -1)


class Residual(nn.Module):
    """Shared machinery: features, input normalisation with clamping, output scaling.

    Args:
        kind: one of ``KINDS``.
        hidden: hidden widths, e.g. [256, 256] (Table I: 3 linear layers).
        activation: a name from ``ACTIVATIONS``.
        features: names from ``FEATURES``.
        clip: clamp on normalised inputs (standard deviations).
    """

    def __init__(
        self, kind: str, hidden: tuple[int, ...], activation: str, features: tuple[str, ...], clip: float = 4.0
    ):
        super().__init__()
        if kind not in KINDS:
            raise UsageError(f"unknown residual kind {kind!r}; known: {', '.join(KINDS)}")
        unknown = [f for f in features if f not in FEATURES]
        if unknown or not features:
            raise UsageError(
                f"residual.features must be a non-empty subset of {', '.join(FEATURES)}, got {list(features)}"
            )
        self.kind, self.hidden, self.activation = kind, tuple(hidden), activation
        self.features, self.clip = tuple(features), float(clip)
        n_in = sum(FEATURES[f] for f in self.features)
        self.register_buffer("x_mean", torch.zeros(n_in))
        self.register_buffer("x_std", torch.ones(n_in))
        self.register_buffer("u_mean", torch.zeros(2))
        self.register_buffer("u_std", torch.ones(2))
        self.register_buffer("y_scale", torch.ones(5))  # output units: the residual's spread in the data
        self.n_in = n_in

    def normalised_state(self, x: torch.Tensor) -> torch.Tensor:
        z = (state_features(x, self.features) - self.x_mean) / self.x_std
        return z.clamp(-self.clip, self.clip)

    def normalised_control(self, u: torch.Tensor) -> torch.Tensor:
        return ((u - self.u_mean) / self.u_std).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def fit_normalisation(self, x: torch.Tensor, u: torch.Tensor, target: torch.Tensor) -> None:
        """Set the buffers from training data: inputs ``x [N, 5]``, ``u [N, 2]`` and the residual
        the network must produce, ``target [N, 5]`` (ẋ_res for continuous kinds, Δx for ``mlp``)."""
        feats = state_features(x, self.features)
        self.x_mean.copy_(feats.mean(0))
        self.x_std.copy_(feats.std(0).clamp_min(1e-6))
        self.u_mean.copy_(u.mean(0))
        self.u_std.copy_(u.std(0).clamp_min(1e-6))
        self.y_scale.copy_(target.std(0).clamp_min(1e-6))

    def header(self) -> dict:
        return {
            "kind": self.kind,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "features": list(self.features),
            "clip": self.clip,
        }


class ICODE(Residual):
    """ẋ_res = f_θ(x) + Σ_j g_θ,j(x) u_j (paper Eq. 10).

    ``shared=False`` (default): two separate networks, as drawn in the paper's Fig. 1.
    ``shared=True``: one trunk, two linear heads for f and g. Either way each output passes three
    linear layers and the input-affine structure is exact. Measured (docs/results.md): separate
    networks fit a known input-affine residual about 3× more accurately (``python -m
    experiments.icode_heads``) and track better inside MPPI on all three kinematic paths, at 1.4×
    ([64, 64]) to 1.8× ([256, 256]) the cost per MPPI rollout.
    """

    def __init__(
        self,
        hidden=(256, 256),
        activation="softplus",
        features=("xy", "heading", "speed", "steer"),
        clip=4.0,
        shared: bool = False,
        extra_inputs: int = 0,
    ):
        super().__init__("icode", hidden, activation, features, clip)
        self.shared = shared
        self.n_in += extra_inputs  # inputs beyond φ(x) that a subclass appends (icode-time: t)
        if shared:
            self.trunk = mlp([self.n_in, *hidden], activation)
            self.trunk.append(ACTIVATIONS[activation]())
            self.f_head = nn.Linear(hidden[-1], 5)
            self.g_head = nn.Linear(hidden[-1], 5 * 2)
        else:
            self.f_net = mlp([self.n_in, *hidden, 5], activation)
            self.g_net = mlp([self.n_in, *hidden, 5 * 2], activation)

    def header(self) -> dict:
        return {**super().header(), "shared": self.shared}

    def _drift_and_gain(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.shared:
            h = self.trunk(z)
            f, g = self.f_head(h), self.g_head(h)
        else:
            f, g = self.f_net(z), self.g_net(z)
        return f * self.y_scale, g.view(-1, 5, 2) * self.y_scale[:, None]

    def _affine(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        f, g = self._drift_and_gain(z)
        un = (u - self.u_mean) / self.u_std  # affine in u: no clamp here
        return f + torch.einsum("bij,bj->bi", g, un)

    def drift_and_gain(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """f(x) ``[B, 5]`` and g(x) ``[B, 5, 2]`` in physical units (per unit of *normalised* u)."""
        return self._drift_and_gain(self.normalised_state(x))

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self._affine(self.normalised_state(x), u)


class BlackBox(Residual):
    """``node``: ẋ_res = h(x, u); ``mlp``: Δx = h(x, u). One MLP on concat(φ(x), u)."""

    def __init__(
        self,
        kind: str,
        hidden=(256, 256),
        activation="softplus",
        features=("xy", "heading", "speed", "steer"),
        clip=4.0,
    ):
        super().__init__(kind, hidden, activation, features, clip)
        self.net = mlp([self.n_in + 2, *hidden, 5], activation)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        z = torch.cat((self.normalised_state(x), self.normalised_control(u)), -1)
        return self.net(z) * self.y_scale


class TimeICODE(ICODE):
    """``icode-time``: ẋ_res = f_θ(x, t) + Σ_j g_θ,j(x, t) u_j — ICODE with the episode time t as
    one more (normalised, clamped) input. Still exactly affine in u. ``forward(x, u, t)``; t is a
    float (one time for the batch, as in MPPI) or a tensor ``[B]`` (training on transitions)."""

    uses_time = True

    def __init__(self, *args, **kwargs):  # ICODE's arguments; the time is one extra input
        super().__init__(*args, **kwargs, extra_inputs=1)
        self.kind = "icode-time"
        self.register_buffer("t_mean", torch.zeros(1))
        self.register_buffer("t_std", torch.ones(1))

    @torch.no_grad()
    def fit_times(self, t: torch.Tensor) -> None:
        self.t_mean.copy_(t.mean().reshape(1))
        self.t_std.copy_(t.std().clamp_min(1e-6).reshape(1))

    def forward(self, x: torch.Tensor, u: torch.Tensor, t=0.0) -> torch.Tensor:
        t = torch.as_tensor(t, dtype=x.dtype, device=x.device).expand(x.shape[0])
        tz = ((t - self.t_mean) / self.t_std).clamp(-self.clip, self.clip)[:, None]
        return self._affine(torch.cat((self.normalised_state(x), tz), -1), u)


def make_residual(kind: str, hidden, activation: str, features, clip: float = 4.0, shared: bool = False) -> Residual:
    """Build a residual by name; an unknown name lists the known ones."""
    if kind == "icode":
        return ICODE(tuple(hidden), activation, tuple(features), clip, shared)
    if kind == "icode-time":
        return TimeICODE(tuple(hidden), activation, tuple(features), clip, shared)
    if kind in ("node", "mlp"):
        return BlackBox(kind, tuple(hidden), activation, tuple(features), clip)
    raise UsageError(f"unknown residual kind {kind!r}; known: {', '.join(KINDS)}")
