"""Learned-model controllers: MPPI over f_nom + a trained residual, guarded by the nominal model.

Two families, each a function of the context and a residual kind:

- ``KIND-mppi`` (:func:`learned_mppi`): the residual alone, e.g. ``icode-mppi``, ``node-mppi``;
- ``KIND-dob-mppi`` (:func:`learned_dob_mppi`): the residual plus a disturbance observer on what
  it misses, e.g. ``icode-dob-mppi``.

Both are registered for every residual kind in :data:`controllers.residuals.RESIDUALS` — a kind
from a plugin package included — as a :class:`LearnedController` (family, kind), so
:func:`residual_kind` tells which trained model a controller needs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from controllers.cost import TrackingCost
from controllers.guard import GuardedMPPI
from controllers.models import HOLDS, PredictiveModel, inference_model
from controllers.observers import ObserverConfig
from controllers.registry import CONTROLLERS, ControllerContext
from controllers.residuals import RESIDUALS, Residual
from mjx_vehicle.episode import Controller
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class LearnedOptions:
    """``[controller]`` keys of a learned-model controller.

    Attributes:
        model: a trained residual checkpoint (``DIR/model.pt`` from ``train``; ``run --model``).
        hold: ``step`` (default) evaluates the residual once per control period and holds it over
            the four RK4 stages — 3× faster than ``stage``, the model as trained, at the same
            closed-loop RMSE within 3% (README, "Speed").
        fused: roll out the residual's fused inference module (ICODE: f and g stacked, one affine
            head) — measured slower on this CPU (README, "Speed"), kept for accelerators.
    """

    model: str = ""
    hold: str = "step"
    fused: bool = False

    def __post_init__(self):
        if self.hold not in HOLDS:
            raise UsageError(f"controller.hold must be one of {', '.join(HOLDS)}, got {self.hold!r}")


def learned_name(kind: str) -> str:
    """The learned-model controller of a residual kind."""
    return f"{kind}-mppi"


def observed_name(kind: str) -> str:
    """The learned-model controller of a residual kind with a disturbance observer on top."""
    return f"{kind}-dob-mppi"


def trained_residual(ctx: ControllerContext, kind: str) -> Residual:
    """``ctx.residual``, or the checkpoint ``ctx.options.model`` (which must hold a ``kind`` residual)."""
    from controllers.checkpoint import load_checkpoint

    if ctx.residual is not None:
        return ctx.residual
    model = ctx.options.model if ctx.options is not None else ""
    if not model:
        raise UsageError(
            f"controller {learned_name(kind)} (and {observed_name(kind)}) needs a trained residual: "
            "--model DIR/model.pt (from `train`)"
        )
    residual, _ = load_checkpoint(model, ctx.vehicle, kind=kind)
    return residual


def _guarded(ctx: ControllerContext, kind: str, observer: ObserverConfig | None) -> GuardedMPPI:
    residual = trained_residual(ctx, kind)
    options = ctx.options or LearnedOptions()  # train's rounds pass a residual and no options
    scale = residual.y_scale.double().cpu().numpy() * (1.0 if residual.discrete else ctx.vehicle.dt)
    return GuardedMPPI(
        inference_model(ctx.vehicle, residual, options.hold, options.fused),
        PredictiveModel(ctx.vehicle),
        TrackingCost(ctx.cost),
        ctx.mppi,
        ctx.vehicle,
        ctx.seed,
        scale,
        ctx.guard.window,
        ctx.guard.margin,
        ctx.guard.enabled,
        observer,
    )


def learned_mppi(ctx: ControllerContext, kind: str) -> GuardedMPPI:
    """``KIND-mppi``: MPPI over f_nom + a trained residual of ``kind``, guarded by the nominal model
    (it falls back to nominal MPPI while the residual predicts worse)."""
    return _guarded(ctx, kind, observer=None)


def learned_dob_mppi(ctx: ControllerContext, kind: str) -> GuardedMPPI:
    """``KIND-dob-mppi``: :func:`learned_mppi` plus a disturbance observer (``[observer]``) that
    estimates what the residual leaves over; the guard falls back to ``dob-mppi``."""
    return _guarded(ctx, kind, observer=ctx.observer)


@dataclass(frozen=True)
class LearnedController:
    """The registered factory of one learned-model controller: ``family(ctx, kind)``."""

    family: Callable[[ControllerContext, str], Controller]
    kind: str

    def __call__(self, ctx: ControllerContext) -> Controller:
        return self.family(ctx, self.kind)


def register_learned(kind: str) -> None:
    """Register ``KIND-mppi`` and ``KIND-dob-mppi`` for the residual kind ``kind``."""
    about = f"a residual of kind {kind} ({RESIDUALS.doc(kind)})"
    CONTROLLERS.add(
        learned_name(kind),
        LearnedController(learned_mppi, kind),
        f"MPPI on f_nom + {about}; guarded, needs --model",
        options=LearnedOptions,
    )
    CONTROLLERS.add(
        observed_name(kind),
        LearnedController(learned_dob_mppi, kind),
        f"{learned_name(kind)} plus a disturbance observer on what the residual misses; guarded, needs --model",
        options=LearnedOptions,
    )


def residual_kind(controller: str) -> str | None:
    """The residual kind whose trained model ``controller`` needs, or None for a controller that
    needs none (an unknown name raises UsageError)."""
    factory = CONTROLLERS.get(controller)
    return factory.kind if isinstance(factory, LearnedController) else None


for _kind in RESIDUALS:
    register_learned(_kind)
