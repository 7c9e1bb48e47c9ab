"""``mjx-vehicle anatomy STUDY [--split S] [--controllers A,B,…] [--out FILE.md]``: what a
study's position errors are made of, per cell and controller — the floor's runs (the exact model,
:class:`~experiments.study.vocabulary.Floor`) beside the study's own.

Past ``t ≥ S`` (the start offset's recovery done), each lap's position error against the
reference is split into its component along the reference's heading (ahead of it or behind: a
speed error) and across it (beside the path: a steering error), as an RMS each, with the mean of
the along-track part (a steady lag or lead shows there, an oscillation does not). Beside them:
the share of the lap's squared error made before ``S`` (the start offset's recovery) and the share
of control steps at a bound of each control channel (a task the controls cannot follow). Means
over the runs not lost; lost runs counted apart. Read from the logs alone; it chooses nothing.

Writes the table to stdout (and ``--out``), its command in its first line.
"""

from __future__ import annotations

import argparse
import math
import shlex
from pathlib import Path as FilePath

import numpy as np

from experiments.study.store import RUNS
from experiments.study.summarize import load_study
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text

MEASURES = ("rmse", "along", "along_mean", "across", "early", "bound_a", "bound_b")
HEAD = ("Plant", "Scenario", "Path", "Evaluation", "Controller", "Runs (lost)", "Position RMSE (m)",
        "t ≥ {S}: along (m)", "t ≥ {S}: along, mean (m)", "t ≥ {S}: across (m)", "Share of the lap's MSE before {S}",
        "Steps at a bound (a / δ̇)")  # fmt: skip


def lap_anatomy(log_file: FilePath, u_min, u_max, split: float) -> dict[str, float]:
    """One lap's :data:`MEASURES` (m, or shares): its position RMSE, the along- and cross-track
    RMS past ``split`` and the along-track mean there, the share of its squared error before
    ``split``, and the share of its control steps at a bound, per channel."""
    try:
        with np.load(log_file, allow_pickle=False) as d:
            t, state, ref, u = d["t"], d["state"], d["reference"], d["control"]
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f"cannot read {log_file} as an episode log ({exc})") from None
    ex, ey, heading = state[:, 0] - ref[:, 0], state[:, 1] - ref[:, 1], ref[:, 2]
    along = ex * np.cos(heading) + ey * np.sin(heading)
    across = -ex * np.sin(heading) + ey * np.cos(heading)
    squared, late = along**2 + across**2, t >= split
    lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
    tol = 1e-3 * (hi - lo)
    at = ((u <= lo + tol) | (u >= hi - tol)).mean(0) if len(u) else np.zeros(2)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2))) if x.size else math.nan

    return {
        "rmse": float(np.sqrt(squared.mean())),
        "along": rms(along[late]),
        "along_mean": float(along[late].mean()) if late.any() else math.nan,
        "across": rms(across[late]),
        "early": float(squared[~late].sum() / squared.sum()) if squared.sum() > 0 else math.nan,
        "bound_a": float(at[0]),
        "bound_b": float(at[1]),
    }


def anatomy(root: FilePath, split: float, controllers: list[str] | None = None) -> list[dict]:
    """One entry per cell (plant, scenario, path, evaluation, controller, model's path) of the
    study's finished runs and floor runs (``controllers``: only these, ``exact-model`` for the
    floor): ``runs``, ``lost`` and the mean of each of :data:`MEASURES` over the runs not lost."""
    _, plan_, store, _ = load_study(root)
    units = [("episode", n, ep) for n, ep in plan_.episodes.items()]
    units += [("floor", n, f) for n, f in plan_.floors.items()]
    cells: dict[tuple, dict] = {}
    for kind, name, unit in units:
        record = store.metrics(name, kind)
        if record is None or (controllers is not None and record["controller"] not in controllers):
            continue
        key = tuple(record[k] for k in ("plant", "scenario", "path", "evaluation", "controller", "trained_on"))
        cell = cells.setdefault(key, {"runs": 0, "lost": 0, "laps": []})
        cell["runs"] += 1
        if record["lost"]:
            cell["lost"] += 1
            continue
        vehicle = unit.config.vehicle
        cell["laps"].append(lap_anatomy(root / RUNS[kind] / f"{name}.npz", vehicle.u_min, vehicle.u_max, split))
    if not cells:
        raise UsageError(f"{root} has no finished run" + (f" of {', '.join(controllers)}" if controllers else ""))
    entries = []
    for key, cell in cells.items():
        means = {m: float(np.mean([lap[m] for lap in cell["laps"]])) if cell["laps"] else None for m in MEASURES}
        head = dict(zip(("plant", "scenario", "path", "evaluation", "controller", "trained_on"), key, strict=True))
        entries.append({**head, "runs": cell["runs"], "lost": cell["lost"], **means})
    return entries


def _number(x: float | None, digits: int = 3) -> str:
    return "—" if x is None or math.isnan(x) else f"{x:.{digits}f}"


def _share(x: float | None) -> str:
    return "—" if x is None or math.isnan(x) else f"{x:.0%}"


def table(entries: list[dict], split: float, command: str) -> str:
    head = [h.format(S=f"{split:g} s") for h in HEAD]
    lines = [
        f"Written by `{command}`. Past {split:g} s each lap's position error split along the reference's",
        "heading (a speed error) and across it (a steering error); means over the runs not lost. The",
        "exact model (`exact-model`) is the study's floor: nominal MPPI on a plant its model describes exactly.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for e in entries:
        controller = e["controller"] + (f" ({e['trained_on']}'s)" if e["trained_on"] not in ("", e["path"]) else "")
        cells = [e["plant"], e["scenario"], e["path"], e["evaluation"], controller, f"{e['runs']} ({e['lost']})"]
        cells += [_number(e[m]) for m in ("rmse", "along", "along_mean", "across")]
        cells += [_share(e["early"]), f"{_share(e['bound_a'])} / {_share(e['bound_b'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=FilePath, help="a study directory (its episodes/ and floor/)")
    p.add_argument("--split", type=float, default=5.0, help="the later window starts here (s; default 5)")
    p.add_argument("--controllers", help="only these controllers (comma-separated; exact-model: the floor)")
    p.add_argument("--out", type=FilePath, help="also write the table to this file")


def command(args) -> int:
    if not (math.isfinite(args.split) and args.split > 0):
        raise UsageError(f"--split must be a time > 0 (s), got {args.split}")
    controllers = None if args.controllers is None else [c for c in args.controllers.split(",") if c]
    if controllers is not None and not controllers:
        raise UsageError("--controllers names no controller")
    entries = anatomy(args.study, args.split, controllers)
    text = table(entries, args.split, shlex.join(["mjx-vehicle", *args.argv]))
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
