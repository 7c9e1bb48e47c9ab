"""MPPI on the nominal kinematic bicycle (the baseline every table compares with), and the oracle
that adds the paper's δ(t) to it (the ceiling on the kinematic plant)."""

from __future__ import annotations

from controllers.models import OracleModel, PredictiveModel
from controllers.mppi import MPPI
from controllers.registry import CONTROLLERS, NOMINAL
from controllers.task import Settings, Task
from mjx_vehicle.errors import UsageError


@CONTROLLERS.register(NOMINAL, "MPPI on the nominal kinematic bicycle")
def nominal_mppi(task: Task, settings: Settings) -> MPPI:
    return MPPI(PredictiveModel(settings.vehicle), task.cost, task.mppi, settings.vehicle, seed=settings.seed)


@CONTROLLERS.register(
    "oracle-mppi",
    "MPPI whose model adds δ(t) and the plant's own errors: the plant itself on kinematic, the ceiling there",
    requires=("bicycle",),
)
def oracle_mppi(task: Task, settings: Settings) -> MPPI:
    facts = task.plant
    if not facts.bicycle:
        raise UsageError(
            "controller oracle-mppi rolls out the kinematic bicycle plus δ(t), which is not this plant's model; "
            "on an MJCF plant use mujoco-mppi (rollouts through the plant's own physics)"
        )
    if facts.disturbance is None:
        raise UsageError("controller oracle-mppi reads the plant's δ(t), which this plant's facts() do not give")
    model = OracleModel(settings.vehicle, facts.disturbance, facts.steer_gain, facts.drag)
    return MPPI(model, task.cost, task.mppi, settings.vehicle, seed=settings.seed)
