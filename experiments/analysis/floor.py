"""``mjx-vehicle floor STUDY [--baseline dob-mppi] [--split S] [--workers N] [--out FILE.md]
[--set SECTION.KEY=VALUE]… [--seeds S,…]``: the error a study's controller makes with nothing to
mismatch, against the baseline at each condition — how much of the baseline's error any
prediction model could remove.

For every run of ``--baseline`` in the study, this drives its task — the same MPPI (samples,
horizon, cost, bounds), path, speed, start offset, seed and duration — with nominal MPPI on a
plant that its model describes exactly: the kinematic bicycle at its defaults, δ(t) off (the
*exact model*, :func:`floor_config`). That run's error is MPPI's own: its sampling, its horizon,
its cost's trade-offs and the start offset's recovery. A learned model, however good, leaves it
in place, and the car itself adds what no model removes (its steering's lag and rate, its grip,
its hills), so the floor is an optimistic bound: a learned controller is not expected to go
below it. The runs are kept in ``STUDY/floor/``, named by condition, where a study puts its own
(:class:`~experiments.study.vocabulary.Floor`; a second call, or a study's own, is reused), and paired with the
baseline's runs by condition, as the study's comparisons are, over the whole lap and over
``t ≥ S`` (past the start offset's recovery); beside them, the study's own learned ratios against
the same baseline.

``--set SECTION.KEY=VALUE`` (repeatable) and ``--seeds S,…`` ask the same of other settings or
other conditions: both sides are then driven here — the baseline again, with the settings
applied, at each cell's task (at the study's seeds, or at each of ``--seeds``) — into
``STUDY/floor/TAG/`` (TAG hashes the settings and seeds), and the study's learned ratios, made
at its own settings and seeds, are not listed. A question about the controller (does its own
error fall with more samples?) is best asked at choice seeds, none of the study's.

Writes the table to stdout (and ``--out``), its command in its first line.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import shlex
from pathlib import Path as FilePath

import numpy as np

from experiments.analysis.time_split import position_errors, window_rmse
from experiments.configuration.conditions import condition_id
from experiments.configuration.config import Config, dumps, with_setting
from experiments.study.executors import make_executor
from experiments.study.report.comparisons import ERROR, against, comparisons, ratio_text
from experiments.study.summarize import load_study
from experiments.study.units import episode_unit
from experiments.study.vocabulary import FLOOR, Floor, floor_config, floor_name
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_path, atomic_write_text

HEAD = ("Plant", "Scenario", "Path", "Evaluation", "Runs (lost)", "{b} (m)", "Exact model (m)",
        "Exact ÷ {b}", "Exact ÷ {b}, t ≥ S", "Learned ÷ {b} (the study's)")  # fmt: skip


def variant_tag(seeds: list[int] | None, settings: list[str]) -> str:
    """The folder under ``STUDY/floor/`` of a variant's runs: a hash of its seeds and settings."""
    return hashlib.sha256(json.dumps([seeds, list(settings)]).encode()).hexdigest()[:12]


def variant_tasks(runs: dict, seeds: list[int] | None, settings: list[str]) -> dict[str, tuple[Config, dict]]:
    """``name → (baseline config, record)``: each baseline run's task with ``settings`` applied,
    or, given ``seeds``, each cell's task (its first run's) at each seed, named ``NAME_seedSEED``."""
    if seeds is None:
        picked = {n: (n, ep.config) for n, ep in runs.items()}
    else:
        first: dict = {}
        for n, ep in sorted(runs.items()):
            first.setdefault(_cell(ep.record()), (n, ep.config))
        picked = {f"{n}_seed{s}": (n, dataclasses.replace(cfg, seed=s)) for n, cfg in first.values() for s in seeds}
    tasks = {}
    for name, (run, cfg) in picked.items():
        for text in settings:
            cfg = with_setting(cfg, text)
        record = runs[run].record()
        tasks[name] = cfg, {**record, "seed": cfg.seed, "condition": condition_id(cfg)}
    return tasks


def _drive(folder: FilePath, units: dict[str, tuple[Config, dict]], workers: int) -> None:
    """Run each ``name → (config, record)`` not yet in ``folder`` (``NAME.npz``, then
    ``NAME.json``, which marks it done)."""
    todo = [n for n in units if not (folder / f"{n}.json").is_file()]
    pool = make_executor("local", max(1, min(workers, len(todo))))
    try:
        jobs = [(n, pool.submit(episode_unit, dumps(units[n][0]), None, units[n][1])) for n in todo]
        for name, job in jobs:
            files = job.result()
            if "error.json" in files:
                raise UsageError(f"the floor's run {name} failed: {json.loads(files['error.json'])['error']}")
            with atomic_path(folder / f"{name}.npz") as tmp:
                tmp.write_bytes(files["episode.npz"])
            with atomic_path(folder / f"{name}.json") as tmp:  # last: marks the run done
                tmp.write_bytes(files["metrics.json"])
    finally:
        pool.shutdown()


