"""``mjx-vehicle train``: D_rand → fit → N rounds of (run the learned controller on the task, add
D_task, refit) — the paper's data-aggregation loop (Fig. 3) — for any plant and any residual kind.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path as FilePath

import numpy as np
import torch

from controllers.models import PredictiveModel, learned_model
from controllers.registry import ControllerContext, learned_mppi
from controllers.residuals import make_residual
from controllers.training import RANDOM, TASK, Trainer, Transitions, error_report, save_checkpoint
from experiments.config import Config, dumps
from experiments.runner import atomic_dir, build_path, build_plant, json_dumps
from mjx_vehicle.episode import run_episode
from mjx_vehicle.metrics import episode_metrics
from mjx_vehicle.paths import Path


def collect_random(plant, path: Path, cfg: Config) -> Transitions:
    """D_rand: random excitation that covers the envelope MPPI explores.

    Each episode starts at a random point of the path (random time along it), with a random
    heading offset (±0.6 rad), speed (0.3–1.3× the path's top speed) and steering. Controls are
    piecewise-constant random values held for 0.1–0.6 s: a uniform in ±a_max, ω uniform in ±ω_max
    (covering Σ's scale, std 0.71 rad/s), biased back when the speed leaves [0, 1.5× top speed] or
    |δ| passes 0.8 rad (so steering explores most of what the bounds allow). An episode also ends
    when the car is more than 8 m from the path.
    """
    tr = cfg.training
    v = cfg.vehicle
    dt = v.dt
    ref_speed = path.sample(np.linspace(0.0, cfg.duration, 200))[:, 3].max()
    distance = path.projector(0.0, cfg.duration + 1.0)
    parts = []
    for e in range(tr.rand_episodes):
        rng = np.random.default_rng([cfg.seed, 7, e])
        ref = path.sample([rng.uniform(0.0, cfg.duration)])[0]
        x0 = np.array(
            [ref[0], ref[1], ref[2] + rng.uniform(-0.6, 0.6), rng.uniform(0.3, 1.3) * ref_speed, rng.uniform(-0.3, 0.3)]
        )
        state = plant.reset(int(cfg.seed * 1000 + e), x0)
        states, controls, times = [state], [], [0.0]
        u, hold = np.zeros(2), 0
        for _ in range(round(tr.rand_duration / dt)):
            if hold <= 0:
                u = rng.uniform(v.u_min, v.u_max)
                hold = int(rng.integers(2, 13))
            hold -= 1
            a, w = u
            if state[3] > 1.5 * ref_speed:
                a = -abs(a)
            elif state[3] < 0.0:
                a = abs(a)
            if abs(state[4]) > 0.8:
                w = -np.sign(state[4]) * abs(w)
            u_applied = np.array([a, w])
            state = plant.step(u_applied)
            if not np.isfinite(state).all():
                break
            states.append(state)
            controls.append(u_applied)
            times.append(plant.time)
            if distance(state[:2])[0] > 8.0:
                break
        if controls:
            parts.append(Transitions.from_trajectory(np.array(states), np.array(controls), np.array(times), RANDOM, e))
    return Transitions.concat(parts)


def _context(cfg: Config, seed: int) -> ControllerContext:
    return ControllerContext(
        vehicle=cfg.vehicle,
        mppi=cfg.mppi,
        cost=cfg.cost,
        disturbance=cfg.disturbance,
        seed=seed,
        guard=cfg.guard,
        observer=cfg.observer,
    )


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
    plant, path = build_plant(cfg), build_path(cfg)
    kind = cfg.residual.kind
    say = (lambda msg: print(msg, file=sys.stderr, flush=True)) if progress else (lambda msg: None)
    say(
        f"collecting D_rand: {cfg.training.rand_episodes} episodes × {cfg.training.rand_duration:g} s "
        f"on {cfg.plant.name}"
    )
    data = collect_random(plant, path, cfg)
    r = cfg.residual
    residual = make_residual(kind, r.hidden, r.activation, r.features, r.clip, r.shared)
    trainer = Trainer(cfg.vehicle, cfg.training, seed=cfg.seed, progress=progress)
    rounds = []
    for r in range(cfg.training.rounds + 1):
        if r > 0:
            controller = learned_mppi(_context(cfg, cfg.seed + r), kind, residual)
            log = run_episode(
                plant,
                controller,
                path,
                cfg.duration,
                cfg.seed + r,
                cfg.episode,
                {"plant": cfg.plant.name, "controller": f"{kind}-mppi"},
            )
            task = Transitions.from_trajectory(log.state, log.control, log.t, TASK, 10_000 + r)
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
    from experiments.runner import check_out_dir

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
