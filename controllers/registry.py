"""The controller registry: what a controller factory is given (:class:`ControllerContext`), the
registry itself (:data:`CONTROLLERS`) and the ``[controller]`` config section. It only registers.

A factory takes a :class:`ControllerContext` and returns a :class:`~mjx_vehicle.episode.Controller`;
controllers with options register their options dataclass, whose keys sit in ``[controller]``
beside ``name``. The built-in controllers are the families in :mod:`controllers.families` (one
module each: nominal, observer, learned, physics; found by scan); other packages add theirs
through the entry-point group ``mjx_vehicle.controllers``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from controllers.cost import CostWeights
from controllers.guard import GuardConfig
from controllers.mppi import MPPIConfig
from controllers.observers import ObserverConfig
from controllers.residuals import Residual
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import Controller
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
        simulator: ``simulator(nsim, nthread, timestep)`` — copies of the plant to roll out from its
            current state (physics plants), or a function that returns None.
        bicycle_plant: whether the plant is the kinematic bicycle plus δ(t), which oracle-mppi needs.
        bicycle_errors: that plant's own errors, (steering gain, drag) — what oracle-mppi knows
            besides δ(t); (1, 0) for the paper's plant.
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
    simulator: Callable[..., object] = lambda nsim, nthread, timestep=0.0: None
    bicycle_plant: bool = True
    bicycle_errors: tuple[float, float] = (1.0, 0.0)


ControllerFactory = Callable[[ControllerContext], Controller]
CONTROLLERS: Registry[ControllerFactory] = Registry(
    "controller", group="mjx_vehicle.controllers", scan="controllers.families"
)
NOMINAL = "mppi"
"""The baseline every other controller is compared with (ratios in the tables)."""


@dataclass(frozen=True)
class ControllerConfig(Choice):
    """Section ``[controller]``: a registered controller (``name``) and its options beside it."""

    registry = CONTROLLERS
    name: str = NOMINAL
