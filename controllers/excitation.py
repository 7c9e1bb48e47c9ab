"""D_rand: random excitation of a plant around a path, covering the envelope that MPPI explores.

The collector only resets and steps the plant it is given (numpy in, numpy out); which plant it
is does not matter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.transitions import RANDOM, Transitions
from mjx_vehicle.conventions import POSITION, SPEED, STEER, YAW, VehicleParams, X, Y
from mjx_vehicle.errors import UsageError
from mjx_vehicle.paths import Path


@dataclass(frozen=True)
class Excitation:
    """Section ``[training.excitation]``: how D_rand's episodes start and what controls they get.

    Each episode starts at a random point of the path with a random heading offset, speed and
    steering; controls are piecewise-constant, uniform over the full bounds (a in ±a_max, ω in
    ±ω_max — beyond Σ's std of 0.71 rad/s), held for a random number of control periods, and biased
    back when the speed or the steering leaves its band.

    Attributes:
        heading: start heading offset, uniform in ±heading (rad).
        speed: start speed, uniform in [speed[0], speed[1]] × the path's top speed.
        steer: start steering, uniform in ±steer (rad).
        hold: a control is held for a whole number of periods drawn from [hold[0], hold[1]].
        speed_max: the acceleration turns negative above speed_max × the top speed (and positive below 0).
        steer_max: the steering rate turns back toward 0 beyond ±steer_max (rad).
        max_distance: an episode ends when the car is farther than this from the path (m).
    """

    heading: float = 0.6
    speed: tuple[float, float] = (0.3, 1.3)
    steer: float = 0.3
    hold: tuple[int, int] = (2, 12)
    speed_max: float = 1.5
    steer_max: float = 0.8
    max_distance: float = 8.0

    def __post_init__(self):
        if not (0 <= self.speed[0] <= self.speed[1] and 1 <= self.hold[0] <= self.hold[1]):
            raise UsageError(
                "training.excitation.speed and .hold must be ordered ranges (speed ≥ 0, hold ≥ 1), "
                f"got {list(self.speed)}, {list(self.hold)}"
            )
        for key in ("heading", "steer", "speed_max", "steer_max", "max_distance"):
            if getattr(self, key) < 0:
                raise UsageError(f"training.excitation.{key} must be ≥ 0, got {getattr(self, key)}")


def collect_random(
    plant,
    path: Path,
    vehicle: VehicleParams,
    excitation: Excitation,
    episodes: int,
    duration: float,
    span: float,
    seed: int,
) -> Transitions:
    """D_rand: ``episodes`` random-excitation episodes of ``duration`` seconds each.

    Args:
        plant: anything with ``reset(seed, state)``, ``step(u)`` and ``time``.
        path: the task path; episodes start at a random time in [0, ``span``] along it.
        vehicle: control bounds and period.
        excitation: start-state and control distributions.
        episodes, duration: how many episodes, and the most simulated seconds of each.
        span: the part of the path (s) that starts are drawn from (the task's duration).
        seed: seeds every draw (episode e uses the generator ``[seed, 7, e]``).
    """
    ex, dt = excitation, vehicle.dt
    ref_speed = path.sample(np.linspace(0.0, span, 200))[:, SPEED].max()
    distance = path.projector(0.0, span + 1.0)
    parts = []
    for e in range(episodes):
        rng = np.random.default_rng([seed, 7, e])
        ref = path.sample([rng.uniform(0.0, span)])[0]
        x0 = np.array(
            [
                ref[X],
                ref[Y],
                ref[YAW] + rng.uniform(-ex.heading, ex.heading),
                rng.uniform(*ex.speed) * ref_speed,
                rng.uniform(-ex.steer, ex.steer),
            ]
        )
        state = plant.reset(int(seed * 1000 + e), x0)
        states, controls, times = [state], [], [0.0]
        u, hold = np.zeros(2), 0
        for _ in range(round(duration / dt)):
            if hold <= 0:
                u = rng.uniform(vehicle.u_min, vehicle.u_max)
                hold = int(rng.integers(ex.hold[0], ex.hold[1] + 1))
            hold -= 1
            a, w = u
            if state[SPEED] > ex.speed_max * ref_speed:
                a = -abs(a)
            elif state[SPEED] < 0.0:
                a = abs(a)
            if abs(state[STEER]) > ex.steer_max:
                w = -np.sign(state[STEER]) * abs(w)
            u_applied = np.array([a, w])
            state = plant.step(u_applied)
            if not np.isfinite(state).all():
                break
            states.append(state)
            controls.append(u_applied)
            times.append(plant.time)
            if distance(state[POSITION])[0] > ex.max_distance:
                break
        if controls:
            parts.append(Transitions.from_trajectory(np.array(states), np.array(controls), np.array(times), RANDOM, e))
    return Transitions.concat(parts)
