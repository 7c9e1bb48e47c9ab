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
    runs of ``seconds`` simulated seconds (the best is the one least slowed by other load)."""
    rows = []
    for scenario in PLANTS.entry(PLANT).scenarios:
        cfg = load_config("quick", plant=PLANT, flags={"scenario": scenario, "path": {"name": "sine"}})
        world = build_world(cfg)
        start, steps = world.path.initial_state(cfg.vehicle.wheelbase), round(seconds / cfg.vehicle.dt)
        factors = []
        for _ in range(repeats):
            world.plant.reset(cfg.seed, start)
            began = time.perf_counter()
            for _ in range(steps):
                world.plant.step(np.array([0.1, 0.05]))
            factors.append(seconds / (time.perf_counter() - began))
        rows.append(
            {
                "plant": PLANT,
                "scenario": scenario,
                "seconds": seconds,
                "repeats": repeats,
                "median_x_real_time": float(np.median(factors)),
                "best_x_real_time": float(max(factors)),
            }
        )
    return rows


def print_rows(rows: list[dict]) -> None:
    print(f"{'plant':12s} {'scenario':9s} {'× real time (median)':>21s} {'(best)':>7s}")
    for r in rows:
        print(f"{r['plant']:12s} {r['scenario']:9s} {r['median_x_real_time']:21.1f} {r['best_x_real_time']:7.1f}")
