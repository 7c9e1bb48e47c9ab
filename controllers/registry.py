"""The controller registry. A factory takes a :class:`ControllerContext` and returns a controller
with ``reset()``, ``act(state, t, reference)`` and ``last_info``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from controllers.cost import CostWeights, TrackingCost
from controllers.guard import GuardConfig, GuardedMPPI
from controllers.models import OracleModel, PredictiveModel, learned_model
from controllers.mppi import MPPI, MPPIConfig
from controllers.observers import DisturbanceObserverMPPI, ObserverConfig
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.registry import Registry


@dataclass(frozen=True)
class ControllerContext:
    """What a controller factory may use.

    Attributes:
        vehicle: the controller's vehicle model parameters.
        mppi: MPPI hyper-parameters.
        cost: tracking-cost weights.
        disturbance: the true δ(t) — read only by the oracle.
        seed: seed for the controller's random generator.
        model: path of a trained residual checkpoint, or "" when none was given.
        guard: the learned-model guard's settings.
        observer: the disturbance observer's settings.
    """

    vehicle: VehicleParams
    mppi: MPPIConfig
    cost: CostWeights
    disturbance: Disturbance
    seed: int = 0
    model: str = ""
    guard: GuardConfig = field(default_factory=GuardConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)


ControllerFactory = Callable[[ControllerContext], object]
CONTROLLERS: Registry[ControllerFactory] = Registry("controller")


def _no_model(ctx: ControllerContext, name: str) -> None:
    if ctx.model:
        raise UsageError(f"controller {name} takes no --model / controller.model")


@CONTROLLERS.register("mppi", "MPPI on the nominal kinematic bicycle")
def nominal_mppi(ctx: ControllerContext) -> MPPI:
    _no_model(ctx, "mppi")
    return MPPI(PredictiveModel(ctx.vehicle), TrackingCost(ctx.cost), ctx.mppi, ctx.vehicle, seed=ctx.seed)


@CONTROLLERS.register(
    "oracle-mppi", "MPPI whose model adds the paper's δ(t): the plant itself on kinematic, the ceiling there"
)
def oracle_mppi(ctx: ControllerContext) -> MPPI:
    _no_model(ctx, "oracle-mppi")
    model = OracleModel(ctx.vehicle, ctx.disturbance)
    return MPPI(model, TrackingCost(ctx.cost), ctx.mppi, ctx.vehicle, seed=ctx.seed)


@CONTROLLERS.register("dob-mppi", "MPPI with a disturbance observer: filtered last-step residual held over the horizon")
def dob_mppi(ctx: ControllerContext) -> DisturbanceObserverMPPI:
    _no_model(ctx, "dob-mppi")
    return DisturbanceObserverMPPI(ctx.vehicle, TrackingCost(ctx.cost), ctx.mppi, ctx.seed, ctx.observer.alpha)


def learned_mppi(ctx: ControllerContext, kind: str, residual=None) -> GuardedMPPI:
    """MPPI over f_nom + a trained residual of ``kind`` (from ``ctx.model`` unless given), guarded."""
    from controllers.training import load_checkpoint

    name = f"{kind}-mppi"
    if residual is None:
        if not ctx.model:
            raise UsageError(f"controller {name} needs a trained residual: --model DIR/model.pt (from `train`)")
        residual, _ = load_checkpoint(ctx.model, ctx.vehicle, kind=kind)
    scale = residual.y_scale.double().numpy() * (ctx.vehicle.dt if kind != "mlp" else 1.0)
    return GuardedMPPI(
        learned_model(ctx.vehicle, residual),
        PredictiveModel(ctx.vehicle),
        TrackingCost(ctx.cost),
        ctx.mppi,
        ctx.vehicle,
        ctx.seed,
        scale,
        ctx.guard.window,
        ctx.guard.margin,
        ctx.guard.enabled,
    )


for _kind, _doc in (
    ("icode", "an ICODE residual (input-affine neural ODE, paper Eq. 10)"),
    ("node", "a black-box neural-ODE residual"),
    ("mlp", "a discrete-time MLP residual on the next state"),
    ("icode-time", "an ICODE residual that also sees the episode time (not the paper's method)"),
):
    CONTROLLERS.register(f"{_kind}-mppi", f"MPPI on f_nom + {_doc}; guarded, needs --model")(
        lambda ctx, _k=_kind: learned_mppi(ctx, _k)
    )
