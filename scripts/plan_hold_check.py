"""The closed-loop check of ``controller.hold = "plan"`` against the exact per-sample rollout
(``hold = "step"``) on choice conditions: for each (path, model) given, ``icode-mppi`` drives the
same conditions (seeds 5 000 001 …, which no study evaluates: refused otherwise) once per hold
(``--controller``: another learned controller with the key), and the table gives each hold's mean
position RMSE and their ratio. Prints a Markdown table headed by its command; with ``--out DIR``
also writes it to ``DIR/plan-hold.md`` and the conditions it drove, each a choice, to
``DIR/conditions.json`` (as every tuning and choice command does).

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


def episode(args, path: str, model: str, seed: int, hold: str) -> tuple[dict, str]:
    """The episode's metrics and the id of the condition it drove."""
    from experiments.configuration.conditions import condition_id
    from experiments.configuration.config import loads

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
        cfg = loads((out / "config.toml").read_text())
        return json.loads((out / "metrics.json").read_text()), condition_id(cfg)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", required=True)
    parser.add_argument("--scenario")
    parser.add_argument("--controller", default="icode-mppi", help="a learned controller with controller.hold")
    parser.add_argument("--model", action="append", required=True, help="PATH=CHECKPOINT")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED, help="the seeds are FIRST-SEED …")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, help="also write plan-hold.md and conditions.json here")
    args = parser.parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else argv
    from experiments.configuration.conditions import CHOICE, refuse_evaluation_seeds, write_conditions
    from mjx_vehicle.errors import UsageError

    try:
        refuse_evaluation_seeds(range(args.first_seed, args.first_seed + args.seeds), "--seeds")
    except UsageError as err:
        print(f"plan_hold_check: {err}", file=sys.stderr)
        return 2
    jobs = [
        (path, model, args.first_seed + i, hold)
        for path, model in (m.split("=", 1) for m in args.model)
        for i in range(args.seeds)
        for hold in ("plan", "step")
    ]
    try:
        with ThreadPoolExecutor(args.workers) as pool:
            metrics, conditions = zip(*pool.map(lambda j: episode(args, *j), jobs), strict=True)
    except subprocess.CalledProcessError as err:  # the run's own one-line error
        last = (err.stderr or b"").decode(errors="replace").strip().splitlines() or [f"exit {err.returncode}"]
        print(f"plan_hold_check: {last[-1]}", file=sys.stderr)
        return 2
    text = table(args, jobs, metrics)
    print(text, end="")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        rows = [{"unit": f"plan-hold-check {path} {hold} {seed}", "role": CHOICE, "protocol": "transfer",
                 "condition": c} for (path, _, seed, hold), c in zip(jobs, conditions, strict=True)]  # fmt: skip
        write_conditions(args.out, rows)
        (args.out / "plan-hold.md").write_text(text)
    return 0


def table(args, jobs: list, metrics: list[dict]) -> str:
    """The Markdown table, headed by its command."""
    lines = [f"`python scripts/plan_hold_check.py {' '.join(args.argv)}`", "",
             "| Path | Seeds | hold = plan: RMSE (m) | hold = step: RMSE (m) | plan ÷ step | lost (plan, step) |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    pairs = list(zip(jobs, metrics, strict=True))
    for path, model in (m.split("=", 1) for m in args.model):  # a row per model: a path may have several
        rows = {h: [m for j, m in pairs if j[:2] == (path, model) and j[3] == h] for h in ("plan", "step")}
        mean = {h: sum(m["rmse_position"] for m in r) / len(r) for h, r in rows.items()}
        lost = {h: sum(bool(m["lost"]) for m in r) for h, r in rows.items()}
        lines.append(f"| {path} | {args.seeds} | {mean['plan']:.4f} | {mean['step']:.4f} "
                     f"| {mean['plan'] / mean['step']:.3f} | {lost['plan']}, {lost['step']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
