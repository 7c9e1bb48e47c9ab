"""What a controller factory is given: the :class:`Task` it is asked to solve (as hydrax's ``Task``:
the cost, the horizon and sampling settings, what it may know of the plant, and copies of the plant
to roll out) and its own :class:`Settings` (its model of the vehicle, its seed and tuning).

A factory reads ``factory(task, settings) -> Controller``. The path is not part of the task: the
closed loop hands the reference to every ``act(state, t, reference)``, so one controller can be
reset and driven along another path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from controllers.cost import CostWeights, TrackingCost
from controllers.guard import GuardConfig
from controllers.mppi import MPPIConfig
from controllers.observers import ObserverConfig
from controllers.physics_mppi import Simulator
from controllers.residuals import Residual
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.facts import PlantFacts

SimulatorFactory = Callable[[int, int, float], Simulator | None]
"""``simulator(nsim, nthread, timestep)``: ``nsim`` copies of the plant that roll out from its
current state (``Plant.simulator``), or None where the plant cannot be copied."""


def no_simulator(nsim: int, nthread: int = 0, timestep: float = 0.0) -> None:
    """The simulator factory of a plant that offers none."""
    return None


@dataclass(frozen=True)
class Task:
    """What a controller is asked to do, and what it may know of the plant that does it.

    Attributes:
        cost: the tracking cost q, φ (paper Eq. 6) over the reference.
        mppi: the horizon H and the sampling settings (``[mppi]``).
        plant: the plant's known facts (``Plant.facts()``): whether it is the bicycle plus δ(t),
            its steering gain and drag, and the δ(t) realisation — read only by the oracle.
        simulator: copies of the plant to roll out from its current state (physics plants), or
            :func:`no_simulator`.
    """

    cost: TrackingCost = field(default_factory=lambda: TrackingCost(CostWeights()))
    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    plant: PlantFacts = field(default_factory=PlantFacts)
    simulator: SimulatorFactory = no_simulator

    @property
    def horizon(self) -> int:
        """H, in control periods."""
        return self.mppi.horizon


@dataclass(frozen=True)
class Settings:
    """A controller's own settings, beside its :class:`Task`.

    Attributes:
        vehicle: the controller's vehicle model (bounds, wheelbase, control period).
        seed: seeds the controller's random generator.
        options: the controller's own ``[controller]`` options (its registered dataclass), or None.
        guard: the learned-model guard's settings.
        observer: the disturbance observer's settings.
        residual: a trained residual to use as it is (``train`` passes the one it is fitting),
            instead of loading ``options.model``.
        path: the path's name, on which :attr:`path_observer` reads the observer's gains.
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    seed: int = 0
    options: object = None
    guard: GuardConfig = field(default_factory=GuardConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    residual: Residual | None = None
    path: str = ""

    @property
    def path_observer(self) -> ObserverConfig:
        """The observer's settings on :attr:`path` (its α and β where a tuning chose them per path:
        :meth:`ObserverConfig.on`): what every filter is built from."""
        return self.observer.on(self.path)
