"""What a residual's networks see: the input sets (``inputs``), the rule that makes ``"auto"``
concrete, the ground columns a dataset feeds a grounded residual, and the rotations between the
world and the car's frame that the ``body`` and ``car`` inputs use."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from mjx_vehicle.conventions import YAW, X

INPUTS = ("auto", "pose", "body", "car")
TERRAINS = ("hold", "map")
BODY_FEATURES = ("speed", "steer")
GROUND_INPUTS = 2  # the grade and the bank under the car (controllers.ground)


def logged_columns(terrain: str) -> slice:
    """The columns of a dataset's logged ground ``[N, 4]`` (the measured grade and bank, then the
    map's) that ``residual.terrain`` reads."""
    return slice(0, 2) if terrain == "hold" else slice(2, 4)


def resolve_inputs(options: Any, draws_phases: bool, pose_invariant: bool, measures_ground: bool = False) -> Any:
    """``inputs = "auto"`` made concrete by the rule written down before any measurement
    (docs/learning.md, "What the networks see"): trained under one realisation of δ(t) on one path (the
    paper's protocol: ``draws_phases`` False) a state-only residual can only learn δ where the lap
    meets it, so it sees the pose alone (x, y, sin θ, cos θ: the place on the lap; speed and
    steering, which MPPI's samples vary, would only let it mistake them for the place); trained
    under realisations drawn per episode (the transfer protocol) it can only learn the car's own
    physics, and on a plant whose dynamics do not depend on where the car is or which way it
    points (``pose_invariant``: a uniform road) that physics is a function of (v, δ, u) in the
    car's frame; on a plant whose dynamics depend on the place through the ground it measures
    (``measures_ground``: a terrain, which the transfer protocol draws anew per condition, so that
    a place learned is a place never met again) it is that function and of the grade and bank under
    the car (``car``); otherwise it sees ``features`` in the world frame."""
    if options.inputs != "auto":
        return options
    if not draws_phases:
        return dataclasses.replace(options, inputs="pose", features=("xy", "heading"))
    if pose_invariant:
        return dataclasses.replace(options, inputs="body")
    return dataclasses.replace(options, inputs="car" if measures_ground else "pose")


def data_context(residual: torch.nn.Module, data) -> tuple:
    """What ``residual`` takes beyond (x, u) on a dataset's rows (``data``: a
    :class:`~controllers.transitions.Transitions`): its times, its logged ground, or nothing."""
    if residual.uses_time:
        return (torch.as_tensor(data.t, dtype=torch.float32),)
    if residual.grounded:
        return (torch.as_tensor(data.ground[:, logged_columns(residual.options.terrain)], dtype=torch.float32),)
    return ()


def world_to_body(x: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    """``vec [B, 5]`` with its x, y components rotated by −θ (world → the car's frame)."""
    c, s = torch.cos(x[:, YAW]), torch.sin(x[:, YAW])
    bx, by = c * vec[:, X] + s * vec[:, X + 1], -s * vec[:, X] + c * vec[:, X + 1]
    return torch.cat((bx[:, None], by[:, None], vec[:, X + 2 :]), -1)


def body_to_world(x: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    """``vec [B, 5]`` with its x, y components rotated by θ (the car's frame → world)."""
    c, s = torch.cos(x[:, YAW]), torch.sin(x[:, YAW])
    wx, wy = c * vec[:, X] - s * vec[:, X + 1], s * vec[:, X] + c * vec[:, X + 1]
    return torch.cat((wx[:, None], wy[:, None], vec[:, X + 2 :]), -1)
