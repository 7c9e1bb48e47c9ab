"""The physics planner's rows of ``mjx-vehicle bench``: ``mujoco-mppi``'s time per control step and
its rollouts per second on the MuJoCo car (default scenario, figure-8), in closed loop: as
configured, as a spline planner, and as the planner it replaced (its copies at the plant's own
physics step), on the same machine in the same run."""

from __future__ import annotations

import time

import numpy as np

from experiments.configuration.config import load_config
from experiments.runner import build_parts

PLANT, PATH, CONTROLLER = "mujoco-car", "figure8", "mujoco-mppi"
WARMUP = 3
VARIANTS = {
    "default": [],
    "spline": [
        "controller.samples=512", "controller.iterations=1", "controller.knots=10", "controller.interpolation='linear'",
    ],
    "fine": [
        "controller.samples=128", "controller.iterations=1", "controller.anneal=1.0", "controller.timestep=0.0",
        "controller.knots=0",
    ],
}  # fmt: skip
"""The planner as configured; with 10 linear knots (the best spline of the sweep,
``git show 318c700:docs/scenario.md``);
and the planner before the coarse planning copies (K = 128 per-step plans on copies at the
plant's own 5 ms step, one optimisation per control step)."""


def planner_rows(steps: int = 20) -> list[dict]:
    """Per variant: the median and p95 of the wall time per control step over ``steps`` closed-loop
    steps after a warm-up, and the rollouts (and physics steps) per second at the median. The
    variants' loops are interleaved step by step, so that a spell of load on a shared machine falls
    on every variant alike (timed one after the other, CI's ratio fell from 4.6× to 2.8×)."""
    loops = {}
    for name, overrides in VARIANTS.items():
        cfg = load_config(
            "quick",
            plant=PLANT,
            overrides=overrides,
            flags={"controller": {"name": CONTROLLER}, "path": {"name": PATH}},
        )
        parts = build_parts(cfg)
        state = parts.plant.reset(cfg.seed, parts.path.initial_state(cfg.vehicle.wheelbase))
        parts.controller.reset()
        loops[name] = {"cfg": cfg, "parts": parts, "state": state, "ms": []}
    for i in range(WARMUP + steps):
        for loop in loops.values():
            plant, controller = loop["parts"].plant, loop["parts"].controller
            began = time.perf_counter()
            u = controller.act(loop["state"], plant.time, loop["parts"].path)
            if i >= WARMUP:
                loop["ms"].append(1e3 * (time.perf_counter() - began))
            loop["state"] = plant.step(u)
    return [_row(name, loop["cfg"], loop["parts"], loop["ms"], steps) for name, loop in loops.items()]


def _row(name: str, cfg, parts, ms: list[float], steps: int) -> dict:
    o, mppi = cfg.controller.options, parts.controller.config
    rollouts = mppi.num_samples * mppi.iterations
    step = o.timestep or float(parts.plant.model.opt.timestep)  # the planning copies' physics step
    median = float(np.median(ms))
    return {
        "plant": PLANT,
        "variant": name,
        "samples": mppi.num_samples,
        "iterations": mppi.iterations,
        "knots": mppi.knots,
        "timestep": step,
        "threads": o.threads,
        "steps": steps,
        "median_ms": median,
        "p95_ms": float(np.percentile(ms, 95)),
        "rollouts_per_s": rollouts / (median / 1e3),
        "physics_steps_per_s": rollouts * mppi.horizon * round(cfg.vehicle.dt / step) / (median / 1e3),
    }


def print_rows(rows: list[dict]) -> None:
    print(
        f"{'planner':9s} {'K×iter':>7s} {'knots':>5s} {'step (s)':>8s} {'median':>10s} {'p95':>10s} {'rollouts/s':>11s}"
    )
    for r in rows:
        print(
            f"{r['variant']:9s} {r['samples'] * r['iterations']:7d} {r['knots']:5d} {r['timestep']:8.3f} "
            f"{r['median_ms']:7.1f} ms {r['p95_ms']:7.1f} ms {r['rollouts_per_s']:11.0f}"
        )
