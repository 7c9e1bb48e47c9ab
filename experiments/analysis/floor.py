"""``mjx-vehicle floor STUDY [--baseline dob-mppi] [--split S] [--workers N] [--out FILE.md]``: the
error a study's controller makes with nothing to mismatch, against the baseline at each condition
— how much of the baseline's error any prediction model could remove.

For every run of ``--baseline`` in the study, this drives its task — the same MPPI (samples,
horizon, cost, bounds), path, speed, start offset, seed and duration — with nominal MPPI on a
plant that its model describes exactly: the kinematic bicycle at its defaults, δ(t) off (the
*exact model*, :func:`floor_config`). That run's error is MPPI's own: its sampling, its horizon,
its cost's trade-offs and the start offset's recovery. A learned model, however good, leaves it
in place, and the car itself adds what no model removes (its steering's lag and rate, its grip,
its hills), so the floor is an optimistic bound: a learned controller is not expected to go
below it. The runs are kept in ``STUDY/floor/`` (a second call reuses them) and paired with the
baseline's runs by condition, as the study's comparisons are, over the whole lap and over
``t ≥ S`` (past the start offset's recovery); beside them, the study's own learned ratios against
the same baseline.

Writes the table to stdout (and ``--out``), its command in its first line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
from pathlib import Path as FilePath

import numpy as np

from controllers.registry import NOMINAL
from experiments.analysis.time_split import position_errors, window_rmse
from experiments.configuration.config import Config, PlantConfig, dumps
from experiments.study.executors import make_executor
from experiments.study.report.comparisons import ERROR, against, comparisons, ratio_text
from experiments.study.summarize import load_study
from experiments.study.units import episode_unit
from experiments.study.vocabulary import with_controller
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_path, atomic_write_text

FLOOR = "exact-model"
"""The floor's runs' controller label: nominal MPPI on the exact model."""

HEAD = ("Plant", "Scenario", "Path", "Evaluation", "Runs (lost)", "{b} (m)", "Exact model (m)",
        "Exact ÷ {b}", "Exact ÷ {b}, t ≥ S", "Learned ÷ {b} (the study's)")  # fmt: skip


def floor_config(cfg: Config) -> Config:
    """An episode's task on the exact model: nominal MPPI (the episode's ``[mppi]``, cost and
    vehicle), its path, condition, seed and duration, on the kinematic plant at its defaults
    with δ(t) off."""
    exact = with_controller(cfg, NOMINAL)
    return dataclasses.replace(
        exact, plant=PlantConfig(), disturbance=dataclasses.replace(cfg.disturbance, enabled=False)
    )


def floor_runs(root: FilePath, baseline: str, workers: int = 1) -> tuple[dict, dict, list[dict]]:
    """``(baseline's runs, exact-model runs, every record)``: the study's finished runs of
    ``baseline`` by episode name, the exact-model run at each one's condition by the same name
    (run here into ``root/floor/`` where not there yet), and all the study's finished records."""
    _, plan_, store, _ = load_study(root)
    runs = {n: ep for n, ep in plan_.episodes.items() if ep.controller == baseline and store.metrics(n) is not None}
    if not runs:
        raise UsageError(f"{root} has no finished run of {baseline!r}")
    folder = root / "floor"
    folder.mkdir(exist_ok=True)
    todo = [n for n in runs if not (folder / f"{n}.json").is_file()]
    pool = make_executor("local", max(1, min(workers, len(todo))))
    try:
        jobs = [
            (n, pool.submit(episode_unit, dumps(floor_config(runs[n].config)), None,
                            {**runs[n].record(), "controller": FLOOR}))
            for n in todo
        ]  # fmt: skip
        for name, job in jobs:
            files = job.result()
            if "error.json" in files:
                raise UsageError(f"the exact-model run of {name} failed: {json.loads(files['error.json'])['error']}")
            with atomic_path(folder / f"{name}.npz") as tmp:
                tmp.write_bytes(files["episode.npz"])
            with atomic_path(folder / f"{name}.json") as tmp:  # last: marks the run done
                tmp.write_bytes(files["metrics.json"])
    finally:
        pool.shutdown()
    floors = {n: json.loads((folder / f"{n}.json").read_text()) for n in runs}
    every = [m for m in (store.metrics(n) for n in plan_.episodes) if m is not None]
    return {n: store.metrics(n) for n in runs}, floors, every


def floor_comparisons(root: FilePath, baseline: str, split: float, workers: int = 1) -> list[dict]:
    """One entry per cell of ``baseline`` (plant, scenario, path, evaluation): the exact model's
    paired comparison with it over the whole lap (``whole``) and over ``t ≥ split`` (``after``),
    the two sides' mean RMSE over the kept pairs (``baseline_m``, ``floor_m``), and the study's
    learned comparisons against ``baseline`` on that plant, scenario and path (``learned``)."""
    base, floors, every = floor_runs(root, baseline, workers)
    subject, baselines = (lambda r: r["controller"] == FLOOR), (lambda c: c == baseline)

    def windowed(start: float, stop: float) -> list[dict]:
        logs = [(base, "episodes"), (floors, "floor")]
        return [
            {**r, ERROR: window_rmse(position_errors(root / where / f"{n}.npz"), start, stop)}
            for runs, where in logs for n, r in runs.items()
        ]  # fmt: skip

    records = [*base.values(), *floors.values()]
    after = {_cell(c): c for c in against(windowed(split, math.inf), subject, baselines)}
    learned = [c for c in comparisons(every) if c["baseline"] == baseline]
    entries = []
    for c in against(records, subject, baselines):
        kept = [(floors[n][ERROR], b[ERROR]) for n, b in base.items()
                if _cell(b) == _cell(c) and not (b["lost"] or floors[n]["lost"])]  # fmt: skip
        entries.append({
            **c, "whole": c, "after": after.get(_cell(c)),
            "floor_m": float(np.mean([f for f, _ in kept])) if kept else None,
            "baseline_m": float(np.mean([b for _, b in kept])) if kept else None,
            "learned": [lc for lc in learned if (lc["plant"], lc["scenario"], lc["path"]) == _cell(c)[:3]],
        })  # fmt: skip
    return entries


def _cell(c: dict) -> tuple:
    return c["plant"], c["scenario"], c["path"], c["evaluation"]


def _learned(c: dict) -> str:
    model = f" (from {c['trained_on']})" if c["trained_on"] and c["trained_on"] != c["path"] else ""
    return f"{c['controller']}{model} {ratio_text(c)}"


def table(entries: list[dict], split: float, baseline: str, command: str) -> str:
    head = [h.format(b=baseline).replace("S", f"{split:g} s") if "t ≥" in h else h.format(b=baseline) for h in HEAD]
    lines = [
        f"Written by `{command}`. The exact model: nominal MPPI at each {baseline} run's task and condition",
        "on the kinematic bicycle at its defaults with δ(t) off (what MPPI's own error is); paired ratios",
        "of mean position RMSE with 95% intervals, lost runs apart, as in the study's comparisons.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for e in entries:
        metres = ["—" if e[k] is None else f"{e[k]:.3f}" for k in ("baseline_m", "floor_m")]
        cells = [*_cell(e), f"{e['pairs']} ({e['lost']})", *metres, ratio_text(e["whole"]), ratio_text(e["after"])]
        cells.append("; ".join(_learned(c) for c in e["learned"]) or "—")
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=FilePath, help="a study directory (its config.toml and episodes/)")
    p.add_argument("--baseline", default="dob-mppi", help="the controller whose runs are floored (default dob-mppi)")
    p.add_argument("--split", type=float, default=5.0, help="the later window starts here (s; default 5)")
    p.add_argument("--workers", type=int, default=1, help="exact-model runs at once (default 1)")
    p.add_argument("--out", type=FilePath, help="also write the table to this file")


def command(args) -> int:
    if not (math.isfinite(args.split) and args.split > 0):
        raise UsageError(f"--split must be a time > 0 (s), got {args.split}")
    if args.workers < 1:
        raise UsageError(f"--workers must be ≥ 1, got {args.workers}")
    entries = floor_comparisons(args.study, args.baseline, args.split, args.workers)
    text = table(entries, args.split, args.baseline, shlex.join(["mjx-vehicle", *args.argv]))
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
