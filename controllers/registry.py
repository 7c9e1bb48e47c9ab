"""The controller registry. A factory takes a :class:`ControllerContext` and returns a
:class:`~mjx_vehicle.episode.Controller`; controllers with options register their options
dataclass, whose keys sit in ``[controller]`` beside ``name``.

Every residual kind in :data:`controllers.residuals.RESIDUALS` gets a learned-model controller,
``KIND-mppi`` (:func:`learned_name`), registered here from the residual registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

from controllers.cost import CostWeights, TrackingCost
from controllers.guard import GuardConfig, GuardedMPPI
from controllers.models import HOLDS, OracleModel, PredictiveModel, inference_model
from controllers.mppi import MPPI, MPPIConfig
from controllers.observers import DisturbanceObserverMPPI, ObserverConfig
from controllers.residuals import RESIDUALS, Residual
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import Controller
from mjx_vehicle.errors import UsageError
from mjx_vehicle.registry import Choice, Registry


@dataclass(frozen=True)
class ControllerContext:
    """What a controller factory may use.

    Attributes:
        vehicle: the controller's vehicle model parameters.
        mppi: MPPI hyper-parameters.
        cost: tracking-cost weights.
        disturbance: the δ(t) realisation the plant applies — read only by the oracle.
        seed: seed for the controller's random generator.
        options: the controller's own ``[controller]`` options (its registered dataclass), or None.
        guard: the learned-model guard's settings.
        observer: the disturbance observer's settings.
        residual: a trained residual to use as it is (``train`` passes the one it is fitting),
            instead of loading ``options.model``.
        simulator: ``simulator(nsim, nthread)`` — copies of the plant to roll out from its current
            state (physics plants), or a function that returns None.
        bicycle_plant: whether the plant is the kinematic bicycle plus δ(t), which oracle-mppi needs.
    """

    vehicle: VehicleParams
    mppi: MPPIConfig
    cost: CostWeights
    disturbance: Disturbance
    seed: int = 0
    options: object = None
    guard: GuardConfig = field(default_factory=GuardConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    residual: Residual | None = None
    simulator: Callable[[int, int], object] = lambda nsim, nthread: None
    bicycle_plant: bool = True


ControllerFactory = Callable[[ControllerContext], Controller]
CONTROLLERS: Registry[ControllerFactory] = Registry("controller")
NOMINAL = "mppi"
"""The baseline every other controller is compared with (ratios in the tables)."""


@dataclass(frozen=True)
class ControllerConfig(Choice):
    """Section ``[controller]``: a registered controller (``name``) and its options beside it."""

    registry = CONTROLLERS
    name: str = NOMINAL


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


@CONTROLLERS.register(NOMINAL, "MPPI on the nominal kinematic bicycle")
def nominal_mppi(ctx: ControllerContext) -> MPPI:
    return MPPI(PredictiveModel(ctx.vehicle), TrackingCost(ctx.cost), ctx.mppi, ctx.vehicle, seed=ctx.seed)


@CONTROLLERS.register(
    "oracle-mppi",
    "MPPI whose model adds the paper's δ(t): the plant itself on kinematic, the ceiling there",
    requires=("bicycle",),
)
def oracle_mppi(ctx: ControllerContext) -> MPPI:
    if not ctx.bicycle_plant:
        raise UsageError(
            "controller oracle-mppi rolls out the kinematic bicycle plus δ(t), which is not this plant's model; "
            "on an MJCF plant use mujoco-mppi (rollouts through the plant's own physics)"
        )
    model = OracleModel(ctx.vehicle, ctx.disturbance)
    return MPPI(model, TrackingCost(ctx.cost), ctx.mppi, ctx.vehicle, seed=ctx.seed)


@CONTROLLERS.register("dob-mppi", "MPPI with a disturbance observer: filtered last-step residual held over the horizon")
def dob_mppi(ctx: ControllerContext) -> DisturbanceObserverMPPI:
    return DisturbanceObserverMPPI(ctx.vehicle, TrackingCost(ctx.cost), ctx.mppi, ctx.seed, ctx.observer.alpha)


def learned_name(kind: str) -> str:
    """The learned-model controller of a residual kind."""
    return f"{kind}-mppi"


def observed_name(kind: str) -> str:
    """The learned-model controller of a residual kind with a disturbance observer on top."""
    return f"{kind}-dob-mppi"


LEARNED: dict[str, str] = {}
"""Learned-model controller → the residual kind it needs a trained model of (filled below)."""


def trained_residual(ctx: ControllerContext, kind: str) -> Residual:
    """``ctx.residual``, or the checkpoint ``ctx.options.model`` (which must hold a ``kind`` residual)."""
    from controllers.training import load_checkpoint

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


def learned_mppi(ctx: ControllerContext, kind: str, observed: bool = False) -> GuardedMPPI:
    """MPPI over f_nom + a trained residual of ``kind``, guarded by the nominal model; with
    ``observed`` a disturbance observer (gain ``[observer] alpha``) estimates what the residual
    leaves over."""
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
        ctx.observer.alpha if observed else None,
    )


for _kind in RESIDUALS:
    CONTROLLERS.add(
        learned_name(_kind),
        partial(learned_mppi, kind=_kind),
        f"MPPI on f_nom + a {_kind} residual ({RESIDUALS.doc(_kind)}); guarded, needs --model",
        options=LearnedOptions,
    )
    CONTROLLERS.add(
        observed_name(_kind),
        partial(learned_mppi, kind=_kind, observed=True),
        f"{learned_name(_kind)} plus a disturbance observer on what the residual misses; guarded, needs --model",
        options=LearnedOptions,
    )
    LEARNED[learned_name(_kind)] = LEARNED[observed_name(_kind)] = _kind


# Controllers in their own modules register themselves when imported here.
from controllers import physics_mppi  # noqa: E402, F401
