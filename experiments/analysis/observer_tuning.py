"""``mjx-vehicle tune-observer --plant P [--scenario S] --out DIR``: the disturbance
observer tuned for one plant and scenario, on tuning seeds that no study evaluates.

Every candidate ``[observer]`` — α × (held, or extrapolated with each β) × channels — runs
``dob-mppi`` (quick preset) on every path at every tuning seed, each at a random phase of δ(t)
(``disturbance.random_phase``: a seed of its own, never one a study reports). The rule, written
before any sweep: **the candidate with no lost episode and the lowest position RMSE, averaged
over the paths (each path the mean over the seeds); with none loss-free, the fewest lost episodes
first.** Lost is the study's one rule (:func:`mjx_vehicle.metrics.lost`: failed, or a position
RMSE beyond the band); rows of a sweep written before ``lost`` existed count ``failed``. Ties
(equal to the millimetre) go to the simpler one: held before extrapolated, then fewer channels,
then the lower α. The rule picks the held observer's α and channels
(``dob-mppi``), then, among the extrapolated candidates with that α and those channels, β
(``dob-ab-mppi``, which forces ``extrapolate``): the two share ``[observer]``, and each is tuned;
the best candidate overall is reported beside them (``chosen.json``). Then, per path, by the
same rule on that path alone: α among the held candidates with the chosen channels, and β among
the extrapolated ones at that α (``observer.paths``, ``.path_alpha``, ``.path_beta``: each path
drives its own tuned filter; a path not tuned, a held-out CSV path, takes the values chosen over
all of them). The grid is widened where either choice sits at its edge. Writes ``sweep.jsonl`` (one
row per episode, appended as each ends: a rerun with the same ``--out`` resumes), ``sweep.md``
(candidate × path, mean ± std over the seeds, failures) and ``tuned.toml`` — an ``[observer]``
section to pass with ``--config``, the rule and the command in its comments.
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import itertools
import json
import multiprocessing
import sys
from pathlib import Path as FilePath

import numpy as np

from controllers.observers import ObserverConfig
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text, json_dumps

CHANNELS = {"xyθ": ("x", "y", "yaw"), "all": ("x", "y", "yaw", "speed", "steer")}
PATHS = ("ellipse", "sine", "figure8")
SEEDS = (10, 11)  # the tuning seeds (never a study's): those that tuned the scenarios' [observer]


def candidates(alphas, betas, channels) -> list[dict]:
    """The grid, simplest first (the order ties are broken in)."""
    out = []
    for extrapolate, ch, alpha in itertools.product((False, True), channels, sorted(alphas)):
        for beta in sorted(betas) if extrapolate else [None]:
            c = {"alpha": alpha, "channels": list(CHANNELS[ch]), "extrapolate": extrapolate}
            if beta is not None:
                c["beta"] = beta
            out.append(c)
    return out


ALPHA_FLOOR = 0.01
"""The smallest α the grid is widened to (the filter's time constant dt/α: 5 s at 50 ms)."""
WIDENINGS = 3
"""At most this many values are added beyond an edge of the α grid (``--widen``)."""


def widened(alphas: list[float], chosen: float) -> list[float] | None:
    """The α grid with one value beyond the edge where ``chosen`` sits (half the smallest, or twice
    the largest up to 1), or None when ``chosen`` is inside the grid or at a bound (1, or
    :data:`ALPHA_FLOOR`): a choice at the edge of what was tried is not yet a choice."""
    alphas = sorted(alphas)
    if chosen == alphas[0] and chosen / 2 >= ALPHA_FLOOR and len(alphas) > 1:
        return [chosen / 2, *alphas]
    if chosen == alphas[-1] and chosen < 1.0 and len(alphas) > 1:
        return [*alphas, min(1.0, 2 * chosen)]
    return None


def label(c: dict) -> str:
    ch = next(k for k, v in CHANNELS.items() if list(v) == c["channels"])
    return f"α {c['alpha']:g}, {ch}" + (f", extrapolated β {c['beta']:g}" if c["extrapolate"] else ", held")


def overrides(c: dict) -> list[str]:
    """The candidate's ``[observer]``, with no per-path table (a scenario's would override it)."""
    out = [  # TOML values: JSON spells lists of strings and booleans the same way
        "observer.paths=[]",
        "observer.path_alpha=[]",
        "observer.path_beta=[]",
        f"observer.alpha={c['alpha']}",
        f"observer.channels={json.dumps(c['channels'])}",
        f"observer.extrapolate={json.dumps(c['extrapolate'])}",
    ]
    if c["extrapolate"]:
        out.append(f"observer.beta={c['beta']}")
    return out


def tuning_config(plant: str, scenario: str, path: str, seed: int, candidate: dict | None = None, duration=30.0):
    """The config of one tuning episode: ``dob-mppi`` (``candidate``'s ``[observer]``, else the
    scenario's) on ``path`` at ``seed``, its condition drawn from the seed (a random phase of δ(t),
    the terrain, the start offset)."""
    from experiments.configuration.config import load_config

    flags = {"scenario": scenario} if scenario else {}
    return load_config(
        "quick",
        overrides=[
            "controller.name='dob-mppi'", f"path.name={path!r}", f"seed={seed}", "disturbance.random_phase=true",
            "condition.draw=true", f"duration={duration}", *(overrides(candidate) if candidate else []),
        ],
        plant=plant,
        flags=flags,
    )  # fmt: skip


def tuning_rows(plant: str, scenario: str, paths=PATHS, seeds=SEEDS) -> list[dict]:
    """The conditions a tuning of ``plant`` in ``scenario`` drives (role ``choice``), at its paths
    and seeds (by default those that tuned the scenarios' ``[observer]``: docs/tuning/)."""
    from experiments.configuration.conditions import CHOICE, role_rows

    unit = f"tune-observer {plant}" + (f"@{scenario}" if scenario else "")
    configs = (tuning_config(plant, scenario, p, s) for p in paths for s in seeds)
    return role_rows(unit, CHOICE, "transfer", configs)


def cell(plant: str, scenario: str, path: str, seed: int, candidate: dict, duration: float) -> dict:
    from experiments.runner import run_config

    _, m = run_config(tuning_config(plant, scenario, path, seed, candidate, duration))
    return {"path": path, "seed": seed, "candidate": candidate, "rmse_position": m["rmse_position"],
            "rmse_x": m["rmse_x"], "rmse_y": m["rmse_y"], "failed": bool(m["failed"]),
            "lost": bool(m["lost"])}  # fmt: skip


def _key(row: dict) -> str:
    return json.dumps([row["path"], row["seed"], row["candidate"]], sort_keys=True)


def score(rows: list[dict], c: dict, paths: list[str]) -> tuple[int, float]:
    """(lost episodes, the position RMSE averaged over the paths) of candidate ``c`` on ``paths``."""
    mine = [r for r in rows if r["candidate"] == c and r["path"] in paths]
    per_path = [[r["rmse_position"] for r in mine if r["path"] == p] for p in paths]
    if not all(per_path):
        return len(mine), float("inf")  # not measured on every path: never chosen over one that was
    return sum(_lost(r) for r in mine), float(np.mean([np.mean(v) for v in per_path]))


def _lost(row: dict) -> bool:
    return bool(row.get("lost", row["failed"]))  # a row written before "lost" existed: its failure


def choose(rows: list[dict], grid: list[dict], paths: list[str]) -> dict:
    """The rule (module docstring): loss-free first, then the lowest mean RMSE; ties to the
    earlier (simpler) candidate of the grid."""

    def key(c):
        lost, mean = score(rows, c, paths)
        return lost, round(mean, 3), grid.index(c)  # equal to the millimetre is a tie

    return min(grid, key=key)


def per_path(rows: list[dict], grid: list[dict], paths: list[str], held: dict, beta: float) -> dict[str, dict]:
    """Path → its own ``{"alpha", "beta"}`` by the rule on that path alone: α among the held
    candidates with ``held``'s channels, then β among the extrapolated ones at that α (``beta``,
    the one chosen over all the paths, where the grid has none)."""
    out = {}
    same = [c for c in grid if not c["extrapolate"] and c["channels"] == held["channels"]]
    for path in paths:
        alpha = choose(rows, same, [path])["alpha"]
        ab = [c for c in grid if c["extrapolate"] and (c["alpha"], c["channels"]) == (alpha, held["channels"])]
        out[path] = {"alpha": alpha, "beta": choose(rows, ab, [path])["beta"] if ab else beta}
    return out


def table(rows: list[dict], grid: list[dict], paths: list[str], chosen: list[dict]) -> str:
    lines = [
        "| observer | " + " | ".join(paths) + " | mean | lost |",
        "|" + "---|" * (len(paths) + 3),
    ]
    for c in grid:
        mine = [r for r in rows if r["candidate"] == c]
        cells = []
        for p in paths:
            v = [r["rmse_position"] for r in mine if r["path"] == p]
            cells.append(f"{np.mean(v):.3f} ± {np.std(v):.3f}" if v else "—")
        lost, mean = score(rows, c, paths)
        name = f"**{label(c)}** (chosen)" if c in chosen else label(c)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {mean:.3f} | {lost} |")
    return "\n".join(lines) + "\n"


def path_lines(paths: dict[str, dict]) -> str:
    """The per-path choice under the table."""
    chosen = "; ".join(f"{p}: α {v['alpha']:g}, β {v['beta']:g}" for p, v in paths.items())
    return f"\nChosen per path (α of the held filter, then β of the extrapolating one at it): {chosen}.\n"


def tuned_toml(chosen: dict, argv: list[str], plant: str, scenario: str, seeds: list[int], paths: dict) -> str:
    lines = [
        f"# The observers tuned for {plant}" + (f", scenario {scenario}" if scenario else "") + f", on seeds {seeds}",
        "# at random phases (never a study's): no lost episode and the lowest position RMSE averaged",
        "# over the paths, the simpler one on a tie; α and the channels of the held observer (dob-mppi),",
        "# then β of the extrapolating one (dob-ab-mppi) with them. Made by",
        "#   mjx-vehicle " + " ".join(argv),
        "[observer]",
        f"alpha = {chosen['alpha']}",
        "channels = [" + ", ".join(f'"{c}"' for c in chosen["channels"]) + "]",
        f"extrapolate = {'true' if chosen['extrapolate'] else 'false'}",
    ]
    if "beta" in chosen:
        lines.append(f"beta = {chosen['beta']}")
    if any((v["alpha"], v["beta"]) != (chosen["alpha"], chosen.get("beta")) for v in paths.values()):
        lines += [
            "# per path, by the same rule on that path alone (any other path: alpha and beta)",
            "paths = [" + ", ".join(f'"{p}"' for p in paths) + "]",
            "path_alpha = [" + ", ".join(str(v["alpha"]) for v in paths.values()) + "]",
            "path_beta = [" + ", ".join(str(v["beta"]) for v in paths.values()) + "]",
        ]
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``mjx-vehicle tune-observer``'s arguments."""
    p.add_argument("--plant", required=True, help="a registered plant")
    p.add_argument("--scenario", default="", help="one of the plant's scenarios (default: its default)")
    p.add_argument("--paths", nargs="+", default=list(PATHS))
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="tuning seeds (never a study's)")
    p.add_argument("--alpha", type=float, nargs="+", default=[0.15, 0.3, 0.6])
    p.add_argument("--beta", type=float, nargs="+", default=[0.05, 0.2], help="the extrapolating filter's β")
    p.add_argument("--channels", nargs="+", default=list(CHANNELS), choices=list(CHANNELS))
    p.add_argument(
        "--widen", type=int, default=WIDENINGS,
        help="where the chosen α sits at an edge of --alpha, add a value beyond it and sweep again, at most this often",
    )  # fmt: skip
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per episode")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=FilePath, required=True)


