"""``mjx-vehicle bench``: control-step latency of our MPPI and of pytorch-mppi on the same problem.

Both controllers get the same dynamics (our nominal bicycle under RK4, as one callable), the same
tracking cost against the same time-varying reference, the same K, H, λ, Σ and bounds, and run in
the same process on the same thread count, alternating step by step. Reported: median and p95 of
the wall time per control step over ``steps`` calls after a warm-up, and the ratio of medians.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path as FilePath

import numpy as np
import torch

from controllers.cost import TrackingCost
from controllers.crosscheck import make_pytorch_mppi
from controllers.models import PredictiveModel
from controllers.mppi import DTYPES, MPPI
from experiments.configuration.config import Config, load_config
from experiments.configuration.devices import with_device
from mjx_vehicle.io import atomic_write_text
from mjx_vehicle.paths import PATHS

WARMUP = 20

TARGETS = (
    # (name, the result's section, the row it reads, the key path to its value, bound, "max" | "min")
    ("paper MPPI step (ms)", "rows", {"preset": "paper"}, ("ours", "median_ms"), 20.0, "max"),
    ("paper MPPI / pytorch-mppi", "rows", {"preset": "paper"}, ("ratio_ours_over_pytorch_mppi",), 1.0, "max"),
    ("quick MPPI / pytorch-mppi", "rows", {"preset": "quick"}, ("ratio_ours_over_pytorch_mppi",), 1.0, "max"),
    ("quick icode-mppi step (ms)", "learned", {"preset": "quick", "variant": "icode, hold = step"},
     ("median_ms",), 50.0, "max"),
    ("quick icode-mppi / nominal MPPI (default hold)", "learned_vs_nominal",
     {"preset": "quick", "model": "icode", "default": True}, ("ratio_to_nominal",), 2.5, "max"),
    ("paper icode rollout, of the matmul bound", "learned",
     {"preset": "paper", "variant": "icode (two networks, per RK4 stage)"}, ("bound_fraction",), 0.5, "min"),
    ("car, clock (× real time)", "plant", {"scenario": "clock"}, ("median_x_real_time",), 20.0, "min"),
    ("car, car (× real time)", "plant", {"scenario": "car"}, ("median_x_real_time",), 20.0, "min"),
    ("car, both (× real time)", "plant", {"scenario": "both"}, ("median_x_real_time",), 20.0, "min"),
    ("mujoco-mppi step (ms)", "planner", {"variant": "default"}, ("median_ms",), 300.0, "max"),
)  # fmt: skip
"""The speed targets of the issues, on this project's 2-core CPU. They are `bench`'s (``--check``
exits 1 when one is missed), never a test's: a wall-clock threshold flakes on a shared machine."""


def check_targets(result: dict) -> list[dict]:
    """Each target whose row the bench measured: its value, its bound and whether it is met."""
    checked = []
    for name, section, match, key, bound, sense in TARGETS:
        for row in result.get(section, []):
            if all(row.get(k) == v for k, v in match.items()):
                value = row
                for k in key:
                    value = value.get(k) if isinstance(value, dict) else None
                if value is None:
                    continue
                met = value <= bound if sense == "max" else value >= bound
                checked.append({"target": name, "value": float(value), "bound": bound, "sense": sense, "met": met})
    return checked


def _states(cfg: Config, steps: int) -> tuple[list[float], list[np.ndarray]]:
    """Times and states along the figure-8 at which every controller is timed (the same for all)."""
    path = PATHS.get("figure8")()
    times = [cfg.vehicle.dt * i for i in range(steps + WARMUP)]
    states = []
    for t in times:
        ref = path.sample(np.array([t]))[0]
        states.append(np.array([ref[0], ref[1], ref[2], ref[3], 0.0]))
    return times, states


def _ours_step(cfg: Config):
    controller = MPPI(PredictiveModel(cfg.vehicle), TrackingCost(cfg.cost), cfg.mppi, cfg.vehicle, seed=cfg.seed)
    path = PATHS.get("figure8")()
    return lambda t, x: controller.act(x, t, path)


def _pytorch_mppi_step(cfg: Config):
    if cfg.mppi.device != "cpu":
        return None
    try:
        ctrl, set_reference = make_pytorch_mppi(cfg.vehicle, cfg.mppi, cfg.cost)
    except ImportError:
        return None
    torch.manual_seed(cfg.seed)
    path = PATHS.get("figure8")()
    dtype = DTYPES[cfg.mppi.dtype]
    offsets = cfg.vehicle.dt * np.arange(1, cfg.mppi.horizon + 1)

    def step(t, x):
        set_reference(t, torch.as_tensor(path.sample(t + offsets), dtype=dtype))  # as ours does per call
        ctrl.command(torch.as_tensor(x, dtype=dtype)).numpy()

    return step


