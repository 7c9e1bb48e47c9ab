"""MPPI on the nominal kinematic bicycle (the baseline every table compares with), and the oracle
that adds the paper's δ(t) to it (the ceiling on the kinematic plant)."""

from __future__ import annotations

from controllers.cost import TrackingCost
from controllers.models import OracleModel, PredictiveModel
from controllers.mppi import MPPI
from controllers.registry import CONTROLLERS, NOMINAL, ControllerContext
from mjx_vehicle.errors import UsageError


@CONTROLLERS.register(NOMINAL, "MPPI on the nominal kinematic bicycle")
def nominal_mppi(ctx: ControllerContext) -> MPPI:
    return MPPI(PredictiveModel(ctx.vehicle), TrackingCost(ctx.cost), ctx.mppi, ctx.vehicle, seed=ctx.seed)


@CONTROLLERS.register(
    "oracle-mppi",
    "MPPI whose model adds δ(t) and the plant's own errors: the plant itself on kinematic, the ceiling there",
    requires=("bicycle",),
)
def oracle_mppi(ctx: ControllerContext) -> MPPI:
    if not ctx.bicycle_plant:
        raise UsageError(
            "controller oracle-mppi rolls out the kinematic bicycle plus δ(t), which is not this plant's model; "
            "on an MJCF plant use mujoco-mppi (rollouts through the plant's own physics)"
        )
    model = OracleModel(ctx.vehicle, ctx.disturbance, *ctx.bicycle_errors)
    return MPPI(model, TrackingCost(ctx.cost), ctx.mppi, ctx.vehicle, seed=ctx.seed)
