"""A path: a circle of radius 12 m, one lap in 30 s (2.5 m/s)."""

import math

import numpy as np

from mjx_vehicle.paths import PATHS, Path


@PATHS.register("circle", "circle, radius 12 m, one lap in 30 s (2.5 m/s) — from the demo plugin")
def circle(radius: float = 12.0, lap_time: float = 30.0) -> Path:
    w = 2.0 * math.pi / lap_time

    def pos(t):
        return np.column_stack((radius * np.cos(w * t), radius * np.sin(w * t)))

    def vel(t):
        return np.column_stack((-radius * w * np.sin(w * t), radius * w * np.cos(w * t)))

    def acc(t):
        return np.column_stack((-radius * w * w * np.cos(w * t), -radius * w * w * np.sin(w * t)))

    return Path("circle", pos, vel, acc)
