"""Plants and their registry.

A plant is a :class:`Plant` subclass built as ``cls(params, disturbance, options)`` and registered
with its options dataclass (``PLANTS.register(name, doc, options=...)`` in its own module). Its
options are the keys of ``[plant]`` beside ``name``; an unknown key is an error naming the plant.
"""

from __future__ import annotations

from dataclasses import dataclass

from mjx_vehicle.plants.base import Plant
from mjx_vehicle.registry import Choice, Registry

PLANTS: Registry[type[Plant]] = Registry("plant")


@dataclass(frozen=True)
class PlantConfig(Choice):
    """Config section ``[plant]``: a registered plant (``name``) and its options (flat beside it)."""

    registry = PLANTS
    name: str = "kinematic"


# Registration happens when a plant's module is imported; these are the built-in ones.
from mjx_vehicle.plants import kinematic, mujoco_car  # noqa: E402, F401

__all__ = ["PLANTS", "Plant", "PlantConfig"]