def floor_runs(
    root: FilePath, baseline: str, workers: int = 1, seeds: list[int] | None = None, settings: list[str] = ()
) -> tuple[dict, dict, list[dict], dict]:
    """``(baseline's runs, exact-model runs, the study's records, logs)``: the study's finished
    runs of ``baseline`` by episode name (for a variant, its tasks driven again here), the
    exact-model run of each by the same name (run into ``root/floor/`` where not there yet), all
    the study's finished records (none for a variant), and each name's two episode logs."""
    _, plan_, store, _ = load_study(root)
    finished = {n: m for n, m in ((n, store.metrics(n)) for n in plan_.episodes) if m is not None}  # each read once
    runs = {n: ep for n, ep in plan_.episodes.items() if ep.controller == baseline and n in finished}
    if not runs:
        raise UsageError(f"{root} has no finished run of {baseline!r}")
    if seeds is None and not settings:  # the study's own floor runs, where it made them (or made here)
        names = {n: floor_name(ep) for n, ep in runs.items()}
        folder = root / "floor"
        folder.mkdir(parents=True, exist_ok=True)
        _drive(folder, {names[n]: (Floor(ep).config, Floor(ep).record()) for n, ep in runs.items()}, workers)
        floors = {n: json.loads((folder / f"{names[n]}.json").read_text()) for n in runs}
        logs = {n: (root / "episodes" / f"{n}.npz", folder / f"{names[n]}.npz") for n in runs}
        return {n: finished[n] for n in runs}, floors, list(finished.values()), logs
    folder = root / "floor" / variant_tag(seeds, settings)
    tasks = variant_tasks(runs, seeds, settings)
    units = {n: (floor_config(cfg), {**rec, "controller": FLOOR}) for n, (cfg, rec) in tasks.items()}
    units.update({f"{n}.baseline": task for n, task in tasks.items()})
    folder.mkdir(parents=True, exist_ok=True)
    _drive(folder, units, workers)
    floors = {n: json.loads((folder / f"{n}.json").read_text()) for n in tasks}
    base = {n: json.loads((folder / f"{n}.baseline.json").read_text()) for n in tasks}
    return base, floors, [], {n: (folder / f"{n}.baseline.npz", folder / f"{n}.npz") for n in tasks}


def floor_comparisons(
    root: FilePath,
    baseline: str,
    split: float,
    workers: int = 1,
    seeds: list[int] | None = None,
    settings: list[str] = (),
) -> list[dict]:
    """One entry per cell of ``baseline`` (plant, scenario, path, evaluation): the exact model's
    paired comparison with it over the whole lap (``whole``) and over ``t ≥ split`` (``after``),
    the two sides' mean RMSE over the kept pairs (``baseline_m``, ``floor_m``), and the study's
    learned comparisons against ``baseline`` on that plant, scenario and path (``learned``; none
    for a variant)."""
    base, floors, every, logs = floor_runs(root, baseline, workers, seeds, settings)
    subject, baselines = (lambda r: r["controller"] == FLOOR), (lambda c: c == baseline)

    def windowed(start: float, stop: float) -> list[dict]:
        return [
            {**r, ERROR: window_rmse(position_errors(logs[n][side]), start, stop)}
            for side, runs in enumerate((base, floors)) for n, r in runs.items()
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


def table(entries: list[dict], split: float, baseline: str, command: str, variant: bool = False) -> str:
    head = [h.format(b=baseline).replace("S", f"{split:g} s") if "t ≥" in h else h.format(b=baseline) for h in HEAD]
    lines = [
        f"Written by `{command}`. The exact model: nominal MPPI at each {baseline} run's task and condition",
        "on the kinematic bicycle at its defaults with δ(t) off (what MPPI's own error is); paired ratios",
        "of mean position RMSE with 95% intervals, lost runs apart, as in the study's comparisons.",
        *(
            [
                f"Both sides driven here, {baseline} again, with the command's settings and seeds (the study's",
                "learned ratios, made at its own, are not listed).",
            ]
            if variant
            else []
        ),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for e in entries:
        metres = ["—" if e[k] is None else f"{e[k]:.3f}" for k in ("baseline_m", "floor_m")]
        theirs = f"; {baseline} lost {e['baseline_lost']}" if e["baseline_lost"] else ""
        runs = f"{e['pairs']} ({e['lost']}{theirs})"
        cells = [*_cell(e), runs, *metres, ratio_text(e["whole"]), ratio_text(e["after"])]
        cells.append("; ".join(_learned(c) for c in e["learned"]) or "—")
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=FilePath, help="a study directory (its config.toml and episodes/)")
    p.add_argument("--baseline", default="dob-mppi", help="the controller whose runs are floored (default dob-mppi)")
    p.add_argument("--split", type=float, default=5.0, help="the later window starts here (s; default 5)")
    p.add_argument("--workers", type=int, default=1, help="exact-model runs at once (default 1)")
    p.add_argument("--out", type=FilePath, help="also write the table to this file")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="drive both sides again with this setting (repeatable; e.g. mppi.num_samples=4000)",
    )
    p.add_argument("--seeds", help="drive each cell's task at these seeds instead (comma-separated; choice seeds, "
                   "none of the study's, for a question about the controller)")  # fmt: skip


def parse_seeds(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise UsageError(f"--seeds expects comma-separated integers, got {text!r}") from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds must be distinct seeds ≥ 0, got {text!r}")
    return seeds


def command(args) -> int:
    if not (math.isfinite(args.split) and args.split > 0):
        raise UsageError(f"--split must be a time > 0 (s), got {args.split}")
    if args.workers < 1:
        raise UsageError(f"--workers must be ≥ 1, got {args.workers}")
    seeds = parse_seeds(args.seeds)
    entries = floor_comparisons(args.study, args.baseline, args.split, args.workers, seeds, args.set)
    variant = seeds is not None or bool(args.set)
    text = table(entries, args.split, args.baseline, shlex.join(["mjx-vehicle", *args.argv]), variant)
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
