"""``mujoco-mppi``: MPPI whose rollouts run the plant's own physics — the MJPC / hydrax idea of
sampling MPC on the simulator itself: a right model at a sampling budget, not a ceiling by name
(the report calls it one only where it is the best of its cell).

The controller never sees MuJoCo: the world hands it a simulator (``Task.simulator``,
from ``Plant.simulator``) whose ``rollout(controls [H, K, 2]) -> states [H, K, 5]`` starts K copies
from the plant's current full state (positions, velocities, servo set-points, tyre deflections,
time). MPPI's sampling, weighting and smoothing are unchanged; only the model is.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterator
from typing import Protocol

import numpy as np
import torch

from controllers.models import PredictiveModel
from controllers.mppi import MPPIConfig
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError


class Simulator(Protocol):
    """Copies of a plant: ``nsim`` of them, each rollout started from the plant's state now."""

    nsim: int

    def rollout(self, controls: np.ndarray) -> np.ndarray:
        """States ``[H, n, 5]`` after each control of ``controls [H, n, 2]`` (n = nsim or 1)."""
        ...


class SimulatorModel(PredictiveModel):
    """A predictive model that is the plant: :meth:`rollout` and :meth:`step` ignore the state they
    are given (it is the plant's own state, which the simulator copies in full)."""

    def __init__(self, vehicle: VehicleParams, simulator: Simulator):
        super().__init__(vehicle)
        self.simulator = simulator

    def _run(self, controls: torch.Tensor) -> torch.Tensor:
        states = self.simulator.rollout(controls.detach().cpu().double().numpy())
        return torch.as_tensor(states, dtype=controls.dtype, device=controls.device)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        yield from self._run(v)

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return self._run(u[None])[0]


PLANNER_DEFAULTS = {
    "knots": 0,
    "interpolation": "cubic",
    "keep_plan": False,
    "update": "mppi",
    "iterations": 2,
    "anneal": 0.5,
}
"""The ``[mppi]`` keys that :class:`PhysicsMPPIOptions` replaces for this controller, with its
defaults (two annealed iterations: a physics rollout is dear, so each sample should count); their
types and checks are :class:`~controllers.mppi.MPPIConfig`'s own."""
PLANNER_KEYS = tuple(PLANNER_DEFAULTS)


class _PhysicsMPPIChecks:
    """The checks and the :meth:`mppi` of :class:`PhysicsMPPIOptions` (whose fields are built below)."""

    def __post_init__(self):
        if self.samples < 2 or self.threads < 0:
            raise UsageError(
                f"controller.samples must be ≥ 2 and controller.threads ≥ 0, got {self.samples}, {self.threads}"
            )
        if self.horizon < 0:
            raise UsageError(f"controller.horizon must be 0 (mppi.horizon) or ≥ 1, got {self.horizon}")
        if not 0 <= self.timestep < 1:
            raise UsageError(f"controller.timestep must be 0 (the plant's) or a physics step in s, got {self.timestep}")

    def mppi(self, base: MPPIConfig) -> MPPIConfig:
        """``base`` with K and this planner's keys in place of its own."""
        try:
            return dataclasses.replace(
                base,
                num_samples=self.samples,
                horizon=self.horizon or base.horizon,
                **{key: getattr(self, key) for key in PLANNER_KEYS},
            )
        except UsageError as e:  # the same checks, named as this controller's keys
            raise UsageError(
                str(e).replace("mppi.num_samples", "controller.samples").replace("mppi.", "controller.")
            ) from None


def _planner_fields() -> list[tuple[str, type, dataclasses.Field]]:
    """The plan keys as :class:`~controllers.mppi.MPPIConfig` declares them (name and type), with
    this controller's defaults."""
    hints = typing.get_type_hints(MPPIConfig)
    return [(key, hints[key], dataclasses.field(default=default)) for key, default in PLANNER_DEFAULTS.items()]


PhysicsMPPIOptions = dataclasses.make_dataclass(
    "PhysicsMPPIOptions",
    [
        ("samples", int, dataclasses.field(default=256)),
        ("threads", int, dataclasses.field(default=0)),
        *_planner_fields(),
        ("timestep", float, dataclasses.field(default=0.025)),
        ("horizon", int, dataclasses.field(default=0)),
    ],
    bases=(_PhysicsMPPIChecks,),
    frozen=True,
    namespace={
        "__module__": __name__,
        "__doc__": """``[controller]`` keys of ``mujoco-mppi``: MJPC's planner on the plant's own physics.

    Attributes:
        samples: K, the physics rollouts per optimisation (instead of ``mppi.num_samples``: each
            costs H × substeps physics steps).
        threads: threads that step them (0: all CPUs).
        knots, interpolation, keep_plan, update, iterations, anneal: the plan's parameterisation
            and update, as the ``[mppi]`` keys of these names (:class:`controllers.mppi.MPPIConfig`,
            which declares them), which they replace for this controller (defaults
            :data:`PLANNER_DEFAULTS`).
        timestep: the planning copies' physics step (s; 0: the plant's own). It must divide the
            control period; a coarser one is cheaper per rollout and less exact.
        horizon: the planner's H in control periods (0: ``mppi.horizon``).
    """,
    },
)
