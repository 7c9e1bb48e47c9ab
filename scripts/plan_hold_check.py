"""The closed-loop check of ``controller.hold = "plan"`` against the exact per-sample rollout
(``hold = "step"``) on choice conditions: for each (path, model) given, ``icode-mppi`` drives the
same conditions (seeds 5 000 001 …, which no study evaluates) once per hold (``--controller``: another
learned controller with the key), and the table gives
each hold's mean position RMSE and their ratio. Prints a Markdown table headed by its command.

    python scripts/plan_hold_check.py --plant kinematic --set disturbance.random_phase=true \
        --model ellipse=runs/m/ellipse/model.pt --model sine=... --seeds 3
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

FIRST_SEED = 5_000_001


def episode(args, path: str, model: str, seed: int, hold: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "experiments.cli", "run", "--plant", args.plant, "--path", path,
               "--controller", args.controller, "--model", model, "--seed", str(seed), "--out", str(out),
               "--set", f"controller.hold='{hold}'"]  # fmt: skip
        if args.scenario:
            cmd += ["--scenario", args.scenario]
        for s in args.set:
            cmd += ["--set", s]
        subprocess.run(cmd, check=True, capture_output=True)
        return json.loads((out / "metrics.json").read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", required=True)
    parser.add_argument("--scenario")
    parser.add_argument("--controller", default="icode-mppi", help="a learned controller with controller.hold")
    parser.add_argument("--model", action="append", required=True, help="PATH=CHECKPOINT")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    jobs = [
        (path, model, FIRST_SEED + i, hold)
        for path, model in (m.split("=", 1) for m in args.model)
        for i in range(args.seeds)
        for hold in ("plan", "step")
    ]
    with ThreadPoolExecutor(args.workers) as pool:
        metrics = list(pool.map(lambda j: episode(args, *j), jobs))
    print(f"`python {' '.join(sys.argv)}`\n")
    print("| Path | Seeds | hold = plan: RMSE (m) | hold = step: RMSE (m) | plan ÷ step | lost (plan, step) |")
    print("|---|---|---|---|---|---|")
    pairs = list(zip(jobs, metrics, strict=True))
    for path, model in (m.split("=", 1) for m in args.model):  # a row per model: a path may have several
        rows = {h: [m for j, m in pairs if j[:2] == (path, model) and j[3] == h] for h in ("plan", "step")}
        mean = {h: sum(m["rmse_position"] for m in r) / len(r) for h, r in rows.items()}
        lost = {h: sum(bool(m["lost"]) for m in r) for h, r in rows.items()}
        print(f"| {path} | {args.seeds} | {mean['plan']:.4f} | {mean['step']:.4f} | {mean['plan'] / mean['step']:.3f} "
              f"| {lost['plan']}, {lost['step']} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
