"""Figures drawn from episode logs (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path as FilePath

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from mjx_vehicle.conventions import X, Y
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.paths import Path


def plot_trajectory(logs: dict[str, EpisodeLog], path: Path, file: str | FilePath, title: str = "") -> None:
    """The reference path and each episode's driven trajectory in the x–y plane."""
    fig, ax = plt.subplots(figsize=(6, 5))
    any_log = next(iter(logs.values()))
    line = path.polyline(0.0, float(any_log.meta.get("duration", any_log.t[-1])))
    ax.plot(line[:, 0], line[:, 1], "k--", lw=1.2, label="reference")  # polyline points (x, y)
    for label, log in logs.items():
        suffix = " (failed)" if log.failed else ""
        ax.plot(log.state[:, X], log.state[:, Y], lw=1.5, label=label + suffix)
    ax.plot(line[0, 0], line[0, 1], "ko", ms=4)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or path.name)
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)
