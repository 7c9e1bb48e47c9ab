"""``python -m experiments.summarize DIR``: a markdown table (mean ± std over seeds) of the
``metrics.json`` files under DIR, grouped by (plant, path, controller) from each run's config."""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.config import loads

COLUMNS = (
    ("rmse_x", "X (m)"),
    ("rmse_y", "Y (m)"),
    ("rmse_yaw", "yaw (rad)"),
    ("cross_track_rmse", "cross-track (m)"),
    ("steer_rate_std", "steer-rate std (rad/s)"),
    ("fallback_fraction", "fallback"),
)


def summarize(root: Path) -> str:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for metrics_file in sorted(root.rglob("metrics.json")):
        cfg = loads((metrics_file.parent / "config.toml").read_text())
        groups[(cfg.plant.name, cfg.path.name, cfg.controller.name)].append(json.loads(metrics_file.read_text()))
    lines = [
        "| plant | path | controller | seeds | " + " | ".join(c for _, c in COLUMNS) + " | failed |",
        "|" + "---|" * (len(COLUMNS) + 5),
    ]
    for (plant, path, ctrl), runs in sorted(groups.items()):
        cells = []
        for key, _ in COLUMNS:
            v = np.array([np.nan if r.get(key) is None else r[key] for r in runs], dtype=float)
            cells.append(f"{np.nanmean(v):.3f} ± {np.nanstd(v):.3f}")
        failed = sum(bool(r["failed"]) for r in runs)
        lines.append(f"| {plant} | {path} | {ctrl} | {len(runs)} | " + " | ".join(cells) + f" | {failed} |")
    return "\n".join(lines) + "\n"


def held_out(root: Path) -> str:
    """Held-out one-step error of every ``model.pt`` under ``root`` (same split as its training),
    learned vs nominal, on D_rand and on D_task separately."""
    from controllers.models import PredictiveModel, learned_model
    from controllers.training import RANDOM, TASK, Trainer, Transitions, error_report, load_checkpoint

    lines = [
        "| plant | path | residual | D_rand: one-step error vs nominal | D_task: one-step error vs nominal |",
        "|---|---|---|---|---|",
    ]
    for model_file in sorted(root.rglob("model.pt")):
        cfg = loads((model_file.parent / "config.toml").read_text())
        residual, header = load_checkpoint(model_file)
        data, _ = Transitions.load(model_file.parent / "dataset.npz")
        _, val = Trainer(cfg.vehicle, cfg.training, cfg.seed, progress=False).split(len(data))
        held = np.zeros(len(data), dtype=bool)
        held[val] = True
        cells = []
        for source in (RANDOM, TASK):
            rep = error_report(
                learned_model(cfg.vehicle, residual),
                PredictiveModel(cfg.vehicle),
                data.select(held & (data.source == source)),
                cfg.vehicle.dt,
            )
            cells.append(f"{-rep['normalised_reduction']:+.0%}" if rep else "—")
        lines.append(f"| {cfg.plant.name} | {cfg.path.name} | {header['kind']} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    if sys.argv[1] == "--models":
        print(held_out(Path(sys.argv[2])), end="")
    else:
        print(summarize(Path(sys.argv[1])), end="")
