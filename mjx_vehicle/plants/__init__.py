"""Plants and their registry (:data:`PLANTS`, defined in :mod:`mjx_vehicle.plants.base`).

Every module of this package is imported when the registry is first asked for a name, so a new
built-in plant is one module here with its ``@PLANTS.register(...)``; a plant from another package
registers through the entry-point group ``mjx_vehicle.plants`` (README, "Extending").
"""

from mjx_vehicle.plants.base import PLANTS, Plant, PlantConfig

__all__ = ["PLANTS", "Plant", "PlantConfig"]
