"""``mjx-vehicle train``: D_rand → fit → N rounds of (run the learned controller on the task, add
D_task, refit) — the paper's data-aggregation loop (Fig. 3) — for any plant and any residual kind,
under the paper's protocol or the transfer protocol (``collection.protocol``), validated on held-out
task laps that are never trained on.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path as FilePath

import numpy as np
import torch

from controllers.checkpoint import save_checkpoint
from controllers.families.learned import adapted_name, observed_name
from controllers.models import PredictiveModel, learned_model
from controllers.registry import NOMINAL
from controllers.residuals import Ensemble, make_residual
from controllers.residuals.inputs import data_context, resolve_inputs
from controllers.trainer import RANDOM, TASK, Trainer, Transitions, error_report, horizon_report
from controllers.transitions import Branches
from controllers.validation import leak_report
from experiments.configuration.config import Config, dumps
from experiments.learning.collect import (
    accept,
    collect_held_out,
    collect_random,
    collect_task,
    lap_controllers,
    rand_worlds,
)
from experiments.learning.collection import protocol_of
from experiments.runner import build_controller, build_world, check_out_dir
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_dir, json_dumps, numerics
from mjx_vehicle.metrics import episode_metrics

HISTORY_KEYS = (
    "criterion", "train_loss", "val_loss", "epochs", "best_val_loss", "nominal_val_loss", "kept_bicycle", "wall_s",
    "val_errors",
)  # fmt: skip
EPISODE_KEYS = ("rmse_x", "rmse_y", "rmse_yaw", "cross_track_rmse", "fallback_fraction", "failed")


def split_report(
    residual,
    cfg: Config,
    data: Transitions,
    val_idx: np.ndarray,
    holdout: Transitions,
    horizon: int,
    branches=(None, None),
) -> dict:
    """Held-out errors, learned vs nominal: one-step per component and the H-step position RMSE
    (``position_rmse_h``), on D_rand's held-out episodes and on the held-out task laps; on these
    also the leak-free one on the plant's ``branches`` off them (``position_rmse_h_branched``:
    under their own realisation; ``…_other``: under another) and the two's ``control_leak``
    (``…_other``; :func:`~controllers.validation.leak_report`)."""
    model, nominal = learned_model(cfg.vehicle, residual, cfg.training.hold), PredictiveModel(cfg.vehicle)
    held = np.zeros(len(data), dtype=bool)
    held[val_idx] = True
    out = {}
    for name, part in (("D_rand", data.select(held & (data.source == RANDOM))), ("D_task", holdout)):
        if len(part):
            out[name] = {
                "transitions": len(part),
                **error_report(model, nominal, part, cfg.vehicle.dt),
                "position_rmse_h": horizon_report(model, nominal, part, horizon),
            }
            own, other = branches if name == "D_task" else (None, None)
            for suffix, leak in (("", leak_report(model, nominal, part, own, horizon)),
                                 ("_other", leak_report(model, nominal, part, other, horizon))):  # fmt: skip
                if leak:
                    out[name] |= {
                        "position_rmse_h": leak["closed_loop"],
                        f"position_rmse_h_branched{suffix}": leak["branched"],
                        f"control_leak{suffix}": leak["leak"],
                    }
            if isinstance(residual, Ensemble):
                out[name]["ensemble"] = disagreement(residual, part)
    return out


@torch.no_grad()
def disagreement(ensemble: Ensemble, part: Transitions) -> dict:
    """How much an ensemble's members disagree on ``part``, per state component and in the
    residual's own units (ẋ_res, or Δx; the car's frame for a body-frame residual): the RMS of their
    standard deviation (``spread_rms``) beside the RMS of their mean (``mean_rms``)."""
    x, u = torch.as_tensor(part.x, dtype=torch.float32), torch.as_tensor(part.u, dtype=torch.float32)
    outs = ensemble.member_outputs(x, u, *data_context(ensemble, part))
    return {
        "members": len(ensemble.members),
        "spread_rms": outs.std(0).pow(2).mean(0).sqrt().tolist(),
        "mean_rms": outs.mean(0).pow(2).mean(0).sqrt().tolist(),
    }


def train(cfg: Config, progress: bool = True):
    """Run the aggregation loop. Returns ``(residual, data, report)``; ``data`` holds the training
    transitions and, as source TASK with episode ids ≥ 20 000, the held-out laps."""
    torch.set_num_threads(cfg.threads)
    start = time.perf_counter()
    world = build_world(cfg)
    path, col = world.path, cfg.collection
    plant = world.plant
    options = resolve_inputs(
        cfg.residual.options, protocol_of(col.protocol).draws_conditions, plant.pose_invariant, plant.offers("measure")
    )
    kind, horizon = cfg.residual.kind, cfg.training.horizon or cfg.mppi.horizon
    say = (lambda msg: print(msg, file=sys.stderr, flush=True)) if progress else (lambda msg: None)
    observer = cfg.observer.on(cfg.path.name) if col.under_observer else None
    trainer = Trainer(cfg.vehicle, cfg.training, seed=cfg.seed, progress=progress, horizon=horizon, observer=observer)
    check_enough(cfg, trainer)  # before anything runs
    say(
        f"collecting D_rand: {col.rand_episodes} episodes × {col.rand_duration:g} s on {cfg.plant.name} "
        f"({col.excitation.mode} excitation, {col.protocol} protocol, {options.inputs} inputs)"
    )
    data = collect_rand(cfg, world)
    check_enough(cfg, trainer, data)  # its episodes may have ended early
    residual = make_residual(kind, options)
    rounds, held_parts, branches, data = aggregate(cfg, residual, trainer, data, path, say)
    holdout = Transitions.concat(held_parts) if held_parts else data.select(np.zeros(len(data), bool))
    acceptance = {}
    if col.accept_laps > 0:
        learned, baseline = lap_controllers(cfg)
        say(f"acceptance: {learned} against {baseline} on {col.accept_laps} held-out lap(s)")
        acceptance = accept(cfg, residual)
        if "observed" in acceptance:
            say(f"acceptance: {observed_name(kind)} against dob-mppi: β × {acceptance['observed']['scale']:g}")
        if "adapted" in acceptance:
            say(f"acceptance: {adapted_name(kind)} against dob-mppi: the head × {acceptance['adapted']['scale']:g}")
    report = {
        "kind": kind,
        "plant": cfg.plant.name,
        "path": path.name,
        "protocol": col.protocol,
        "under_observer": col.under_observer,
        "inputs": options.inputs,
        "horizon": horizon,
        "gate": [float(b) for b in residual.gate],
        "rounds": rounds,
        "acceptance": acceptance,
        "held_out": split_report(residual, cfg, data, trainer.last_val_idx, holdout, horizon, branches),
        "wall_s": time.perf_counter() - start,
    }
    if held_parts:
        data = Transitions.concat([data, holdout])
    return residual, data, report


def check_enough(cfg: Config, trainer: Trainer, data: Transitions | None = None) -> None:
    """Refuse, in plain words, a D_rand too small for the fitter (:meth:`Trainer.shortfall`):
    ``data`` the collected one, or (None) ``collection.rand_episodes`` episodes that all run their
    whole ``rand_duration`` — the most the config can give, checked before anything runs."""
    col, dt = cfg.collection, cfg.vehicle.dt
    early = data is not None
    if data is None:
        n = round(col.rand_duration / dt)
        steps = np.zeros((n + 1, 5)), np.zeros((n, 2)), np.arange(n + 1) * dt
        data = Transitions.concat([Transitions.from_trajectory(*steps, RANDOM, e) for e in range(col.rand_episodes)])
    lack = trainer.shortfall(data)
    if lack:
        why = " (its episodes ended early: off the path or not finite)" if early else ""
        raise UsageError(
            f"D_rand is too small to fit: {len(data)} transition(s) from {col.rand_episodes} episode(s) of "
            f"at most {col.rand_duration:g} s{why}; {lack}: raise collection.rand_duration or collection.rand_episodes"
        )


def collect_rand(cfg: Config, world) -> Transitions:
    """D_rand at ``cfg``'s seed (:func:`~experiments.learning.collect.collect_random`) in the
    protocol's worlds, starts drawn over the task's duration; ``plan`` excitation perturbs nominal MPPI."""
    col = cfg.collection

    def tracker(w, seed):
        return build_controller(NOMINAL, cfg, w, seed=seed)

    return collect_random(
        rand_worlds(cfg, world), cfg.vehicle, col.excitation, col.rand_episodes, col.rand_duration, cfg.duration,
        cfg.seed, tracker=tracker, noise_cov=cfg.mppi.noise_cov,
    )  # fmt: skip


def aggregate(cfg: Config, residual, trainer: Trainer, data: Transitions, path, say) -> tuple:
    """The fit on D_rand and ``collection.rounds`` rounds of (the current model on the task, add
    D_task, refit), each round also adding its held-out laps. Returns each round's entry of the
    report, the held-out laps' transitions, the plant's branches off them (None without) and the
    training data."""
    rounds, held_parts, branch_parts, branches = [], [], [], (None, None)
    for r in range(cfg.collection.rounds + 1):
        entry: dict = {"round": r}
        if r > 0:
            log, task = collect_task(cfg, residual, r)
            data = Transitions.concat([data, task])
            m = episode_metrics(log, path)
            entry["task_episode"] = {k: m[k] for k in EPISODE_KEYS}
            say(
                f"round {r}: {lap_controllers(cfg)[0]} on the task: x {m['rmse_x']:.3f} y {m['rmse_y']:.3f} m, "
                f"fallback {m['fallback_fraction']:.0%}{' FAILED' if m['failed'] else ''}; D = {len(data)} transitions"
            )
        held = collect_held_out(cfg, residual, r, trainer.horizon)
        for lap in held:  # a lap's branch rows count from its first row in the concatenated laps
            branch_parts.append((lap.branches, lap.other_branches, sum(map(len, held_parts))))
            held_parts.append(lap.transitions)
        entry["held_out_laps"] = [{k: episode_metrics(lap.log, path)[k] for k in EPISODE_KEYS} for lap in held]
        holdout = Transitions.concat(held_parts) if held_parts else None
        branches = tuple(_joined(branch_parts, k) for k in (0, 1))
        say(
            f"fit {r}: {cfg.residual.kind} on {len(data)} transitions"
            + (f", {len(holdout)} held out on task laps" if holdout else "")
        )
        judged = judged_branches(cfg, branches)
        history = trainer.fit(residual, data, holdout, judged)
        if judged is not None and judged is branches[1]:
            history["criterion"] += ", under another realisation"
        entry |= {
            "transitions": len(data),
            "task_transitions": int((data.source == TASK).sum()),
            **{k: history[k] for k in HISTORY_KEYS},
        }
        if "gate" in history:
            entry["gate"] = history["gate"]
        rounds.append(entry)
    return rounds, held_parts, branches, data


def judged_branches(cfg: Config, branches: tuple) -> Branches | None:
    """The branches that ``training.validate`` judges on, of (own realisation, another): another's
    under ``branched-other`` where the laps have them (the kinematic plant under the transfer
    protocol: the lap's states carry its δ(t), which a state-dependent model can read only under
    its own), else the own realisation's (the car's stay in the lap's world; in ``car`` δ(t) is off)."""
    own, other = branches
    return other if cfg.training.validate == "branched-other" and other is not None else own


