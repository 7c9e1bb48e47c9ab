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


if __name__ == "__main__":
    print(summarize(Path(sys.argv[1])), end="")
