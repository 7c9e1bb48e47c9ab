"""``mujoco-mppi``: MPPI whose rollouts run the plant's own physics — the MJPC / hydrax idea of
sampling MPC on the simulator itself, and the ceiling on a physics plant.

The controller never sees MuJoCo: the world hands it a simulator (``ControllerContext.simulator``,
from ``Plant.simulator``) whose ``rollout(controls [H, K, 2]) -> states [H, K, 5]`` starts K copies
from the plant's current full state (positions, velocities, servo set-points, tyre deflections,
time). MPPI's sampling, weighting and smoothing are unchanged; only the model is.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from controllers.models import PredictiveModel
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


@dataclass(frozen=True)
class PhysicsMPPIOptions:
    """``[controller]`` keys of ``mujoco-mppi``.

    Attributes:
        samples: K, the physics rollouts per control step (instead of ``mppi.num_samples``: each
            costs H × substeps physics steps).
        threads: threads that step them (0: all CPUs).
    """

    samples: int = 128
    threads: int = 0

    def __post_init__(self):
        if self.samples < 2 or self.threads < 0:
            raise UsageError(
                f"controller.samples must be ≥ 2 and controller.threads ≥ 0, got {self.samples}, {self.threads}"
            )