def _joined(parts: list[tuple], k: int) -> Branches | None:
    """The branches ``k`` (0: under each lap's own realisation, 1: under another) of the laps
    ``parts`` (own, other, the lap's first row), joined; None when some lap has none."""
    if not parts or any(p[k] is None for p in parts):
        return None
    return Branches.concat([p[k] for p in parts], [p[2] for p in parts])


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
    ax.set_ylabel("validation (see training.json: criterion)")
    ax.set_title(f"{report['kind']} on {report['plant']} / {report['path']} (dotted: nominal model)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)


def write_training(cfg: Config, out: FilePath, progress: bool = True) -> dict:
    """``train`` into a new directory: model.pt, dataset.npz, training.json (with the machine's
    :func:`~mjx_vehicle.io.numerics`), training.png, config.toml."""
    check_out_dir(out)
    residual, data, report = train(cfg, progress)
    with atomic_dir(out) as tmp:
        (tmp / "config.toml").write_text(dumps(cfg))
        save_checkpoint(
            tmp / "model.pt",
            residual,
            cfg.vehicle,
            cfg.plant.name,
            {"path": report["path"], "transitions": report["rounds"][-1]["transitions"]},
        )
        data.save(tmp / "dataset.npz", {"plant": cfg.plant.name, "path": report["path"], "config": dumps(cfg)})
        (tmp / "training.json").write_text(json_dumps({**report, "environment": numerics()}))
        plot_curves(report, tmp / "training.png")
    return report
