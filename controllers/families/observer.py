"""MPPI with a disturbance observer: the filtered last-step residual of the nominal model, held
over the horizon or extrapolated along it (``[observer]``). Every learned controller is also
compared with it."""

from __future__ import annotations

import dataclasses

from controllers.observers import DisturbanceObserverMPPI
from controllers.registry import CONTROLLERS
from controllers.steering import SteeringObserverMPPI
from controllers.task import Settings, Task


@CONTROLLERS.register("dob-mppi", "MPPI with a disturbance observer: filtered last-step residual held over the horizon")
def dob_mppi(task: Task, settings: Settings) -> DisturbanceObserverMPPI:
    return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, settings.path_observer)


@CONTROLLERS.register(
    "dob-ab-mppi",
    "dob-mppi with the extrapolating α-β filter (observer.extrapolate forced on): its drift rolled over the horizon",
)
def dob_ab_mppi(task: Task, settings: Settings) -> DisturbanceObserverMPPI:
    """``dob-mppi`` whose observer also estimates the drift's rate and extrapolates it (α, β and
    the channels from ``[observer]``), so that one study can hold both observers beside each other."""
    observer = dataclasses.replace(settings.path_observer, extrapolate=True)
    return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, observer)


@CONTROLLERS.register(
    "hdob-mppi",
    "dob-mppi with the harmonic observer (observer.harmonic forced on): δ(t)'s sinusoids at the given "
    "observer.harmonics fitted online and predicted along the horizon",
)
def hdob_mppi(task: Task, settings: Settings) -> DisturbanceObserverMPPI:
    """``dob-mppi`` whose observer fits, per channel, a constant plus a sine and a cosine at each of
    ``observer.harmonics`` (the task's δ(t) frequencies, given) by RLS with forgetting, and
    predicts the drift at each step of the horizon (:class:`~controllers.observers.HarmonicFit`)."""
    observer = dataclasses.replace(settings.path_observer, harmonic=True)
    return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, observer)


@CONTROLLERS.register(
    "kdob-mppi",
    "hdob-mppi with a gain per channel on the bicycle's own change over the step, fitted with the sinusoids: a "
    "mismatch that scales with the state and the control, fitted online and predicted at each sample",
)
def kdob_mppi(task: Task, settings: Settings) -> DisturbanceObserverMPPI:
    """``hdob-mppi`` whose fit also holds, per channel, a gain κ on the bicycle's own rate of change
    over each step (its yaw rate for the yaw; :class:`~controllers.observers.CoupledFit`): a
    steering gain's mismatch, which a drift held or fitted in time only can follow only as fast as
    the steering changes, is then predicted at each sampled control. The same λ, ridge and
    harmonics as ``hdob-mppi``: the two differ by the coupling alone."""
    observer = dataclasses.replace(settings.path_observer, harmonic=True)
    return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, observer, coupled=True)


@CONTROLLERS.register(
    "sdob-mppi",
    "hdob-mppi with the bicycle's steering gain k estimated in the control channel (θ̇ = v tan(kδ)/L): a "
    "steering mismatch predicted by tan's own curve at every sampled steering angle",
)
def sdob_mppi(task: Task, settings: Settings) -> SteeringObserverMPPI:
    """The harmonic observer plus the steering gain k of a bicycle whose wheels turn by k·δ, fitted
    online by a recursive prediction-error method beside δ(t)'s sinusoids
    (:class:`~controllers.steering.SteeringGainFit`); MPPI rolls out that bicycle. The same λ,
    ridge and harmonics as ``hdob-mppi``."""
    return SteeringObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, settings.path_observer)