def time_both(cfg: Config, steps: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-step wall times (ms) of ours and of pytorch-mppi, measured alternately step by step so
    that a change in the machine's load affects both alike; the first WARMUP steps are dropped."""
    controllers = [_ours_step(cfg), _pytorch_mppi_step(cfg)]
    times, states = _states(cfg, steps)
    out: list[list[float]] = [[], []]
    for t, x in zip(times, states, strict=True):
        for c, step in enumerate(controllers):
            if step is None:
                continue
            start = time.perf_counter()
            step(t, x)
            out[c].append(time.perf_counter() - start)
    ours = 1e3 * np.array(out[0][WARMUP:])
    return ours, (1e3 * np.array(out[1][WARMUP:]) if controllers[1] is not None else None)


def _summary(ms: np.ndarray | None) -> dict:
    if ms is None:
        return {"available": False}
    return {"available": True, "median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95))}


def _preset_row(preset: str, steps: int, threads: int | None, device: str) -> dict:
    """One row of the latency table: ours and pytorch-mppi timed on ``preset``'s problem."""
    cfg = with_device(load_config(preset), device)
    torch.set_num_threads(threads or cfg.threads)
    ours_ms, theirs_ms = time_both(cfg, steps)
    ours, theirs = _summary(ours_ms), _summary(theirs_ms)
    ratio = ours["median_ms"] / theirs["median_ms"] if theirs["available"] else None
    return {
        "preset": preset,
        "K": cfg.mppi.num_samples,
        "H": cfg.mppi.horizon,
        "dtype": cfg.mppi.dtype,
        "device": device,
        "threads": torch.get_num_threads(),
        "ours": ours,
        "pytorch_mppi": theirs,
        "ratio_ours_over_pytorch_mppi": ratio,
    }


def _print_rows(rows: list[dict]) -> None:
    """The latency table, ours beside pytorch-mppi, one line per preset."""
    print(
        f"{'preset':8s} {'K':>6s} {'H':>3s} {'ours median':>12s} {'ours p95':>9s} {'pt-mppi median':>15s} "
        f"{'pt-mppi p95':>12s} {'ratio':>6s}"
    )
    for r in rows:
        theirs = r["pytorch_mppi"]
        t_med = f"{theirs['median_ms']:.2f} ms" if theirs["available"] else "n/a"
        t_p95 = f"{theirs['p95_ms']:.2f} ms" if theirs["available"] else "n/a"
        ratio = f"{r['ratio_ours_over_pytorch_mppi']:.2f}" if r["ratio_ours_over_pytorch_mppi"] else "n/a"
        print(
            f"{r['preset']:8s} {r['K']:6d} {r['H']:3d} {r['ours']['median_ms']:9.2f} ms {r['ours']['p95_ms']:6.2f} ms "
            f"{t_med:>15s} {t_p95:>12s} {ratio:>6s}"
        )


def _print_targets(targets: list[dict]) -> None:
    """The speed targets, each with its value, its bound and whether it is met."""
    print(f"\n{'target':42s} {'value':>8s} {'bound':>10s}")
    for t in targets:
        mark = "met" if t["met"] else "MISSED"
        print(f"{t['target']:42s} {t['value']:8.2f} {'≤' if t['sense'] == 'max' else '≥'} {t['bound']:8.2f} {mark}")


def print_report(result: dict) -> None:
    """Every table of a bench ``result`` (what ``bench`` prints, and what ``--publish`` writes)."""
    _print_rows(result["rows"])
    if "learned" in result:
        from experiments.bench.learned import print_ratio_rows, print_rows

        print_rows(result["learned"])
        print_ratio_rows(result["learned_vs_nominal"])
    if "plant" in result:
        from experiments.bench import plant

        plant.print_rows(result["plant"])
    if "planner" in result:
        from experiments.bench import planner

        planner.print_rows(result["planner"])
    _print_targets(result["targets"])


def run_bench(
    presets: list[str],
    steps: int = 100,
    out: FilePath | None = None,
    threads: int | None = None,
    learned_steps: int = 20,
    device: str = "cpu",
    compile: bool = False,
    plant_seconds: float = 5.0,
    planner_steps: int = 20,
) -> dict:
    """The latency table (ours vs pytorch-mppi, which is timed on the CPU only), unless
    ``learned_steps`` is 0 the learned-model rows (:mod:`experiments.bench.learned`), on ``device``,
    unless ``plant_seconds`` is 0 the plant rows (:mod:`experiments.bench.plant`), and unless
    ``planner_steps`` is 0 the physics planner's rows (:mod:`experiments.bench.planner`); printed
    and, with ``out``, written as JSON."""
    rows = [_preset_row(preset, steps, threads, device) for preset in presets]
    result = {
        "steps": steps,
        "machine": {"cpu": platform.processor() or platform.machine(), "torch": torch.__version__},
        "rows": rows,
    }
    if learned_steps:
        from experiments.bench.learned import learned_rows, ratio_rows

        result["learned_steps"] = learned_steps
        result["learned"] = learned_rows(presets, learned_steps, threads, device, compile)
        result["learned_vs_nominal"] = ratio_rows(presets, max(learned_steps, 30), threads, device)
    if plant_seconds:
        from experiments.bench.plant import plant_rows

        result["plant"] = plant_rows(plant_seconds)
    if planner_steps:
        from experiments.bench.planner import planner_rows

        result["planner"] = planner_rows(planner_steps)
    result["targets"] = check_targets(result)
    print_report(result)
    if out is not None:
        out = FilePath(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(result, indent=2) + "\n")
    return result