def _check_arguments(args) -> None:
    """A UsageError for an evaluation seed, a bad count, an unknown plant, scenario or path."""
    from experiments.configuration.conditions import refuse_evaluation_seeds
    from mjx_vehicle.paths import PATHS as REGISTERED
    from mjx_vehicle.plants import PLANTS

    refuse_evaluation_seeds(args.seeds, "--seeds")
    if args.workers < 1 or not args.seeds or args.duration <= 0 or args.widen < 0:
        raise UsageError("--workers must be ≥ 1, --seeds non-empty, --duration > 0 and --widen ≥ 0")
    if args.plant not in PLANTS:
        raise UsageError(f"unknown plant {args.plant!r}; choose from {', '.join(PLANTS.names())}")
    scenarios = PLANTS.entry(args.plant).scenarios or {}
    if args.scenario and args.scenario not in scenarios:
        raise UsageError(
            f"plant {args.plant} has no scenario {args.scenario!r} (it has: {', '.join(scenarios) or 'none'})"
        )
    for path in args.paths:
        REGISTERED.get(path)  # an unknown path is a UsageError naming the choices


def _run_cells(args, todo: list[tuple], rows: list[dict], log: FilePath) -> None:
    """Run the ``todo`` episodes in a process pool, appending each row to ``rows`` and to ``log``."""
    ctx = multiprocessing.get_context("spawn")
    with futures.ProcessPoolExecutor(args.workers, mp_context=ctx) as pool, log.open("a") as sink:
        jobs = [pool.submit(cell, *job) for job in todo]
        for i, job in enumerate(futures.as_completed(jobs), 1):
            row = job.result()
            rows.append(row)
            sink.write(json.dumps(row) + "\n")
            sink.flush()
            lost = " LOST" if _lost(row) else ""
            print(f"[{i}/{len(todo)}] {row['path']} seed {row['seed']} {label(row['candidate'])}: "
                  f"{row['rmse_position']:.3f} m{lost}", file=sys.stderr, flush=True)  # fmt: skip


