"""``mjx-vehicle time-split STUDY [--split S] [--baseline NAME] [--out FILE.md]``: when in a lap a
controller gains or loses against a baseline — the study's paired ratios, over the first S seconds
of each lap and over the rest.

An observer needs its first seconds to settle (it starts at zero drift, and the car at a drawn
start offset), while a learned model predicts from the first step: a learned controller can win a
lap on its start alone and lose the rest of it. For every comparison a study makes against
``--baseline`` (``summary.json``'s ``comparisons``: the same cells, pairs, lost runs and bootstrap
as the report), this recomputes the ratio with each run's position RMSE taken over ``t < S`` and
over ``t ≥ S`` (from its ``episodes/NAME.npz``), beside the whole lap's. A run lost anywhere stays
lost in both windows: the windows split the error, never the verdict on a lost run.

Writes the table to stdout (and ``--out``), its command in its first line.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
from pathlib import Path as FilePath

import numpy as np

from experiments.study.report.comparisons import ERROR, baseline_lost_most, comparisons
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text

WINDOWS = ("whole", "before", "after")
HEAD = ("Plant", "Scenario", "Path", "Evaluation", "Controller", "Runs (lost)", "Whole lap", "t < S", "t ≥ S")


def position_errors(log_file: FilePath) -> tuple[np.ndarray, np.ndarray]:
    """``(t, e)``: an episode log's times and position errors (m) against the reference."""
    try:
        with np.load(log_file, allow_pickle=False) as d:
            t, state, reference = d["t"], d["state"], d["reference"]
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f"cannot read {log_file} as an episode log ({exc})") from None
    return t, np.hypot(state[:, 0] - reference[:, 0], state[:, 1] - reference[:, 1])


def window_rmse(errors: tuple[np.ndarray, np.ndarray], start: float, stop: float) -> float:
    """The position RMSE (m) of :func:`position_errors` ``(t, e)`` over the points with
    ``start ≤ t < stop`` (NaN where there are none: a lap lost before ``start``)."""
    t, e = errors
    keep = (t >= start) & (t < stop)
    return float(np.sqrt(np.mean(e[keep] ** 2))) if keep.any() else math.nan


def records(study: FilePath) -> dict[str, dict]:
    """Episode name → its record (``episodes/NAME.json``), for every episode that has its log."""
    folder = study / "episodes"
    if not folder.is_dir():
        raise UsageError(f"{study} is not a study directory (no episodes/)")
    found = {}
    for file in sorted(folder.glob("*.json")):
        if file.with_suffix(".npz").is_file():
            try:
                found[file.stem] = json.loads(file.read_text())
            except (OSError, ValueError) as exc:
                raise UsageError(f"cannot read {file} as an episode record ({exc})") from None
    if not found:
        raise UsageError(f"{folder} holds no episode with its log")
    return found


def split_comparisons(study: FilePath, split: float, baseline: str) -> list[dict]:
    """Each comparison against ``baseline`` (as :func:`comparisons` makes it) with its ratio and
    interval per window: ``whole``, ``before`` (``t < split``) and ``after``."""
    runs = records(study)
    errors = {name: position_errors(study / "episodes" / f"{name}.npz") for name in runs}  # each log read once
    bounds = {"whole": (-math.inf, math.inf), "before": (-math.inf, split), "after": (split, math.inf)}
    per_window = {}
    for window, (start, stop) in bounds.items():
        windowed = [{**r, ERROR: window_rmse(errors[name], start, stop)} for name, r in runs.items()]
        per_window[window] = [c for c in comparisons(windowed) if c["baseline"] == baseline]
    keyed = {w: {_cell(c): c for c in cs} for w, cs in per_window.items()}
    return [{**c, **{w: keyed[w][_cell(c)] for w in WINDOWS}} for c in per_window["whole"]]


def _cell(c: dict) -> tuple:
    return tuple(c[k] for k in ("plant", "scenario", "path", "evaluation", "controller", "trained_on", "model"))


def _ratio(c: dict) -> str:
    if baseline_lost_most(c):
        return f"baseline lost {c['baseline_lost']}/{c['conditions']}"
    return "—" if c["ratio"] is None else f"{c['ratio']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}]"


def table(entries: list[dict], split: float, baseline: str, command: str) -> str:
    head = [h.replace("S", f"{split:g} s") if h.startswith("t ") else h for h in HEAD]
    lines = [
        f"Written by `{command}`. Paired ratios of mean position RMSE against `{baseline}`, 95% intervals;",
        "lost runs counted apart, as in the study's comparisons.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for e in entries:
        cells = [e["plant"], e["scenario"], e["path"], e["evaluation"], e["controller"], f"{e['pairs']} ({e['lost']})"]
        cells += [_ratio(e[w]) for w in WINDOWS]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=FilePath, help="a study directory (its episodes/)")
    p.add_argument("--split", type=float, default=5.0, help="where the lap is split (s; default 5)")
    p.add_argument("--baseline", default="dob-mppi", help="the controller compared with (default dob-mppi)")
    p.add_argument("--out", type=FilePath, help="also write the table to this file")


def command(args) -> int:
    if not (math.isfinite(args.split) and args.split > 0):
        raise UsageError(f"--split must be a time > 0 (s), got {args.split}")
    entries = split_comparisons(args.study, args.split, args.baseline)
    if not entries:
        raise UsageError(f"{args.study} has no comparison against {args.baseline!r}")
    text = table(entries, args.split, args.baseline, shlex.join(["mjx-vehicle", *args.argv]))
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
