"""Data collection that drives a plant: D_rand (random excitation around the task path, covering
the envelope MPPI explores) and the D_task rounds of data aggregation (the current learned model
controls the task). The trainer (:mod:`controllers.trainer`) only sees the transitions.
"""

from __future__ import annotations

import numpy as np

from controllers.families.learned import learned_name
from controllers.registry import CONTROLLERS
from controllers.residuals import Residual
from controllers.trainer import Excitation
from controllers.transitions import RANDOM, TASK, Transitions
from experiments.config import Config
from experiments.runner import World, controller_context
from mjx_vehicle.conventions import POSITION, SPEED, STEER, YAW, VehicleParams, X, Y
from mjx_vehicle.episode import EpisodeLog, run_episode
from mjx_vehicle.paths import Path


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


def collect_task(cfg: Config, world: World, residual: Residual, round_: int) -> tuple[EpisodeLog, Transitions]:
    """One D_task round: the learned-model controller of ``residual`` (its current weights) drives
    the task on ``world`` for ``cfg.duration`` seconds at seed ``cfg.seed + round_``.

    Returns ``(log, transitions)``: the episode log and its transitions (source TASK, episode id
    ``10_000 + round_``).
    """
    name = learned_name(cfg.residual.kind)
    controller = CONTROLLERS.get(name)(controller_context(cfg, world, seed=cfg.seed + round_, residual=residual))
    meta = {"plant": cfg.plant.name, "controller": name}
    log = run_episode(world.plant, controller, world.path, cfg.duration, cfg.seed + round_, cfg.episode, meta)
    return log, Transitions.from_trajectory(log.state, log.control, log.t, TASK, 10_000 + round_)
