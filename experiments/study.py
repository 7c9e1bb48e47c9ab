"""``mjx-vehicle study``: every controller on every path (and plant) over several seeds.

Layout of the study directory::

    config.toml            the resolved config (a resumed study must match it)
    episodes/NAME.npz      one EpisodeLog per (plant, path, controller, seed)
    episodes/NAME.json     its metrics — written last, so its presence marks the episode done
    tables/table2.csv|md   Table II layout plus cross-track error: mean ± std over seeds
    figures/trajectories_PLANT_PATH.png
    summary.json           every episode's metrics and the aggregated table

An interrupted study resumes: finished episodes are skipped. Every file is written atomically.
"""

from __future__ import annotations

import concurrent.futures as futures
import dataclasses
import json
import multiprocessing
import sys
import time
from pathlib import Path as FilePath

import numpy as np

from controllers.registry import CONTROLLERS
from experiments.config import Config, dumps, loads
from experiments.runner import build_parts, build_path, run_config
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_path, atomic_write_text, json_dumps
from mjx_vehicle.plants import PLANTS

TABLE_METRICS = (
    ("rmse_x", "X error (m)"),
    ("rmse_y", "Y error (m)"),
    ("rmse_yaw", "Yaw error (rad)"),
    ("cross_track_rmse", "Cross-track RMSE (m)"),
    ("cross_track_max", "Cross-track max (m)"),
    ("steer_rate_std", "Steer-rate std (rad/s)"),
    ("accel_rate_std", "Accel-rate std (m/s³)"),
)


def episode_name(plant: str, path: str, controller: str, seed: int) -> str:
    """The one spelling of an episode's name in a study directory (``episodes/NAME.npz``)."""
    return f"{plant}_{path}_{controller}_s{seed}"


def applies(controller: str, plant: str) -> bool:
    """Whether ``controller`` can drive ``plant`` (what its registration ``requires`` the plant offers)."""
    return all(PLANTS.get(plant).offers(r) for r in CONTROLLERS.entry(controller).requires)


def seeds_of(cfg: Config, controller: str) -> tuple[int, ...]:
    """The seeds a controller runs: ``study.reduced_seeds`` for the expensive ones in ``study.reduced``."""
    return cfg.study.reduced_seeds if controller in cfg.study.reduced else cfg.study.seeds


def default_plant_configs(cfg: Config) -> dict[str, Config]:
    """Each plant's episode config when none was resolved for it: ``cfg`` with that plant switched in
    (the options both plants share keep their values)."""
    return {plant: dataclasses.replace(cfg, plant=cfg.plant.switch(plant)) for plant in cfg.study.plants}


def episode_configs(cfg: Config, plant_configs: dict[str, Config] | None = None) -> dict[str, Config]:
    """Name → config of each episode the study runs: every plant (with its own resolved config, its
    default scenario included) × path × applicable controller × seed."""
    plant_configs = plant_configs or default_plant_configs(cfg)
    out = {}
    for plant in cfg.study.plants:
        base = plant_configs[plant]
        for path in cfg.study.paths:
            for controller in (c for c in cfg.study.controllers if applies(c, plant)):
                for seed in seeds_of(cfg, controller):
                    out[episode_name(plant, path, controller, seed)] = dataclasses.replace(
                        base,
                        seed=seed,
                        path=dataclasses.replace(base.path, name=path, file=""),
                        controller=base.controller.switch(controller),
                    )
    return out


def _run_one(name: str, cfg_text: str, episodes_dir: str) -> tuple[str, dict]:
    cfg = loads(cfg_text)
    log, metrics = run_config(cfg)
    folder = FilePath(episodes_dir)
    with atomic_path(folder / f"{name}.npz") as tmp:
        log.save(tmp)
    atomic_write_text(folder / f"{name}.json", json_dumps(metrics))
    return name, metrics


def aggregate(cfg: Config, metrics: dict[str, dict]) -> list[dict]:
    """Rows (plant, path, controller) with mean and std over seeds of each table metric."""
    rows = []
    for plant in cfg.study.plants:
        for path in cfg.study.paths:
            for controller in (c for c in cfg.study.controllers if applies(c, plant)):
                runs = [metrics[episode_name(plant, path, controller, s)] for s in seeds_of(cfg, controller)]
                row = {
                    "plant": plant,
                    "path": path,
                    "controller": controller,
                    "seeds": len(runs),
                    "failed": sum(bool(r["failed"]) for r in runs),
                }
                for key, _ in TABLE_METRICS:
                    values = np.array([np.nan if r[key] is None else r[key] for r in runs], dtype=float)
                    row[key] = {"mean": float(np.nanmean(values)), "std": float(np.nanstd(values))}
                rows.append(row)
    return rows


