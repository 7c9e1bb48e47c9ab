"""``mjx-vehicle train``: D_rand → fit → N rounds of (run the learned controller on the task, add
D_task, refit) — the paper's data-aggregation loop (Fig. 3) — for any plant and any residual kind.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path as FilePath

import numpy as np
import torch

from controllers.checkpoint import save_checkpoint
from controllers.models import PredictiveModel, learned_model
from controllers.residuals import make_residual
from controllers.trainer import RANDOM, TASK, Trainer, Transitions, error_report
from experiments.collect import collect_random, collect_task
from experiments.config import Config, dumps
from experiments.runner import build_world, check_out_dir
from mjx_vehicle.io import atomic_dir, json_dumps
from mjx_vehicle.metrics import episode_metrics


def split_report(residual, cfg: Config, data: Transitions, val_idx: np.ndarray) -> dict:
    """Held-out one-step errors, learned vs nominal, on D_rand and on D_task separately."""
    model, nominal = learned_model(cfg.vehicle, residual), PredictiveModel(cfg.vehicle)
    held = np.zeros(len(data), dtype=bool)
    held[val_idx] = True
    out = {}
    for name, source in (("D_rand", RANDOM), ("D_task", TASK)):
        mask = held & (data.source == source)
        if mask.any():
            out[name] = {
                "transitions": int(mask.sum()),
                **error_report(model, nominal, data.select(mask), cfg.vehicle.dt),
            }
    return out


def train(cfg: Config, progress: bool = True):
    """Run the aggregation loop. Returns ``(residual, data, report)``."""
    torch.set_num_threads(cfg.threads)
    start = time.perf_counter()
    world = build_world(cfg)
    plant, path = world.plant, world.path
    kind, tr = cfg.residual.kind, cfg.training
    say = (lambda msg: print(msg, file=sys.stderr, flush=True)) if progress else (lambda msg: None)
    say(f"collecting D_rand: {tr.rand_episodes} episodes × {tr.rand_duration:g} s on {cfg.plant.name}")
    data = collect_random(
        plant, path, cfg.vehicle, tr.excitation, tr.rand_episodes, tr.rand_duration, cfg.duration, cfg.seed
    )
    residual = make_residual(kind, cfg.residual.options)
    trainer = Trainer(cfg.vehicle, tr, seed=cfg.seed, progress=progress)
    rounds = []
    for r in range(tr.rounds + 1):
        if r > 0:
            log, task = collect_task(cfg, world, residual, r)
            data = Transitions.concat([data, task])
            m = episode_metrics(log, path)
            say(
                f"round {r}: {kind}-mppi on the task: x {m['rmse_x']:.3f} y {m['rmse_y']:.3f} m, "
                f"fallback {m['fallback_fraction']:.0%}{' FAILED' if m['failed'] else ''}; D = {len(data)} transitions"
            )
        say(f"fit {r}: {kind} on {len(data)} transitions")
        history = trainer.fit(residual, data)
        entry = {
            "round": r,
            "transitions": len(data),
            "task_transitions": int((data.source == TASK).sum()),
            **{
                k: history[k]
                for k in (
                    "train_loss",
                    "val_loss",
                    "epochs",
                    "best_val_loss",
                    "nominal_val_loss",
                    "wall_s",
                    "val_errors",
                )
            },
        }
        if r > 0:
            entry["task_episode"] = {
                k: m[k] for k in ("rmse_x", "rmse_y", "rmse_yaw", "cross_track_rmse", "fallback_fraction", "failed")
            }
        rounds.append(entry)
    report = {
        "kind": kind,
        "plant": cfg.plant.name,
        "path": path.name,
        "rounds": rounds,
        "held_out": split_report(residual, cfg, data, trainer.last_val_idx),
        "wall_s": time.perf_counter() - start,
    }
    return residual, data, report


def plot_curves(report: dict, file: FilePath) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for entry in report["rounds"]:
        ax.plot(entry["val_loss"], label=f"round {entry['round']} (val)")
        ax.axhline(entry["nominal_val_loss"], ls=":", lw=0.8, color="grey")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("normalised one-step loss")
    ax.set_title(f"{report['kind']} on {report['plant']} / {report['path']} (dotted: nominal model)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)


def write_training(cfg: Config, out: FilePath, progress: bool = True) -> dict:
    """``train`` into a new directory: model.pt, dataset.npz, training.json, training.png, config.toml."""
    check_out_dir(out)
    residual, data, report = train(cfg, progress)
    with atomic_dir(out) as tmp:
        (tmp / "config.toml").write_text(dumps(cfg))
        save_checkpoint(
            tmp / "model.pt", residual, cfg.vehicle, cfg.plant.name, {"path": report["path"], "transitions": len(data)}
        )
        data.save(tmp / "dataset.npz", {"plant": cfg.plant.name, "path": report["path"], "config": dumps(cfg)})
        (tmp / "training.json").write_text(json_dumps(report))
        plot_curves(report, tmp / "training.png")
    return report
