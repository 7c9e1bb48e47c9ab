"""``mjx-vehicle compare-studies A B [--out FILE.md]``: two runs of one study (two study or
published folders, each with its ``summary.json``) episode by episode and verdict by verdict — how
far a rerun (another machine, another clone) moved each controller's laps, and which paired
comparisons changed their verdict.

Writes the page to stdout (and ``--out``), its command in its first line.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path as FilePath

from experiments.study.report.comparisons import ERROR
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text
from mjx_vehicle.statistics import verdict

CELL = ("plant", "scenario", "path", "evaluation", "controller", "baseline", "trained_on", "model")


def _summary(folder: FilePath) -> dict:
    try:
        return json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{folder} holds no readable summary.json ({exc})") from None


def _cell(c: dict) -> str:
    return (
        f"{c['ratio']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}] {verdict(c['ci'])}" if c["ratio"] is not None else "—"
    )


def episode_moves(a: dict, b: dict) -> list[tuple]:
    """Per (plant, controller): the episodes both hold, the largest and the median relative change
    of their position RMSE, and how many changed whether they were lost."""
    moves: dict[tuple, list] = {}
    for name, ra in a["episodes"].items():
        rb = b["episodes"].get(name)
        if rb is None or ra[ERROR] is None or rb[ERROR] is None or ra[ERROR] == 0:
            continue
        key = (ra["plant"], ra["controller"], "learned" if ra["training_seed"] is not None else "untrained")
        moves.setdefault(key, []).append((abs(rb[ERROR] - ra[ERROR]) / ra[ERROR], ra["lost"] != rb["lost"]))
    rows = []
    for key, m in sorted(moves.items()):
        changes = sorted(x for x, _ in m)
        rows.append((*key, len(m), changes[-1], changes[len(changes) // 2], sum(flip for _, flip in m)))
    return rows


def verdict_rows(a: dict, b: dict) -> list[tuple]:
    """Each comparison both hold: its cell, A's and B's ratio and verdict, whether the verdict changed."""
    theirs = {tuple(c[k] for k in CELL): c for c in b["comparisons"]}
    rows = []
    for c in a["comparisons"]:
        d = theirs.get(tuple(c[k] for k in CELL))
        if d is not None:
            rows.append((*(c[k] for k in CELL), _cell(c), _cell(d), verdict(c["ci"]) != verdict(d["ci"])))
    return rows


def page(a_dir: FilePath, b_dir: FilePath, command: str) -> str:
    a, b = _summary(a_dir), _summary(b_dir)
    moves, verdicts = episode_moves(a, b), verdict_rows(a, b)
    changed = sum(r[-1] for r in verdicts)
    lines = [f"Written by `{command}`: A = {a_dir.name}, B = {b_dir.name}.", "",
             f"**Verdicts:** {len(verdicts) - changed} of {len(verdicts)} paired comparisons keep theirs.", "",
             "| Plant | Controller | Kind | Episodes | Largest change | Median change | Lost changed |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {p} | {c} | {k} | {n} | {hi:.1e} | {med:.1e} | {flips} |" for p, c, k, n, hi, med, flips in moves]
    head = (
        "Plant",
        "Scenario",
        "Path",
        "Evaluation",
        "Controller",
        "Baseline",
        "Trained on",
        "Model",
        "A",
        "B",
        "Changed",
    )
    lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(x) for x in r[:-1]) + f" | {'**yes**' if r[-1] else 'no'} |" for r in verdicts]
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", type=FilePath, help="a study or published folder (its summary.json)")
    p.add_argument("b", type=FilePath, help="another run of the same study")
    p.add_argument("--out", type=FilePath, help="also write the page to this file")


def command(args) -> int:
    text = page(args.a, args.b, shlex.join(["mjx-vehicle", *args.argv]))
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
