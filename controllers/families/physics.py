"""MPPI whose rollouts run the plant's own physics (MJCF plants, MJPC-style): a right model at a
sampling budget, one more controller (a ceiling only where it is the best of its cell, as the map says)."""

from __future__ import annotations

from controllers.mppi import MPPI
from controllers.physics_mppi import PhysicsMPPIOptions, SimulatorModel
from controllers.registry import CONTROLLERS
from controllers.task import Settings, Task
from mjx_vehicle.errors import UsageError


@CONTROLLERS.register(
    "mujoco-mppi",
    "MPPI whose rollouts run the plant's own physics (MJCF plants): a right model at K = controller.samples",
    options=PhysicsMPPIOptions,
    requires=("simulator",),
)
def mujoco_mppi(task: Task, settings: Settings) -> MPPI:
    options = settings.options
    config = options.mppi(task.mppi)
    simulator = task.simulator(options.samples, options.threads, options.timestep)
    if simulator is None:
        raise UsageError(
            "controller mujoco-mppi rolls out the plant's own physics; this plant offers none (MJCF plants do)"
        )
    model = SimulatorModel(settings.vehicle, simulator)
    return MPPI(model, task.cost, config, settings.vehicle, seed=settings.seed)