def _sweep(args, alphas: list[float], rows: list[dict], log: FilePath) -> list[dict]:
    """Run every cell of the grid over ``alphas`` not yet in ``rows``; returns the grid."""
    grid = candidates(alphas, args.beta, args.channels)
    done = {_key(r) for r in rows}
    todo = [
        (args.plant, args.scenario, p, s, c, args.duration)
        for c in grid
        for p in args.paths
        for s in args.seeds
        if _key({"path": p, "seed": s, "candidate": c}) not in done
    ]
    print(f"observer tuning: {len(grid)} candidates × {len(args.paths)} paths × {len(args.seeds)} seeds; "
          f"{len(todo)} episodes to run ({len(rows)} done)", file=sys.stderr, flush=True)  # fmt: skip
    _run_cells(args, todo, rows, log)
    return grid


def run(args, argv: list[str]) -> dict:
    """Sweep the grid (widened past an edge where the held filter's α lands on one,
    :func:`widened`), choose, and write ``sweep.md``, ``tuned.toml``, ``chosen.json``."""
    from experiments.configuration.conditions import write_conditions
    from experiments.configuration.config import load_config

    _check_arguments(args)
    for c in candidates(args.alpha, args.beta, args.channels):  # every candidate is a valid [observer] first
        load_config("quick", overrides=overrides(c), plant=args.plant)
    args.out.mkdir(parents=True, exist_ok=True)
    write_conditions(args.out, tuning_rows(args.plant, args.scenario, args.paths, args.seeds))
    log = args.out / "sweep.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.exists() else []
    alphas = sorted(args.alpha)
    for _ in range(args.widen + 1):
        grid = _sweep(args, alphas, rows, log)
        held = choose(rows, [c for c in grid if not c["extrapolate"]] or grid, args.paths)
        own = per_path(rows, grid, args.paths, held, ObserverConfig.beta)
        edges = {held["alpha"], *(v["alpha"] for v in own.values())}
        wider = sorted({a for e in edges for a in (widened(alphas, e) or alphas)}) if _ < args.widen else alphas
        if wider == alphas:
            break
        at = ", ".join(f"{a:g}" for a in sorted(e for e in edges if widened(alphas, e)))
        print(f"observer tuning: α {at} is at the edge of the grid; widening it to "
              f"{', '.join(f'{a:g}' for a in wider)}", file=sys.stderr, flush=True)  # fmt: skip
        alphas = wider
    same = [c for c in grid if c["extrapolate"] and (c["alpha"], c["channels"]) == (held["alpha"], held["channels"])]
    chosen = {**held, "extrapolate": False}
    if same:
        chosen["beta"] = choose(rows, same, args.paths)["beta"]
    best = choose(rows, grid, args.paths)
    paths = per_path(rows, grid, args.paths, held, chosen.get("beta", ObserverConfig.beta))
    marked = [held] + ([{**chosen, "extrapolate": True}] if same else [])
    atomic_write_text(args.out / "sweep.md", table(rows, grid, args.paths, marked) + path_lines(paths))
    toml = tuned_toml(chosen, argv, args.plant, args.scenario, args.seeds, paths)
    atomic_write_text(args.out / "tuned.toml", toml)
    scores = {"held": score(rows, held, args.paths), "best": score(rows, best, args.paths)}
    if same:
        scores["extrapolated"] = score(rows, {**chosen, "extrapolate": True}, args.paths)
    result = {"chosen": chosen, "best": best, "score": scores, "paths": paths}
    atomic_write_text(args.out / "chosen.json", json_dumps(result))
    return {**chosen, "paths": paths}


def command(args) -> int:
    """``mjx-vehicle tune-observer``: a bad argument is a UsageError (one line, exit 2)."""
    chosen = run(args, args.argv)
    paths = chosen.pop("paths")
    beta = f", β {chosen['beta']:g} for dob-ab-mppi" if "beta" in chosen else ""
    own = "; ".join(f"{p} α {v['alpha']:g} β {v['beta']:g}" for p, v in paths.items())
    print(f"chosen: {label(chosen)}{beta}; per path: {own} → {args.out / 'tuned.toml'}")
    return 0
