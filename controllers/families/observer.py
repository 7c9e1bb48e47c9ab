"""MPPI with a disturbance observer: the filtered last-step residual of the nominal model, held
over the horizon or extrapolated along it (``[observer]``). Every learned controller is also
compared with it."""

from __future__ import annotations

from controllers.cost import TrackingCost
from controllers.observers import DisturbanceObserverMPPI
from controllers.registry import CONTROLLERS, ControllerContext


@CONTROLLERS.register("dob-mppi", "MPPI with a disturbance observer: filtered last-step residual held over the horizon")
def dob_mppi(ctx: ControllerContext) -> DisturbanceObserverMPPI:
    return DisturbanceObserverMPPI(ctx.vehicle, TrackingCost(ctx.cost), ctx.mppi, ctx.seed, ctx.observer)
