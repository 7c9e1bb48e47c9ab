"""MPPI with a disturbance observer: the filtered last-step residual of the nominal model, held
over the horizon or extrapolated along it (``[observer]``). Every learned controller is also
compared with it."""

from __future__ import annotations

import dataclasses

from controllers.observers import DisturbanceObserverMPPI
from controllers.registry import CONTROLLERS
from controllers.task import Settings, Task


@CONTROLLERS.register("dob-mppi", "MPPI with a disturbance observer: filtered last-step residual held over the horizon")
def dob_mppi(task: Task, settings: Settings) -> DisturbanceObserverMPPI:
    return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, settings.observer)


@CONTROLLERS.register(
    "dob-ab-mppi",
    "dob-mppi with the extrapolating α-β filter (observer.extrapolate forced on): its drift rolled over the horizon",
)
def dob_ab_mppi(task: Task, settings: Settings) -> DisturbanceObserverMPPI:
    """``dob-mppi`` whose observer also estimates the drift's rate and extrapolates it (α, β and
    the channels from ``[observer]``), so that one study can hold both observers beside each other."""
    observer = dataclasses.replace(settings.observer, extrapolate=True)
    return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, observer)
