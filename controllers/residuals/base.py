"""What every residual shares: features φ(x), input normalisation with clamping, output scaling,
the options every kind reads, and the registry of kinds.

φ(x) are the features the config names (``residual.features``): ``xy`` (position), ``heading``
(sin θ, cos θ — never the raw, unbounded yaw), ``speed``, ``steer``. With ``residual.inputs =
"body"`` the networks see only (v, δ) and u, and their x, y outputs are the residual in the car's
frame, rotated by θ into the world frame by the predictive model; ``"car"`` adds the ground's grade
and bank under the car (what its IMU reads, ``Plant.measure()``), which the predictive model
supplies (:mod:`controllers.ground`): held from the measurement or read from the known map along
the prediction (``residual.terrain``). Normalisation statistics come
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

from controllers.residuals.inputs import BODY_FEATURES, GROUND_INPUTS, INPUTS, TERRAINS, logged_columns, world_to_body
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
        inputs: ``pose`` — the networks see ``features`` and answer in the world frame (the paper's
            f(x)); ``body`` — they see (v, δ) only and answer in the car's frame (x forward, y left),
            which the model rotates by θ: a residual of a road that is the same everywhere;
            ``car`` — as ``body``, and the ground's grade and bank under the car as two more inputs
            (a residual of the car's own physics on any terrain: the slope, not the place);
            ``auto`` — ``train`` picks one by the rule in
            :func:`~controllers.residuals.inputs.resolve_inputs` and the checkpoint records the choice
            (a residual built directly with ``auto`` is ``pose``).
        members: an ensemble of that many residuals of the kind (:class:`Ensemble`), each from its
            own initialisation and trained on its own loss; the predictive model uses their mean
            and ``train`` reports their disagreement (1: a single residual).
        terrain: how a ``car``-input residual knows the ground over a prediction — ``hold``: the
            grade and bank measured now, held over the horizon (the car's own sensors only: what
            the observers know too; the default, by the rule of docs/learning.md written before
            it was measured); ``map``: read from the plant's known map at each predicted pose
            (``PlantFacts.ground_map``).
    """

    hidden: tuple[int, ...] = (256, 256)
    activation: str = "softplus"
    features: tuple[str, ...] = ("xy", "heading", "speed", "steer")
    clip: float = 4.0
    inputs: str = "auto"
    members: int = 1
    terrain: str = "hold"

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
        if self.inputs not in INPUTS:
            raise UsageError(f"residual.inputs must be one of {', '.join(INPUTS)}, got {self.inputs!r}")
        if self.terrain not in TERRAINS:
            raise UsageError(f"residual.terrain must be one of {', '.join(TERRAINS)}, got {self.terrain!r}")
        if self.members < 1:
            raise UsageError(f"residual.members must be ≥ 1, got {self.members}")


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
        uses_time: True when ``forward`` takes the time t as a third argument (a residual with
            ``car`` inputs takes the ground ``[B, 2]`` there instead: :attr:`context`).
        Options: the options dataclass it is built from.

    Buffers every kind has: the normalisation statistics, ``y_scale`` and ``gate`` — β ∈ [0, 1]
    per state component, fitted after training on held-out task laps (1 until then); the
    predictive model multiplies the residual by it, so β = 0 is the bicycle.

    Args:
        options: hidden widths, activation, features, input clamp and inputs (pose or body).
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
        self.body = options.inputs in ("body", "car")
        self.grounded = options.inputs == "car"
        if self.grounded and (self.uses_time or extra_inputs):
            raise UsageError(f"residual kind {self.kind} has its own extra input: it takes no residual.inputs = 'car'")
        self.features = BODY_FEATURES if self.body else tuple(options.features)
        self.clip = float(options.clip)
        n_in = sum(FEATURES[f] for f in self.features)
        if self.grounded:
            extra_inputs = GROUND_INPUTS
            self.register_buffer("g_mean", torch.zeros(GROUND_INPUTS))
            self.register_buffer("g_std", torch.ones(GROUND_INPUTS))
        self.register_buffer("x_mean", torch.zeros(n_in))
        self.register_buffer("x_std", torch.ones(n_in))
        self.register_buffer("u_mean", torch.zeros(CONTROL_DIM))
        self.register_buffer("u_std", torch.ones(CONTROL_DIM))
        self.register_buffer("y_scale", torch.ones(STATE_DIM))  # output units: the residual's spread in the data
        self.register_buffer("gate", torch.ones(STATE_DIM))  # β: 0 scales a component away
        self.register_buffer("observer_scale", torch.ones(1))  # β's scale under the observer (KIND-dob-mppi)
        self.register_buffer("adapt_scale", torch.ones(1))  # the online head kept (1) or dob-mppi (0): KIND-adapt-mppi
        self.n_in = n_in + extra_inputs

    @property
    def context(self) -> str:
        """What ``forward`` takes beyond (x, u): ``"time"`` (t), ``"ground"`` (the grade and bank
        ``[B, 2]`` under each state) or ``""`` (nothing)."""
        return "time" if self.uses_time else "ground" if self.grounded else ""

    def normalised_state(self, x: torch.Tensor, *ground) -> torch.Tensor:
        """The networks' normalised, clamped inputs of ``x [B, 5]``: φ(x), and with ``car`` inputs
        the ground ``[B, 2]`` after them."""
        z = (state_features(x, self.features) - self.x_mean) / self.x_std
        if self.grounded:
            z = torch.cat((z, (ground[0].to(z.dtype).expand(len(z), -1) - self.g_mean) / self.g_std), -1)
        return z.clamp(-self.clip, self.clip)

    def normalised_control(self, u: torch.Tensor) -> torch.Tensor:
        return ((u - self.u_mean) / self.u_std).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def fit_normalisation(self, x: torch.Tensor, u: torch.Tensor, target: torch.Tensor) -> None:
        """Set the buffers from training data: inputs ``x [N, 5]``, ``u [N, 2]`` and the residual
        the network must produce, ``target [N, 5]`` (ẋ_res, or Δx for a discrete kind), in the
        world frame (turned into the car's frame here for a body-frame residual)."""
        if self.body:
            target = world_to_body(x, target)
        feats = state_features(x, self.features)
        self.x_mean.copy_(feats.mean(0))
        self.x_std.copy_(feats.std(0).clamp_min(1e-6))
        self.u_mean.copy_(u.mean(0))
        self.u_std.copy_(u.std(0).clamp_min(1e-6))
        self.y_scale.copy_(target.std(0).clamp_min(1e-6))

    def output_layers(self) -> list[nn.Linear]:
        """The linear layers whose outputs are the residual (zero-initialised, so a fresh residual
        is exactly zero): by default the last linear layer; a kind with several heads overrides it."""
        linears = [m for m in self.modules() if isinstance(m, nn.Linear)]
        return linears[-1:]

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Fresh weights from torch's generator (seed it first): Xavier-uniform matrices, zero biases,
        zero output layers, β = 1 — a residual that predicts exactly zero and can still learn."""
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
            else:
                nn.init.zeros_(p)
        for layer in self.output_layers():
            nn.init.zeros_(layer.weight)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
        self.gate.fill_(1.0)
        self.observer_scale.fill_(1.0)
        self.adapt_scale.fill_(1.0)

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

    @torch.no_grad()
    def fit_ground(self, ground: torch.Tensor) -> None:
        """Normalise the ground input from the training rows' logged ground ``[N, 4]`` (``car``
        inputs: the columns its ``terrain`` reads, :func:`~controllers.residuals.inputs.logged_columns`)."""
        if self.grounded:
            ground = ground[:, logged_columns(self.options.terrain)]
            self.g_mean.copy_(ground.mean(0))
            self.g_std.copy_(ground.std(0).clamp_min(1e-3))  # a flat road's zero spread is not a unit

    def basis(self, x: torch.Tensor, u: torch.Tensor, *t) -> torch.Tensor:
        """φ(x, u) ``[B, basis_width()]``: features the residual is linear in, for an online head
        (:mod:`controllers.adaptation`). By default its own outputs and a constant; a kind whose
        last layer is linear in known features (ICODE) gives those."""
        r = self(x, u, *t)
        return torch.cat((r, torch.ones_like(r[:, :1])), -1)

    def basis_width(self) -> int:
        return STATE_DIM + 1

    def basis_product(self, x: torch.Tensor, u: torch.Tensor, weights: torch.Tensor, *t) -> tuple:
        """``(φ @ weights [B, C], |φ| [B, 1])`` for φ = :meth:`basis` — what a linear head on the
        basis needs; a kind may compute it without forming φ (ICODE)."""
        phi = self.basis(x, u, *t)
        return phi @ weights, phi.norm(dim=-1, keepdim=True)

    def header(self) -> dict:
        """What a checkpoint must record to rebuild this residual: its kind and options."""
        return {"kind": self.kind, **{k: _plain(v) for k, v in dataclasses.asdict(self.options).items()}}


def _plain(value):
    return list(value) if isinstance(value, tuple) else value


class Ensemble(Residual):
    """``members`` residuals of one kind (Lakshminarayanan et al. 2017): each has its own
    initialisation and normalisation and, in :class:`~controllers.trainer.Trainer`, its own loss
    (the members share only the mini-batches); ``forward`` is their mean, :meth:`spread` their
    standard deviation — how much they disagree where the model is queried. The gate β is the
    ensemble's; the members' own stay 1. Built by :func:`make_residual` when
    ``options.members > 1``; saved and loaded like any residual (the header records ``members``).
    """

    def __init__(self, cls: type[Residual], options: ResidualOptions):
        super().__init__(options)
        single = dataclasses.replace(options, members=1)
        self.members = nn.ModuleList(cls(single) for _ in range(options.members))
        self.kind, self.summary = cls.kind, cls.summary
        self.discrete, self.uses_time = cls.discrete, cls.uses_time

    def member_outputs(self, x: torch.Tensor, u: torch.Tensor, *t) -> torch.Tensor:
        return torch.stack([m(x, u, *t) for m in self.members])

    def forward(self, x: torch.Tensor, u: torch.Tensor, *t) -> torch.Tensor:
        return self.member_outputs(x, u, *t).mean(0)

    def spread(self, x: torch.Tensor, u: torch.Tensor, *t) -> torch.Tensor:
        """``[B, 5]``: the members' standard deviation, in the residual's units (the car's frame
        for a body-frame residual)."""
        return self.member_outputs(x, u, *t).std(0)

    def fit_normalisation(self, x: torch.Tensor, u: torch.Tensor, target: torch.Tensor) -> None:
        for m in self.members:
            m.fit_normalisation(x, u, target)
        self.y_scale.copy_(self.members[0].y_scale)

    def fit_times(self, t: torch.Tensor) -> None:
        for m in self.members:
            m.fit_times(t)

    def fit_ground(self, ground: torch.Tensor) -> None:
        for m in self.members:
            m.fit_ground(ground)

    def output_layers(self) -> list[nn.Linear]:
        return [layer for m in self.members for layer in m.output_layers()]

    @torch.no_grad()
    def reset_parameters(self) -> None:
        for m in self.members:  # one generator, drawn in turn: every member its own start
            m.reset_parameters()
        self.gate.fill_(1.0)

    def flops(self) -> int:
        return sum(m.flops() for m in self.members)

    def inference(self) -> nn.Module:
        return _MeanOf([m.inference() for m in self.members])


class _MeanOf(nn.Module):
    """The mean of some modules' outputs (an ensemble's inference)."""

    def __init__(self, modules: list[nn.Module]):
        super().__init__()
        self.parts = nn.ModuleList(modules)

    def forward(self, *args) -> torch.Tensor:
        return torch.stack([m(*args) for m in self.parts]).mean(0)


def make_residual(kind: str, options: ResidualOptions | None = None) -> Residual:
    """A residual of a registered ``kind`` (its default options when none are given), an
    :class:`Ensemble` of them when ``options.members > 1``."""
    cls = RESIDUALS.get(kind)
    options = options or cls.Options()
    if type(options) is not cls.Options:
        raise UsageError(f"residual kind {kind} takes {cls.Options.__name__}, got {type(options).__name__}")
    return cls(options) if options.members == 1 else Ensemble(cls, options)
