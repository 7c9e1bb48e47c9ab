"""The controller registry: the registry itself (:data:`CONTROLLERS`) and the ``[controller]``
config section. It only registers.

A factory takes a :class:`~controllers.task.Task` and the controller's
:class:`~controllers.task.Settings` and returns a :class:`~mjx_vehicle.episode.Controller`;
controllers with options register their options dataclass, whose keys sit in ``[controller]``
beside ``name``. The built-in controllers are the families in :mod:`controllers.families` (one
module each: nominal, observer, learned, physics; found by scan); other packages add theirs
through the entry-point group ``mjx_vehicle.controllers``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from controllers.task import Settings, Task
from mjx_vehicle.episode import Controller
from mjx_vehicle.registry import Choice, Registry

ControllerFactory = Callable[[Task, Settings], Controller]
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
