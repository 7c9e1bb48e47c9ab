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
    if config.xml or config.is_mjcf_variant:
        raise UsageError(
            "plant kinematic has no MJCF model: plant.xml / --plant-xml and the variant keys "
            "(mass_scale, friction, wheelbase, steer_kp) apply to mujoco-car"
        )
    return KinematicPlant(params, disturbance, drag=config.drag, steer_gain=config.steer_gain)


@PLANTS.register("mujoco-car", "MuJoCo multibody car (models/xml/car.xml or --plant-xml), δ(t) as a chassis wrench")
def _mujoco_car(params: VehicleParams, disturbance: Disturbance, config: PlantConfig) -> Plant:
    from mjx_vehicle.plants.mujoco_car import MujocoCarPlant  # imports mujoco only when asked for

    if config.is_kinematic_variant:
        raise UsageError("plant.drag and plant.steer_gain apply to the kinematic plant only")
    return MujocoCarPlant(params, disturbance, config)


__all__ = ["PLANTS", "KinematicPlant", "Plant", "PlantConfig"]
