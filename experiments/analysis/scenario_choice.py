"""``mjx-vehicle scenario-choice --scenario NAME --candidate SPEC ... --out DIR``: the sweep
that chose a MuJoCo car scenario (``git show 318c700:docs/scenario.md``, "The car's own mismatch"):
each candidate is the
registered scenario with a few settings changed; for each, nominal MPPI on every path over the
sweep's seeds, and the mismatch decomposition of each path (``mjx-vehicle mismatch``'s), checked
against the scenario's rule (:data:`RULES`, written down before the sweep ran).

A candidate is ``NAME:section.key=value;section.key=value`` (TOML values). Writes ``choice.json``
(every episode and decomposition) and ``choice.md`` (per candidate and path: X / Y RMSE mean over
the seeds, failures, the shares, and whether the rule holds).
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import multiprocessing
import sys
from pathlib import Path as FilePath

from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text, json_dumps

PATHS = ("ellipse", "sine", "figure8")
RULES = {
    "clock": {"band": (0.3, 0.7)},
    "car": {"band": (0.2, 0.7), "state_share": (0.5, 1.0)},
    "both": {"band": (0.3, 0.7), "clock_share": (0.3, 0.7), "state_share": (0.3, 0.7)},
}
"""Each scenario's rule (issue "The car's own mismatch"): nominal MPPI's mean X and Y RMSE in
``band`` (m) on every path with no failure over the seeds, and the decomposition's shares (of the
bicycle's H-step position MSE, on every path) in their ranges."""


def parse_candidate(spec: str) -> tuple[str, list[str]]:
    name, sep, settings = spec.partition(":")
    if not name or (sep and not settings):
        raise UsageError(f"a candidate is NAME[:section.key=value;...], got {spec!r}")
    return name, [s for s in settings.split(";") if s]


def _config(scenario: str, settings: list[str], path: str, seed: int):
    from experiments.configuration.config import load_config

    flags = {"scenario": scenario, "path": {"name": path}, "seed": seed}
    return load_config("quick", overrides=settings, flags=flags, plant="mujoco-car")


def episode(scenario: str, candidate: str, settings: list[str], path: str, seed: int) -> dict:
    from experiments.runner import run_config

    _, m = run_config(_config(scenario, settings, path, seed))
    keys = ("rmse_x", "rmse_y", "cross_track_rmse", "failed")
    return {"kind": "episode", "candidate": candidate, "path": path, "seed": seed, **{k: m[k] for k in keys}}


def decomposition(scenario: str, candidate: str, settings: list[str], path: str, seed: int) -> dict:
    from experiments.analysis.decomposition import decompose

    cfg = _config(scenario, settings, path, seed)
    return {"kind": "decomposition", "candidate": candidate, "path": path, **decompose(cfg, cfg.mppi.horizon)}


def verdict(rule: dict, episodes: list[dict], shares: dict | None) -> list[str]:
    """What of ``rule`` one candidate on one path misses (empty: it holds)."""
    misses = []
    lo, hi = rule["band"]
    failed = sum(e["failed"] for e in episodes)
    if failed:
        misses.append(f"{failed} failed")
    for axis in ("rmse_x", "rmse_y"):
        mean = sum(e[axis] for e in episodes) / len(episodes)
        if not lo <= mean <= hi:
            misses.append(f"{axis[-1].upper()} {mean:.2f} outside {lo}–{hi}")
    for key in ("clock_share", "state_share"):
        if key in rule:
            lo_s, hi_s = rule[key]
            value = None if shares is None else shares.get(key)
            if value is None or not lo_s <= value <= hi_s:
                shown = "n/a" if value is None else f"{value:.2f}"
                misses.append(f"{key} {shown} outside {lo_s}–{hi_s}")
    return misses


def table(scenario: str, candidates: dict[str, list[str]], rows: list[dict]) -> str:
    rule = RULES[scenario]
    lines = [
        f"Scenario `{scenario}`, rule: {rule}",
        "",
        "| candidate | settings | path | X / Y (m) | failed | clock_share | state_share | rule |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, settings in candidates.items():
        for path in PATHS:
            eps = [r for r in rows if r["kind"] == "episode" and (r["candidate"], r["path"]) == (name, path)]
            dec = next(
                (r for r in rows if r["kind"] == "decomposition" and (r["candidate"], r["path"]) == (name, path)), None
            )
            if not eps:
                continue
            x = sum(e["rmse_x"] for e in eps) / len(eps)
            y = sum(e["rmse_y"] for e in eps) / len(eps)
            share = {
                k: ("—" if dec is None or dec.get(k) is None else f"{dec[k]:.2f}")
                for k in ("clock_share", "state_share")
            }
            misses = verdict(rule, eps, dec)
            lines.append(
                f"| {name} | {'; '.join(settings) or '(as registered)'} | {path} | {x:.2f} / {y:.2f} | "
                f"{sum(e['failed'] for e in eps)}/{len(eps)} | {share['clock_share']} | {share['state_share']} | "
                f"{'holds' if not misses else ', '.join(misses)} |"
            )
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``mjx-vehicle scenario-choice``'s arguments."""
    p.add_argument("--scenario", required=True, choices=sorted(RULES))
    p.add_argument("--candidate", action="append", required=True, metavar="NAME[:SETTINGS]")
    p.add_argument("--seeds", type=int, nargs="+", default=[20, 21, 22, 23, 24])
    p.add_argument("--no-decomposition", action="store_true", help="nominal MPPI only")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=FilePath, required=True)


def command(args) -> int:
    """``mjx-vehicle scenario-choice``: every candidate's episodes and decompositions, then the table."""
    from experiments.configuration.conditions import CHOICE, refuse_evaluation_seeds, role_rows, write_conditions

    refuse_evaluation_seeds(args.seeds, "--seeds")
    candidates = dict(parse_candidate(spec) for spec in args.candidate)
    jobs = []
    if not args.no_decomposition:  # the long ones first
        jobs += [
            (decomposition, args.scenario, n, s, path, args.seeds[0]) for n, s in candidates.items() for path in PATHS
        ]
    jobs += [
        (episode, args.scenario, n, s, path, seed)
        for n, s in candidates.items()
        for path in PATHS
        for seed in args.seeds
    ]
    rows = []
    ctx = multiprocessing.get_context("spawn")
    with futures.ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
        pending = {pool.submit(fn, *rest): (fn.__name__, rest[1], rest[3]) for fn, *rest in jobs}
        for i, done in enumerate(futures.as_completed(pending)):
            row = done.result()
            rows.append(row)
            print(f"[{i + 1}/{len(jobs)}] {pending[done]}", file=sys.stderr, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    configs = (_config(args.scenario, s, p, seed) for s in candidates.values() for p in PATHS for seed in args.seeds)
    write_conditions(args.out, role_rows(f"scenario-choice {args.scenario}", CHOICE, "transfer", configs))
    atomic_write_text(
        args.out / "choice.json", json_dumps({"scenario": args.scenario, "candidates": candidates, "rows": rows})
    )
    atomic_write_text(args.out / "choice.md", table(args.scenario, candidates, rows))
    print(table(args.scenario, candidates, rows), end="")
    return 0
