"""The controller registry. A factory takes a :class:`ControllerContext` and returns a controller
with ``reset()``, ``act(state, t, reference)`` and ``last_info``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from controllers.cost import CostWeights, TrackingCost
from controllers.models import OracleModel, PredictiveModel
from controllers.mppi import MPPI, MPPIConfig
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
    """

    vehicle: VehicleParams
    mppi: MPPIConfig
    cost: CostWeights
    disturbance: Disturbance
    seed: int = 0
    model: str = ""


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
