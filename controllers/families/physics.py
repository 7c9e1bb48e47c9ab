"""MPPI whose rollouts run the plant's own physics (MJCF plants, MJPC-style): the ceiling there,
what a right model is worth."""

from __future__ import annotations

from controllers.cost import TrackingCost
from controllers.mppi import MPPI
from controllers.physics_mppi import PhysicsMPPIOptions, SimulatorModel
from controllers.registry import CONTROLLERS, ControllerContext
from mjx_vehicle.errors import UsageError


@CONTROLLERS.register(
    "mujoco-mppi",
    "MPPI whose rollouts run the plant's own physics (MJCF plants): the ceiling there; K = controller.samples",
    options=PhysicsMPPIOptions,
    requires=("simulator",),
)
def mujoco_mppi(ctx: ControllerContext) -> MPPI:
    options = ctx.options
    config = options.mppi(ctx.mppi)
    simulator = ctx.simulator(options.samples, options.threads, options.timestep)
    if simulator is None:
        raise UsageError(
            "controller mujoco-mppi rolls out the plant's own physics; this plant offers none (MJCF plants do)"
        )
    return MPPI(SimulatorModel(ctx.vehicle, simulator), TrackingCost(ctx.cost), config, ctx.vehicle, seed=ctx.seed)
