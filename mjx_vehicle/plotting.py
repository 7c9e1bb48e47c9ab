"""Figures drawn from episode logs (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path as FilePath

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mjx_vehicle.conventions import X, Y
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.paths import Path


def _save(fig, file: str | FilePath, dpi: int) -> None:
    fig.savefig(file, dpi=dpi)
    plt.close(fig)


def plot_trajectory(logs: dict[str, EpisodeLog], path: Path, file: str | FilePath, title: str = "") -> None:
    """The reference path and each episode's driven trajectory in the x–y plane, saved to ``file``."""
    _save(trajectory_figure(logs, path, title), file, dpi=120)


def trajectory_figure(logs: dict[str, EpisodeLog], path: Path, title: str = ""):
    """The figure of :func:`plot_trajectory`: one line per log, labelled with its key, whose data are
    the logged (x, y); the reference as a dashed line labelled ``reference``."""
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
    return fig


def position_error(log: EpisodeLog) -> np.ndarray:
    """``[N+1]`` distance (m) between the car and the time-indexed reference point."""
    return np.hypot(log.state[:, X] - log.reference[:, 0], log.state[:, Y] - log.reference[:, 1])


def plot_error_over_time(logs: dict[str, EpisodeLog], file: str | FilePath, title: str = "") -> None:
    """Position error against the time-indexed reference over the episode, one line per log, saved."""
    _save(error_figure(logs, title), file, dpi=110)


def error_figure(logs: dict[str, EpisodeLog], title: str = ""):
    """The figure of :func:`plot_error_over_time`: one line per log (t, :func:`position_error`)."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for label, log in logs.items():
        ax.plot(log.t, position_error(log), lw=1.2, label=label + (" (failed)" if log.failed else ""))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_error_boxes(errors: dict[str, dict[str, np.ndarray]], file: str | FilePath, title: str = "") -> None:
    """The paper's Fig. 4: box plots of the absolute X and Y error per step. ``errors[panel][label]``
    is ``[n, 2]`` (|x error|, |y error|) pooled over seeds; the centre line is the median, the green
    point the mean, the whiskers 1.5 IQR."""
    panels = list(errors)
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels) + 0.6, 6), squeeze=False)
    for j, panel in enumerate(panels):
        labels = list(errors[panel])
        for i, axis_name in enumerate(("|X error| (m)", "|Y error| (m)")):
            ax = axes[i, j]
            data = [errors[panel][lab][:, i] for lab in labels]
            ax.boxplot(
                data,
                showfliers=False,
                showmeans=True,
                meanprops={"marker": "o", "markerfacecolor": "green", "markeredgecolor": "green", "ms": 4},
            )
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=35, ha="right", fontsize=7)
            ax.set_ylabel(axis_name)
            ax.grid(alpha=0.3, axis="y")
            if i == 0:
                ax.set_title(panel)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)


def plot_rate_densities(rates: dict[str, tuple[np.ndarray, np.ndarray]], file: str | FilePath, title: str = "") -> None:
    """The paper's Fig. 5: Gaussian-KDE densities of the steering rate and of the acceleration
    rate. ``rates[label] = (accel_rate, steer_rate)`` pooled over episodes."""
    from scipy.stats import gaussian_kde

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, index, name in ((axes[0], 1, "steering rate (rad/s)"), (axes[1], 0, "acceleration rate (m/s³)")):
        pooled = np.concatenate([r[index] for r in rates.values()]) if rates else np.zeros(0)
        lo, hi = np.percentile(pooled, [0.5, 99.5]) if len(pooled) else (-1.0, 1.0)
        grid = np.linspace(min(lo, -1e-3), max(hi, 1e-3), 400)
        for label, r in rates.items():
            samples = r[index][np.isfinite(r[index])]
            if len(samples) > 2 and np.ptp(samples) > 1e-12:
                ax.plot(grid, gaussian_kde(samples)(grid), lw=1.3, label=label)
        ax.set_xlabel(name)
        ax.set_ylabel("density")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)


def map_figure(points: list[dict], title: str = ""):
    """The map of where learning pays, as a forest plot: for each ``{label, observer, state_share,
    ratio, ci, lost}``, a learned controller's position RMSE ÷ an observer's (the paired ratio, its
    95% interval as a bar) in the row of its cell, which names the scenario's state share (what a
    state-only residual could remove of the bicycle's H-step error); left of the dashed line at 1
    learning wins. One colour per observer, side by side in a row; a point where either side lost
    a run is drawn hollow. (Drawn against the state share, cells of one scenario sat on top of each
    other and their labels with them.)"""
    rows = list(dict.fromkeys(p["label"] for p in points))
    observers = list(dict.fromkeys(p.get("observer", "") for p in points))
    colours = {b: f"C{i}" for i, b in enumerate(observers)}
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    shares = {}
    for p in points:
        k, colour = observers.index(p.get("observer", "")), colours[p.get("observer", "")]
        y = rows.index(p["label"]) + 0.3 * (k - (len(observers) - 1) / 2) / max(1, len(observers) - 1)
        if p.get("ci") is not None:
            ax.plot(p["ci"], [y, y], "-", lw=1, color=colour)
        ax.plot(p["ratio"], y, "o", ms=5, color=colour, **({"mfc": "none"} if p.get("lost") else {}))
        shares[p["label"]] = p.get("state_share")
    heads = {r.split(" ", 1)[0] for r in rows}
    common = heads.pop() if len(heads) == 1 and all(" " in r for r in rows) else ""  # one plant: said once
    shown = [r.split(" ", 1)[1] if common else r for r in rows]
    labels = [t if shares[r] is None else f"{t} ({shares[r]:.2f})" for r, t in zip(rows, shown, strict=True)]
    ax.set_yticks(range(len(rows)), labels, fontsize=max(5, min(8, 160 // max(1, len(rows)))))
    ax.set_ylim(len(rows) - 0.5, -0.5)
    for b in observers:
        if b:
            ax.plot([], [], "o", color=colours[b], label=f"÷ {b}")
    if any(observers):
        ax.legend(fontsize=7, loc="best")
    ax.axvline(1.0, color="k", ls="--", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("learned ÷ observer (position RMSE, paired, 95% CI)")
    ax.set_ylabel(f"{common + ': ' if common else ''}cell (state share)", fontsize=8)
    fig.suptitle(title or "where learning pays", fontsize=9)
    fig.tight_layout()
    return fig


def plot_map(points: list[dict], file: str | FilePath, title: str = "") -> None:
    """:func:`map_figure`, saved to ``file``."""
    _save(map_figure(points, title), file, dpi=120)