def table_markdown(rows: list[dict]) -> str:
    head = ["Plant", "Trajectory", "Method", *[label for _, label in TABLE_METRICS], "Failed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["plant"], r["path"], r["controller"]]
        cells += [f"{r[k]['mean']:.3f} ± {r[k]['std']:.3f}" for k, _ in TABLE_METRICS]
        cells.append(f"{r['failed']}/{r['seeds']}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_csv(rows: list[dict]) -> str:
    head = ["plant", "path", "controller", "seeds", "failed"]
    for key, _ in TABLE_METRICS:
        head += [f"{key}_mean", f"{key}_std"]
    lines = [",".join(head)]
    for r in rows:
        cells = [r["plant"], r["path"], r["controller"], str(r["seeds"]), str(r["failed"])]
        for key, _ in TABLE_METRICS:
            cells += [f"{r[key]['mean']:.6g}", f"{r[key]['std']:.6g}"]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def _prepare(cfg: Config, plant_configs: dict[str, Config], out: FilePath) -> None:
    """Create the study directory, or check that the one there holds this very study. The resolved
    config is ``config.toml``; each plant's resolved episode config (its default scenario included)
    is ``configs/PLANT.toml``."""
    texts = {FilePath("config.toml"): dumps(cfg)}
    texts.update({FilePath("configs") / f"{p}.toml": dumps(c) for p, c in plant_configs.items()})
    saved = out / "config.toml"
    if saved.exists():
        if any(not (out / f).is_file() or (out / f).read_text() != text for f, text in texts.items()):
            raise UsageError(
                f"{out} holds a study with a different config; resume with the same options or use a new --out"
            )
    elif out.exists() and any(out.iterdir()):
        raise UsageError(f"--out {out} exists, is not empty and holds no study; choose a new directory")
    for sub in ("episodes", "tables", "figures", "configs"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for f, text in sorted(texts.items(), key=lambda item: item[0].name == "config.toml"):  # config.toml last
        if not (out / f).exists():
            atomic_write_text(out / f, text)


def run_study(cfg: Config, out: FilePath, workers: int = 1, plant_configs: dict[str, Config] | None = None) -> dict:
    """Run (or resume) the study of ``cfg`` in ``out``; ``plant_configs`` are the per-plant resolved
    configs (``load_config(..., plant=P)``: each plant's default scenario beneath the user's keys)."""
    out = FilePath(out)
    plant_configs = plant_configs or default_plant_configs(cfg)
    configs = episode_configs(cfg, plant_configs)
    for episode_cfg in configs.values():  # validate every part before anything runs or is written
        build_parts(episode_cfg)
    _prepare(cfg, plant_configs, out)
    episodes = out / "episodes"
    metrics: dict[str, dict] = {}
    todo = []
    for name in configs:
        done = episodes / f"{name}.json"
        if done.exists() and (episodes / f"{name}.npz").exists():
            metrics[name] = json.loads(done.read_text())
        else:
            todo.append(name)
    total, start = len(configs), time.perf_counter()
    if len(metrics):
        print(f"resuming: {len(metrics)}/{total} episodes already done", file=sys.stderr)

    def report(name: str, m: dict) -> None:
        metrics[name] = m
        flag = " FAILED" if m["failed"] else ""
        print(
            f"[{len(metrics)}/{total}] {name}: x {m['rmse_x']:.3f} y {m['rmse_y']:.3f} yaw {m['rmse_yaw']:.3f}"
            f"{flag} ({time.perf_counter() - start:.0f} s)",
            file=sys.stderr,
            flush=True,
        )

    if workers == 1:
        for name in todo:
            report(*_run_one(name, dumps(configs[name]), str(episodes)))
    else:
        ctx = multiprocessing.get_context("spawn")  # no fork after torch has started its threads
        with futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            jobs = [pool.submit(_run_one, name, dumps(configs[name]), str(episodes)) for name in todo]
            for job in futures.as_completed(jobs):
                report(*job.result())

    rows = aggregate(cfg, metrics)
    atomic_write_text(out / "tables" / "table2.md", table_markdown(rows))
    atomic_write_text(out / "tables" / "table2.csv", table_csv(rows))
    _figures(cfg, plant_configs, out)
    summary = {"episodes": {k: metrics[k] for k in configs}, "table": rows}
    atomic_write_text(out / "summary.json", json_dumps(summary))
    print(table_markdown(rows))
    return summary


def _figures(cfg: Config, plant_configs: dict[str, Config], out: FilePath) -> None:
    from mjx_vehicle.plotting import plot_trajectory

    seed = cfg.study.seeds[0]
    for plant in cfg.study.plants:
        base = plant_configs[plant]
        for path_name in cfg.study.paths:
            path = build_path(dataclasses.replace(base, path=dataclasses.replace(base.path, name=path_name, file="")))
            logs = {}
            for c in (c for c in cfg.study.controllers if applies(c, plant)):
                first = seeds_of(cfg, c)[0]
                logs[c] = EpisodeLog.load(out / "episodes" / f"{episode_name(plant, path_name, c, first)}.npz")
            with atomic_path(out / "figures" / f"trajectories_{plant}_{path_name}.png") as tmp:
                plot_trajectory(logs, path, tmp, title=f"{path_name} on {plant} (seed {seed})")
