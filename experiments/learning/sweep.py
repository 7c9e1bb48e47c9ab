"""``mjx-vehicle learner-sweep``: how the learner's settings compare, measured on laps that
neither training nor model selection saw.

Each variant (``NAME:section.key=value,…``) trains one residual with ``train`` (quick preset unless
``--preset``), then predicts ``--test-laps`` test laps — driven by nominal MPPI with its controls
perturbed by Σ-noise (``collection.lap_noise`` of the base config), so the same laps for every
variant, at seeds ``training_seed(seed, 900 + j)`` (under the transfer protocol, phases of δ(t) no
training or held-out lap ran under) — H steps ahead, and drives ``--closed-loop`` laps itself (its
learned-model MPPI, unperturbed, at seeds ``training_seed(seed, 950 + j)``) beside nominal MPPI on
the same laps. One JSON line per variant: the H-step position RMSE of the learned model (with its
gate β, and with β = 1) and of the bicycle on the test laps, the same on the held-out laps that
chose the model (biased toward the model: they picked it), and the closed-loop position RMSE
ratio against nominal MPPI.

The defaults of ``[training]`` and ``[residual]`` that docs/results.md of eb31983 ("The learner's defaults")
names were chosen with this command on the ellipse with training seed 0 — never on the laps or
seeds the study reports.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from controllers.models import PredictiveModel, learned_model
from controllers.trainer import Transitions, horizon_report
from experiments.configuration.config import load_config
from experiments.learning.collect import closed_loop_laps, run_lap, training_seed
from mjx_vehicle.errors import UsageError

TEST, CLOSED = 900, 950  # offsets of the test laps' seeds (see experiments.learning.collect)


def variant(text: str) -> tuple[str, list[str]]:
    name, _, settings = text.partition(":")
    if not name:
        raise UsageError(f"a variant is NAME:section.key=value,…, got {text!r}")
    return name, [s for s in settings.split(",") if s]


def measure(cfg, test: Transitions, horizon: int, nominal_laps: list[dict]) -> dict:
    from experiments.learning.train import train

    start = time.perf_counter()
    residual, _, report = train(cfg, progress=False)
    model, nominal = learned_model(cfg.vehicle, residual, cfg.training.hold), PredictiveModel(cfg.vehicle)
    gated = horizon_report(model, nominal, test, horizon)
    gate = residual.gate.clone()
    with torch.no_grad():
        residual.gate.fill_(1.0)
    ungated = horizon_report(model, nominal, test, horizon)
    residual.gate.copy_(gate)
    held = report["held_out"].get("D_task", {}).get("position_rmse_h", {})
    closed = closed_loop_laps(cfg, residual, CLOSED, len(nominal_laps), 31_000)
    return {
        "closed_loop": {
            "ratio": float(np.mean([c["rmse_position"] for c in closed]))
            / float(np.mean([n["rmse_position"] for n in nominal_laps])),
            "learned": [c["rmse_position"] for c in closed],
            "nominal": [n["rmse_position"] for n in nominal_laps],
            "failed": [bool(c["failed"]) for c in closed],
            "fallback": [c["fallback_fraction"] for c in closed],
        },
        "test": {**gated, "ratio": gated["learned"] / gated["nominal"]},
        "test_ungated": {**ungated, "ratio": ungated["learned"] / ungated["nominal"]},
        "held_out": {**held, "ratio": held["learned"] / held["nominal"]} if held else {},
        "gate": [float(b) for b in gate],
        "inputs": report["inputs"],
        "epochs": [e["epochs"] for e in report["rounds"]],
        "kept_bicycle": [e["kept_bicycle"] for e in report["rounds"]],
        "tasks": [e["task_episode"] for e in report["rounds"][1:]],
        "wall_s": time.perf_counter() - start,
    }


def table(files: list[str]) -> str:
    """The Markdown table of one or more sweeps' JSON lines (``--table``)."""
    head = (
        "| Plant | Variant | Settings | Test laps: H-step position ÷ bicycle (β / β = 1) | Held-out laps "
        "(chose it) | Closed loop: position ÷ mppi (failed) | Guard fallback | Gate β | Epochs per round |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for file in files:
        with open(file) as f:
            for text in f:
                d = json.loads(text)
                cl, held = d["closed_loop"], d["held_out"].get("ratio")
                lines.append(
                    f"| {d['plant']} | {d['variant']} | {', '.join(d['settings']) or 'defaults'} "
                    f"| {d['test']['ratio']:.3f} / {d['test_ungated']['ratio']:.3f} "
                    f"| {'—' if held is None else f'{held:.3f}'} "
                    f"| {cl['ratio']:.3f} ({sum(cl['failed'])}/{len(cl['failed'])}) "
                    f"| {', '.join(f'{x:.0%}' for x in cl['fallback'])} "
                    f"| {', '.join(f'{b:g}' for b in d['gate'])} | {', '.join(map(str, d['epochs']))} |"
                )
    return head + "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``mjx-vehicle learner-sweep``'s arguments."""
    p.add_argument("--plant", default="kinematic")
    p.add_argument("--path", default="ellipse")
    p.add_argument("--preset", default="quick")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--test-laps", type=int, default=2)
    p.add_argument("--closed-loop", type=int, default=2, help="closed-loop laps per variant")
    p.add_argument("--set", action="append", default=[], help="section.key=value for every variant")
    p.add_argument("--table", nargs="+", metavar="JSONL", help="print the Markdown table of earlier sweeps")
    p.add_argument("variants", nargs="*", help="NAME:section.key=value,… (NAME: alone is the base)")


def command(args) -> int:
    """``mjx-vehicle learner-sweep``: one JSON line per variant on stdout (or ``--table``'s Markdown)."""
    if args.table:
        print(table(args.table), end="")
        return 0
    from experiments.configuration.conditions import CHOICE, refuse_evaluation_seeds, role_rows
    from experiments.learning.collect import lap_config

    runs = [variant(v) for v in args.variants]
    flags = {"plant": {"name": args.plant}, "path": {"name": args.path}, "seed": args.seed}
    base = load_config(args.preset, overrides=args.set, flags=flags, plant=args.plant)
    seeds = [training_seed(args.seed, TEST + j) for j in range(args.test_laps)]
    seeds += [training_seed(args.seed, CLOSED + j) for j in range(args.closed_loop)]
    refuse_evaluation_seeds(seeds, "the test and closed-loop laps' seeds")  # training seeds: never, by construction
    drove = role_rows("learner-sweep", CHOICE, base.collection.protocol, (lap_config(base, s) for s in seeds))
    horizon = base.training.horizon or base.mppi.horizon
    test = Transitions.concat(
        [run_lap(base, None, training_seed(args.seed, TEST + j), 30_000 + j)[1] for j in range(args.test_laps)]
    )
    nominal_laps = closed_loop_laps(base, None, CLOSED, args.closed_loop, 31_000)
    for name, settings in runs:
        cfg = load_config(args.preset, overrides=[*args.set, *settings], flags=flags, plant=args.plant)
        line = {"variant": name, "settings": settings, "plant": args.plant, "path": args.path, "seed": args.seed}
        line |= {"protocol": cfg.collection.protocol, **measure(cfg, test, horizon, nominal_laps)}
        line["conditions"] = [r["condition"] for r in drove]  # the test and closed-loop laps' (role: choice)
        print(json.dumps(line), flush=True)
    return 0
