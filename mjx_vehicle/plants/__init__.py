"""Plants and their registry. A factory takes ``(params, disturbance, plant_config)``."""

from __future__ import annotations

from collections.abc import Callable

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants.base import Plant, PlantConfig
from mjx_vehicle.plants.kinematic import KinematicPlant
from mjx_vehicle.registry import Registry

PlantFactory = Callable[[VehicleParams, Disturbance, PlantConfig], Plant]
PLANTS: Registry[PlantFactory] = Registry("plant")


@PLANTS.register("kinematic", "kinematic bicycle + δ(t) added to ẋ, RK4 at dt (the paper's setting)")
def _kinematic(params: VehicleParams, disturbance: Disturbance, config: PlantConfig) -> Plant:
    if config.xml:
        raise UsageError("plant kinematic takes no plant.xml / --plant-xml")
    return KinematicPlant(params, disturbance)


__all__ = ["PLANTS", "KinematicPlant", "Plant", "PlantConfig"]
