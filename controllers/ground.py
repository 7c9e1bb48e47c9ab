"""The ground under the car that a ``car``-input residual sees (``residual.inputs = "car"``).

Its two inputs are the grade and the bank under the car: the sines of the pitch (nose up > 0) and
the roll (left side up > 0) of the car's body, which an IMU at rest reads as the components of
gravity along the car's x and y (``Plant.measure()``, keys ``grade`` and ``bank``; a plant that
measures neither is flat). A :class:`~controllers.models.PredictiveModel` asks its ``ground``
source for them at the states it predicts, ``ground(x [B, 5]) -> [B, 2]``:

- :class:`HeldGround` (``residual.terrain = "hold"``): the plant's measurement at the time of the
  call, the same at every predicted state: what the car's own sensors give, and what the
  observers know too;
- :class:`MapGround` (``"map"``): the slope of the plant's known map (``PlantFacts.ground_map``) at
  each predicted pose: the grade and bank the car would have there if its body lay on the ground;
- :class:`LoggedGround`: a dataset's logged ground row by row, for training and validation on
  logged transitions. A plant logs four numbers per state (``record()["ground"]``): the grade and
  bank it measures, and those its map gives at the state's pose (:data:`LOGGED`,
  :meth:`~mjx_vehicle.plants.base.Plant.logged_ground`). ``hold`` reads
  the measured ones of the window's first row at every step, as the controller holds them;
  ``map`` the map's of each step's own row (the trainer's windows step rows ``s + j``: the ground
  along the lap driven, which the prediction leaves by little over the loss's few steps). Each is
  trained on what it is rolled out with: the body's measured roll also holds the suspension's
  roll in a turn, which no map has (how far the two are apart along a study's laps:
  ``scripts/ground_agreement.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import torch

from controllers.residuals.inputs import logged_columns
from mjx_vehicle.errors import UsageError
from mjx_vehicle.facts import measured_ground

LOGGED = 4  # logged per state: the measured grade and bank, then the map's at the state's pose


class HeldGround:
    """The grade and bank the plant measures now (``sensors() -> dict``), at every state asked."""

    def __init__(self, sensors: Callable[[], dict]):
        self.sensors = sensors

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        value = torch.as_tensor(measured_ground(self.sensors()), dtype=x.dtype, device=x.device)
        return value.expand(x.shape[0], -1)


class MapGround:
    """The grade and bank of the known map at each state's pose: ``ground_map(x, y, θ) -> [B, 2]``
    (numpy in, numpy out)."""

    def __init__(self, ground_map: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]):
        self.ground_map = ground_map

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        pose = x[:, :3].detach().double().cpu().numpy()
        value = self.ground_map(pose[:, 0], pose[:, 1], pose[:, 2])
        return torch.as_tensor(np.asarray(value), dtype=x.dtype, device=x.device)


class LoggedGround:
    """A dataset's logged ground ``values [N, 4]`` (:data:`LOGGED`), the columns ``terrain`` reads
    at the rows :meth:`at` points to."""

    def __init__(self, values: torch.Tensor, terrain: str):
        self.values = values[:, logged_columns(terrain)]
        self.hold = terrain == "hold"
        self.rows: torch.Tensor | None = None

    def at(self, starts: torch.Tensor, step: int = 0) -> None:
        """The rows being stepped: window ``starts`` at their ``step``-th step."""
        self.rows = starts if self.hold else starts + step

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.rows is None or len(self.rows) != x.shape[0]:
            raise RuntimeError("LoggedGround read at rows that do not match the batch: call at() first")
        return self.values[self.rows].to(x.dtype)


def control_ground(residual, facts) -> HeldGround | MapGround | None:
    """The ground source a controller gives its learned model, from the plant's ``facts``
    (:class:`~mjx_vehicle.facts.PlantFacts`: ``sensors``, ``ground_map``); None for a residual
    without ``car`` inputs."""
    if not getattr(residual, "grounded", False):
        return None
    if residual.options.terrain == "map":
        if facts.ground_map is None:
            raise UsageError(
                "residual.terrain = 'map' reads the plant's known map, which this plant's facts() do not give"
            )
        return MapGround(facts.ground_map)
    if facts.sensors is None:
        return HeldGround(dict)  # a plant that measures nothing is flat
    return HeldGround(facts.sensors)


def read_logged(models, values: torch.Tensor) -> None:
    """Each of ``models`` with ``car`` inputs reads a dataset's logged ground ``values [N, 4]`` from
    now on (the trainer's members, on their training rows)."""
    for model in models:
        if getattr(model, "_grounded", False):
            model.ground = LoggedGround(values, model.residual.options.terrain)


@contextmanager
def logged(model, values) -> Iterator[None]:
    """Within the block, ``model`` (a :class:`~controllers.models.PredictiveModel`) reads a
    dataset's logged ground ``values [N, 4]`` (:class:`LoggedGround`; its :meth:`~controllers.models.
    PredictiveModel.locate` picks the rows); nothing changes for a model without ``car`` inputs."""
    if not getattr(model, "_grounded", False):
        yield
        return
    before = model.ground
    read_logged([model], torch.as_tensor(np.asarray(values), dtype=torch.float32))
    try:
        yield
    finally:
        model.ground = before
