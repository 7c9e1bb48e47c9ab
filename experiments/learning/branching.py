"""Branches of the plant off a held-out lap, driven by controls that do not depend on the lap's
realisation: what the leak-free validation measure (:func:`controllers.validation.branch_errors`)
judges a model on.

A held-out lap's logged controls react to its δ(t) (the closed loop steers against it), so a model
rolled out with them can "explain" the realisation through the controls. The branches instead
start from the lap's states (the plant itself: :meth:`Plant.simulator`, else a deep copy) and run
open loop for H periods under the reference's own controls — the bicycle's feed-forward along the
path, which no realisation of δ(t) moved — plus fresh Σ-noise per step, as MPPI's samples are.
(Another lap's controls, as :mod:`experiments.analysis.decomposition` uses, would not do under the
paper's protocol: there every lap runs under the same δ(t).)
"""

from __future__ import annotations

import copy

import numpy as np

from controllers.transitions import Branches
from mjx_vehicle.conventions import VehicleParams

COPIES = 4  # noise draws per branch start: a batch of copies costs little more than one (the car's simulator)


def reference_controls(path, vehicle: VehicleParams, t0: float, horizon: int) -> np.ndarray:
    """``[H, 2]`` the controls (a, ω) that move the kinematic bicycle along ``path``'s reference
    from time ``t0``: the speed's and the steering angle atan(L κ)'s differences over each period."""
    t = t0 + vehicle.dt * np.arange(horizon + 1)
    speed = path.sample(t)[:, 3]
    steer = np.arctan(vehicle.wheelbase * path.curvature(t))
    u = np.column_stack((np.diff(speed), np.diff(steer))) / vehicle.dt
    return np.clip(u, vehicle.u_min, vehicle.u_max)


class Brancher:
    """Wraps a lap's controller: at every ``stride``-th step with ``horizon`` steps of the lap left,
    branches the plant :data:`COPIES` times and drives the branches open loop by the reference's
    controls (of the path it is given) plus Σ-noise (``noise_cov``, drawn from ``seed``);
    :meth:`branches` gives them. ``other``: another realisation of δ(t) to branch under as well
    (a plant without a simulator: its copy's ``disturbance`` replaced), from the same states —
    which the closed loop moved in reply to the lap's own δ(t), so a state-dependent model can read
    that δ(t) off them; under another realisation it cannot."""

    def __init__(
        self, controller, plant, vehicle, horizon: int, stride: int, steps: int, noise_cov, seed: int, other=None
    ):
        self.controller, self.plant, self.vehicle, self.other = controller, plant, vehicle, other
        self.horizon, self.stride, self.steps = horizon, stride, steps
        self.std = np.sqrt(np.asarray(noise_cov, dtype=float))
        self.seed = seed
        self.reset()

    @property
    def last_info(self):
        return self.controller.last_info

    def reset(self) -> None:
        self.controller.reset()
        self.rng, self.step_index = np.random.default_rng([self.seed, 19]), 0
        self.rows: list[int] = []
        self.u: list[np.ndarray] = []
        self.truth: list[np.ndarray] = []
        self.truth_other: list[np.ndarray] = []

    def act(self, state, t, reference):
        i, self.step_index = self.step_index, self.step_index + 1
        if i % self.stride == 0 and i + self.horizon <= self.steps:
            ref = reference_controls(reference, self.vehicle, float(t), self.horizon)
            noise = self.rng.normal(0.0, self.std, size=(self.horizon, COPIES, 2))
            controls = np.clip(ref[:, None] + noise, self.vehicle.u_min, self.vehicle.u_max)
            self.rows += [i] * COPIES
            self.u += list(controls.transpose(1, 0, 2))
            self.truth += list(self._drive(controls).transpose(1, 0, 2))
            if self.other is not None:
                self.truth_other += list(self._drive(controls, self.other).transpose(1, 0, 2))
        return self.controller.act(state, t, reference)

    def _drive(self, controls: np.ndarray, disturbance=None) -> np.ndarray:
        """``[H, K, 5]`` the plant's states under ``controls [H, K, 2]`` from where it is now (under
        ``disturbance`` instead of its own, when given)."""
        if disturbance is None and self.plant.offers("simulator"):
            return self.plant.simulator(controls.shape[1], 1).rollout(controls)
        out = []
        for k in range(controls.shape[1]):
            branch = copy.deepcopy(self.plant)
            if disturbance is not None:
                branch.disturbance = disturbance
            out.append([branch.step(u) for u in controls[:, k]])
        return np.array(out).transpose(1, 0, 2)

    def branches(self, rows: int) -> tuple[Branches, Branches | None]:
        """The branches whose start is one of the lap's first ``rows`` logged transitions: under
        the lap's own realisation, and under ``other`` (None without)."""
        keep = np.array(self.rows, dtype=int) < rows
        h = self.horizon
        row, u = np.array(self.rows, dtype=int)[keep], np.array(self.u).reshape(-1, h, 2)[keep]
        own = Branches(row, u, np.array(self.truth).reshape(-1, h, 5)[keep])
        other = None if self.other is None else Branches(row, u, np.array(self.truth_other).reshape(-1, h, 5)[keep])
        return own, other
