"""``mjx-vehicle scenario-sweep --out DIR``: the sweep that chose the MuJoCo car's default
scenario — disturbance amplitude × path speed scale × road friction, for each path and controller.

Every cell is one episode of the ``quick`` preset on ``mujoco-car`` in road mode (amplitudes
[A, A, 0.3·A], the paper's frequencies and phases), with the steering bound at the car's lock;
everything else is the plant's default scenario. Writes ``sweep.json`` and ``sweep.md`` (X / Y RMSE
and cross-track RMSE per path, failures marked).
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import itertools
import multiprocessing
import sys
from pathlib import Path as FilePath

from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text, json_dumps

PATHS = ("ellipse", "sine", "figure8")


def sweep_config(amplitude: float, speed: float, friction: float, path: str, controller: str, seed: int):
    """The config of one cell's episode."""
    from experiments.configuration.config import load_config

    overrides = [
        f"disturbance.amplitude=[{amplitude},{amplitude},{0.3 * amplitude}]",
        f"path.speed_scale={speed}",
        f"plant.friction={friction}",
        f"path.name='{path}'",
        f"controller.name='{controller}'",
        f"seed={seed}",
    ]
    return load_config("quick", overrides=overrides, plant="mujoco-car")


def cell(amplitude: float, speed: float, friction: float, path: str, controller: str, seed: int) -> dict:
    from experiments.runner import run_config

    _, m = run_config(sweep_config(amplitude, speed, friction, path, controller, seed))
    keys = ("rmse_x", "rmse_y", "cross_track_rmse", "failed")
    return {"A": amplitude, "speed_scale": speed, "friction": friction, "path": path, "controller": controller,
            "seed": seed, **{k: m[k] for k in keys}}  # fmt: skip


def table(rows: list[dict]) -> str:
    head = "| controller | A | speed scale | friction | " + " | ".join(PATHS) + " |"
    lines = [head, "|" + "---|" * (4 + len(PATHS))]
    keys = sorted({(r["controller"], r["A"], r["speed_scale"], -r["friction"]) for r in rows})
    for controller, a, s, f in keys:
        cells = []
        for path in PATHS:
            runs = [
                r
                for r in rows
                if (r["controller"], r["A"], r["speed_scale"], -r["friction"], r["path"]) == (controller, a, s, f, path)
            ]
            if not runs:
                cells.append("—")
                continue
            x = sum(r["rmse_x"] for r in runs) / len(runs)
            y = sum(r["rmse_y"] for r in runs) / len(runs)
            ct = sum(r["cross_track_rmse"] for r in runs) / len(runs)
            failed = sum(r["failed"] for r in runs)
            cells.append(f"{x:.2f} / {y:.2f} ({ct:.2f})" + (f" **{failed} failed**" if failed else ""))
        lines.append(f"| {controller} | {a:g} | {s:g} | {-f:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``mjx-vehicle scenario-sweep``'s arguments."""
    p.add_argument("--amplitude", type=float, nargs="+", default=[0.5, 0.8, 1.0])
    p.add_argument("--speed-scale", type=float, nargs="+", default=[1.0, 1.3, 1.6])
    p.add_argument("--friction", type=float, nargs="+", default=[1.0, 0.5, 0.3])
    p.add_argument("--controllers", nargs="+", default=["mppi", "dob-mppi"])
    p.add_argument("--seeds", type=int, default=1, help="episodes per cell, at seeds FIRST, FIRST + 1, …")
    p.add_argument("--first-seed", type=int, default=30, help="the first seed (never a study's evaluation seed)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=FilePath, required=True)


def command(args) -> int:
    """``mjx-vehicle scenario-sweep``: every cell of the grid, then the table."""
    from experiments.configuration.conditions import CHOICE, refuse_evaluation_seeds, role_rows, write_conditions

    if args.seeds < 1 or args.workers < 1 or args.first_seed < 0:
        raise UsageError(f"--seeds and --workers must be ≥ 1, --first-seed ≥ 0, got {args.seeds}, {args.workers}")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    refuse_evaluation_seeds(seeds, "--first-seed and --seeds give seeds")
    grid = list(itertools.product(args.amplitude, args.speed_scale, args.friction, PATHS, args.controllers, seeds))
    rows = []
    ctx = multiprocessing.get_context("spawn")
    with futures.ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
        for i, row in enumerate(pool.map(cell, *zip(*grid, strict=True))):
            rows.append(row)
            print(f"[{i + 1}/{len(grid)}] {row}", file=sys.stderr, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_conditions(args.out, role_rows("scenario-sweep", CHOICE, "transfer", (sweep_config(*g) for g in grid)))
    atomic_write_text(args.out / "sweep.json", json_dumps(rows))
    atomic_write_text(args.out / "sweep.md", table(rows))
    print(table(rows), end="")
    return 0
