"""The plant rows of ``mjx-vehicle bench``: how many times faster than real time one MuJoCo car
steps in each of its scenarios (its physics, the tyres, the drivetrain and the terrain; no
controller), under a fixed gentle control from the path's first state."""

from __future__ import annotations

import time

import numpy as np

from experiments.configuration.config import load_config
from experiments.runner import build_world
from mjx_vehicle.plants import PLANTS

PLANT = "mujoco-car"


def plant_rows(seconds: float = 5.0, repeats: int = 5) -> list[dict]:
    """Per scenario of the MuJoCo car: the median and the best real-time factor over ``repeats``
    runs of ``seconds`` simulated seconds (the best is the one least slowed by other load). The
    repeats are interleaved (every scenario once, then again), so that a spell of load on a shared
    machine slows one round of every scenario rather than all the runs of one."""
    worlds = {}
    for scenario in PLANTS.entry(PLANT).scenarios:
        cfg = load_config("quick", plant=PLANT, flags={"scenario": scenario, "path": {"name": "sine"}})
        world = build_world(cfg)
        start, steps = world.path.initial_state(cfg.vehicle.wheelbase), round(seconds / cfg.vehicle.dt)
        worlds[scenario] = (cfg, world, start, steps)
    factors = {scenario: [] for scenario in worlds}
    for _ in range(repeats):
        for scenario, (cfg, world, start, steps) in worlds.items():
            world.plant.reset(cfg.seed, start)
            began = time.perf_counter()
            for _ in range(steps):
                world.plant.step(np.array([0.1, 0.05]))
            factors[scenario].append(seconds / (time.perf_counter() - began))
    return [
        {
            "plant": PLANT,
            "scenario": scenario,
            "seconds": seconds,
            "repeats": repeats,
            "median_x_real_time": float(np.median(f)),
            "best_x_real_time": float(max(f)),
        }
        for scenario, f in factors.items()
    ]


def print_rows(rows: list[dict]) -> None:
    print(f"{'plant':12s} {'scenario':9s} {'× real time (median)':>21s} {'(best)':>7s}")
    for r in rows:
        print(f"{r['plant']:12s} {r['scenario']:9s} {r['median_x_real_time']:21.1f} {r['best_x_real_time']:7.1f}")
