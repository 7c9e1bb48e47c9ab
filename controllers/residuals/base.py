"""What every residual shares: features φ(x), input normalisation with clamping, output scaling,
the options every kind reads, and the registry of kinds.

φ(x) are the features the config names (``residual.features``): ``xy`` (position), ``heading``
(sin θ, cos θ — never the raw, unbounded yaw), ``speed``, ``steer``. Normalisation statistics come
from the training data and live in the module's buffers (saved with its weights). Normalised
inputs are clamped to ±``clip`` standard deviations, so a network queried far outside its data (as
MPPI will do) sees the edge of its data, not an extrapolation.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from mjx_vehicle.conventions import CONTROL_DIM, SPEED, STATE_DIM, STEER, YAW, X
from mjx_vehicle.errors import UsageError
from mjx_vehicle.registry import Choice, Registry

FEATURES = {"xy": 2, "heading": 2, "speed": 1, "steer": 1}
ACTIVATIONS = {"softplus": nn.Softplus, "tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}


@dataclass(frozen=True)
class ResidualOptions:
    """``[residual]`` keys every kind reads.

    Attributes:
        hidden, activation: Table I ([256, 256], Softplus; 3 linear layers).
        features: what the networks see of the state — ``xy`` (position), ``heading`` (sin θ, cos θ),
            ``speed``, ``steer``. The default is the whole state, as in the paper's f(x).
        clip: normalised inputs are clamped to ±clip standard deviations of the training data.
    """

    hidden: tuple[int, ...] = (256, 256)
    activation: str = "softplus"
    features: tuple[str, ...] = ("xy", "heading", "speed", "steer")
    clip: float = 4.0

    def __post_init__(self):
        f = self.features
        if not f or any(name not in FEATURES for name in f) or len(set(f)) != len(f):
            raise UsageError(f"residual.features must be distinct names from {', '.join(FEATURES)}, got {list(f)}")
        if not self.clip > 0:
            raise UsageError(f"residual.clip must be > 0, got {self.clip}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise UsageError(f"residual.hidden must be a non-empty list of positive widths, got {list(self.hidden)}")
        if self.activation not in ACTIVATIONS:
            raise UsageError(f"residual.activation must be one of {', '.join(ACTIVATIONS)}, got {self.activation!r}")


RESIDUALS: Registry[type[Residual]] = Registry(
    "residual kind", group="mjx_vehicle.residuals", scan="controllers.residuals"
)


def register_residual(cls: type[Residual]) -> type[Residual]:
    """Class decorator: register ``cls`` under ``cls.kind`` with ``cls.summary`` and ``cls.Options``."""
    RESIDUALS.add(cls.kind, cls, cls.summary, options=cls.Options)
    return cls


@dataclass(frozen=True)
class ResidualConfig(Choice):
    """Config section ``[residual]`` (read by ``train``): ``kind`` and that kind's options."""

    registry = RESIDUALS
    selector = "kind"
    name: str = "icode"

    @property
    def kind(self) -> str:
        return self.name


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
            parts.append(x[:, X : X + 2])
        elif name == "heading":
            parts.append(torch.stack((torch.sin(x[:, YAW]), torch.cos(x[:, YAW])), -1))
        elif name == "speed":
            parts.append(x[:, SPEED : SPEED + 1])
        elif name == "steer":
            parts.append(x[:, STEER : STEER + 1])
    return torch.cat(parts, -1)


class Residual(nn.Module):
    """Shared machinery: features, input normalisation with clamping, output scaling.

    Class attributes a kind sets:
        kind: its registered name; summary: one line for ``mjx-vehicle list``.
        discrete: True when it predicts the next-state correction Δx instead of ẋ_res.
        uses_time: True when ``forward`` takes the time t as a third argument.
        Options: the options dataclass it is built from.

    Args:
        options: hidden widths, activation, features and input clamp.
        extra_inputs: network inputs beyond φ(x) that a subclass appends.
    """

    kind: ClassVar[str]
    summary: ClassVar[str] = ""
    discrete: ClassVar[bool] = False
    uses_time: ClassVar[bool] = False
    Options: ClassVar[type[ResidualOptions]] = ResidualOptions

    def __init__(self, options: ResidualOptions, extra_inputs: int = 0):
        super().__init__()
        self.options = options
        self.hidden, self.activation = tuple(options.hidden), options.activation
        self.features, self.clip = tuple(options.features), float(options.clip)
        n_in = sum(FEATURES[f] for f in self.features)
        self.register_buffer("x_mean", torch.zeros(n_in))
        self.register_buffer("x_std", torch.ones(n_in))
        self.register_buffer("u_mean", torch.zeros(CONTROL_DIM))
        self.register_buffer("u_std", torch.ones(CONTROL_DIM))
        self.register_buffer("y_scale", torch.ones(STATE_DIM))  # output units: the residual's spread in the data
        self.n_in = n_in + extra_inputs

    def normalised_state(self, x: torch.Tensor) -> torch.Tensor:
        z = (state_features(x, self.features) - self.x_mean) / self.x_std
        return z.clamp(-self.clip, self.clip)

    def normalised_control(self, u: torch.Tensor) -> torch.Tensor:
        return ((u - self.u_mean) / self.u_std).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def fit_normalisation(self, x: torch.Tensor, u: torch.Tensor, target: torch.Tensor) -> None:
        """Set the buffers from training data: inputs ``x [N, 5]``, ``u [N, 2]`` and the residual
        the network must produce, ``target [N, 5]`` (ẋ_res, or Δx for a discrete kind)."""
        feats = state_features(x, self.features)
        self.x_mean.copy_(feats.mean(0))
        self.x_std.copy_(feats.std(0).clamp_min(1e-6))
        self.u_mean.copy_(u.mean(0))
        self.u_std.copy_(u.std(0).clamp_min(1e-6))
        self.y_scale.copy_(target.std(0).clamp_min(1e-6))

    def flops(self) -> int:
        """Floating-point operations of one forward per sample: 2 × the multiply-adds of its linear
        layers (the activations and the normalisation are not counted)."""
        return sum(2 * m.in_features * m.out_features for m in self.modules() if isinstance(m, nn.Linear))

    def inference(self) -> nn.Module:
        """A module computing the same ``forward`` faster, for rollouts after training (a snapshot
        of the weights); the residual itself by default."""
        return self

    def fit_times(self, t: torch.Tensor) -> None:
        """Normalise the time input from the training times ``t [N]`` (kinds with ``uses_time``)."""

    def header(self) -> dict:
        """What a checkpoint must record to rebuild this residual: its kind and options."""
        return {"kind": self.kind, **{k: _plain(v) for k, v in dataclasses.asdict(self.options).items()}}


def _plain(value):
    return list(value) if isinstance(value, tuple) else value


def make_residual(kind: str, options: ResidualOptions | None = None) -> Residual:
    """A residual of a registered ``kind`` (its default options when none are given)."""
    cls = RESIDUALS.get(kind)
    options = options or cls.Options()
    if type(options) is not cls.Options:
        raise UsageError(f"residual kind {kind} takes {cls.Options.__name__}, got {type(options).__name__}")
    return cls(options)
