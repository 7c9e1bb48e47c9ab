"""The mjx-vehicle command line: list, run, train, render, study, mismatch, bench, and the tools
(summarize, tune-observer, observer-loop, time-split, floor, anatomy, compare-studies, learner-sweep,
scenario-choice, scenario-sweep).

Exit codes: 0 done, 1 a failure while running, 2 bad usage or bad input (one line on stderr,
nothing written).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path as FilePath

from mjx_vehicle.errors import UsageError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise UsageError(message)


def _config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="quick", help="quick (the default: sized for a 2-core CPU) or paper (Table I)")
    p.add_argument("--config", action="append", default=[], metavar="FILE.toml", help="config file(s), in order")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config key")
    p.add_argument("--seed", type=int, help="config seed")
    p.add_argument("--duration", type=float, help="episode length (s)")


def _episode_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", help="a registered plant (see `list`)")
    p.add_argument("--plant-xml", metavar="FILE", help="an MJCF file for an MJCF plant")
    p.add_argument("--scenario", metavar="NAME", help="a scenario (see `list`; default: the plant's) or FILE.toml")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--path", help="a registered path (see `list`)")
    group.add_argument("--path-file", metavar="CSV", help="a CSV path with header t,x,y")


def _run_parser(sub) -> None:
    run = sub.add_parser("run", help="one closed-loop episode")
    _episode_options(run)
    run.add_argument("--controller", help="a registered controller (see `list`)")
    run.add_argument("--model", metavar="CKPT", help="a trained residual checkpoint")
    _config_options(run)
    run.add_argument(
        "--video", action="store_true", help="also write video.mp4 (a plant with no scene: drawn as the MuJoCo car)"
    )
    run.add_argument("--gl", choices=("egl", "osmesa"), help="offscreen GL backend for --video (default egl)")
    run.add_argument("--camera", default="chase", help="camera for --video (chase or top)")
    run.add_argument("--out", required=True, type=FilePath, help="a new directory for the results")


def _train_parser(sub) -> None:
    from controllers.residuals import RESIDUALS

    train = sub.add_parser("train", help="learn a residual with data aggregation → DIR/model.pt")
    _episode_options(train)
    train.add_argument("--residual", choices=RESIDUALS.names(), help="residual kind (config residual.kind)")
    _config_options(train)
    train.add_argument("--out", required=True, type=FilePath, help="a new directory for the model and data")


def _render_parser(sub) -> None:
    render = sub.add_parser("render", help="re-render a saved MuJoCo episode to DIR/video.mp4")
    render.add_argument("dir", type=FilePath, help="a run directory written by `run`")
    render.add_argument("--gl", choices=("egl", "osmesa"), help="offscreen GL backend (default egl)")
    render.add_argument("--camera", default="chase", help="camera (chase or top)")


def _study_parser(sub) -> None:
    study = sub.add_parser("study", help="train, evaluate and report: tables, figures, videos, report.html")
    _config_options(study)
    study.add_argument("--workers", type=int, default=1, help="units run in parallel (processes, or local Ray CPUs)")
    study.add_argument("--out", required=True, type=FilePath, help="study directory (resumed if it exists)")
    study.add_argument("--executor", default="local", choices=("local", "ray"), help="where units run (default local)")
    study.add_argument("--ray-address", help="a Ray cluster to join (default: $RAY_ADDRESS, else a local Ray)")
    study.add_argument(
        "--models", type=FilePath, help="trained-model cache shared between studies (default OUT/models)"
    )
    study.add_argument("--force", action="store_true", help="remove the study in --out and start over")
    study.add_argument("--gl", choices=("egl", "osmesa"), help="offscreen GL backend for the videos (default egl)")


def _mismatch_parser(sub) -> None:
    mismatch = sub.add_parser("mismatch", help="the nominal model's prediction error on a plant (table + figure)")
    _episode_options(mismatch)
    mismatch.add_argument("--controller", help="the controller that drives the plant (default: config, mppi)")
    _config_options(mismatch)
    mismatch.add_argument("--horizon", type=int, help="steps of the open-loop prediction (default: mppi.horizon)")
    mismatch.add_argument(
        "--fit-laps", type=int, default=6,
        help="laps the decomposition's regressor is fitted on, beside D_rand (default 6; 0: no decomposition)",
    )  # fmt: skip
    mismatch.add_argument("--test-laps", type=int, default=2, help="laps the decomposition is judged on (default 2)")
    mismatch.add_argument(
        "--decomposition-seeds", type=int, default=1,
        help="draw the decomposition anew at this many seeds (pooled; their spread reported; default 1)",
    )  # fmt: skip
    mismatch.add_argument("--out", required=True, type=FilePath, help="a new directory for the results")


def _bench_parser(sub) -> None:
    bench = sub.add_parser("bench", help="control-step latency of MPPI vs pytorch-mppi")
    bench.add_argument("--preset", action="append", help="preset(s) to time (default: quick and paper)")
    bench.add_argument("--steps", type=int, default=100, help="timed control steps per configuration")
    bench.add_argument("--learned-steps", type=int, default=20, help="timed steps per learned-model row (0: none)")
    bench.add_argument("--plant-seconds", type=float, default=5.0, help="simulated s per plant row (0: none)")
    bench.add_argument("--planner-steps", type=int, default=20, help="timed steps per physics-planner row (0: none)")
    bench.add_argument("--threads", type=int, help="torch threads (default: the preset's)")
    bench.add_argument("--device", default="cpu", help="torch device of the rollouts (cpu, cuda)")
    bench.add_argument("--compile", action="store_true", help="also time the residual under torch.compile")
    bench.add_argument("--out", type=FilePath, help="also write the results as JSON to this file")
    bench.add_argument("--check", action="store_true", help="exit 1 when a speed target is missed")
    bench.add_argument("--publish", type=FilePath, metavar="DIR", help="also write bench.json and its page into DIR")


TOOLS = {
    "summarize": ("experiments.study.summarize", "a study's tables, or what its trained models learned"),
    "tune-observer": ("experiments.analysis.observer_tuning", "tune the disturbance observer on tuning seeds"),
    "observer-loop": (
        "experiments.analysis.observer_loop",
        "why an observer holds or diverges, from its logs",
    ),
    "compare-studies": (
        "experiments.analysis.study_diff",
        "two runs of one study, episode by episode and verdict by verdict",
    ),
    "time-split": ("experiments.analysis.time_split", "a study's ratios over each lap's first seconds and the rest"),
    "floor": ("experiments.analysis.floor", "the baseline against MPPI's own error on an exact model, per condition"),
    "anatomy": ("experiments.analysis.anatomy", "a study's position errors along and across the path, per cell"),
    "learner-sweep": ("experiments.learning.sweep", "compare learner settings on laps no choice saw"),
    "scenario-choice": ("experiments.analysis.scenario_choice", "the sweep that chose a MuJoCo car scenario"),
    "scenario-sweep": ("experiments.analysis.scenario_sweep", "the sweep that chose the car's first scenario"),
}
"""Subcommand → (the module that owns it: its ``add_arguments(parser)`` and ``command(args)``, help)."""


def _tool_parsers(sub) -> None:
    import importlib

    for name, (module, help) in TOOLS.items():
        tool = sub.add_parser(name, help=help, description=importlib.import_module(module).__doc__.split("\n\n")[0])
        importlib.import_module(module).add_arguments(tool)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mjx-vehicle", description=" ".join(__doc__.split("\n\n")[0].split()))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    listing = sub.add_parser("list", help="registered plants, paths, controllers, residuals and presets")
    listing.add_argument(
        "--scenario", action="append", default=[], metavar="FILE.toml", help="also list this scenario file"
    )
    for add in (_run_parser, _train_parser, _render_parser, _study_parser, _mismatch_parser, _bench_parser):
        add(sub)
    _tool_parsers(sub)
    return parser


FLAG_KEYS = {
    "seed": ("seed",),
    "scenario": ("scenario",),
    "duration": ("duration",),
    "plant": ("plant", "name"),
    "plant_xml": ("plant", "xml"),
    "path": ("path", "name"),
    "path_file": ("path", "file"),
    "controller": ("controller", "name"),
    "model": ("controller", "model"),
    "residual": ("residual", "kind"),
}
"""CLI flag → config key. Flags are applied after presets, files and ``--set``."""


def _flags(args) -> dict:
    flags: dict = {}
    for attr, key in FLAG_KEYS.items():
        value = getattr(args, attr, None)
        if value is None:
            continue
        if len(key) == 1:
            flags[key[0]] = value
        else:
            flags.setdefault(key[0], {})[key[1]] = value
    return flags


def _resolve(args):
    from experiments.configuration.config import load_config

    return load_config(args.preset, args.config, args.set, flags=_flags(args))


def cmd_list(args) -> int:
    from experiments.listing import print_listing

    print_listing(args.scenario)
    return 0


def cmd_run(args) -> int:
    if args.video:
        from mjx_vehicle.gl import select_gl

        select_gl(args.gl)  # before anything imports mujoco
    from experiments.runner import build_parts, check_out_dir, run_config, write_run

    cfg = _resolve(args)
    check_out_dir(args.out)
    parts = build_parts(cfg)  # bad input fails here, before anything runs or is written
    log, metrics = run_config(cfg, record_horizon=args.video, parts=parts)
    video_plant = parts.plant if args.video else None  # a plant with no scene is drawn as the MuJoCo car
    write_run(cfg, args.out, log, metrics, parts.path, video_plant=video_plant, camera=args.camera)
    status = f"FAILED ({log.failure_reason})" if log.failed else "ok"
    print(
        f"{cfg.controller.name} on {parts.path.name} ({cfg.plant.name}, seed {cfg.seed}): {status}; "
        f"RMSE x {metrics['rmse_x']:.3f} m, y {metrics['rmse_y']:.3f} m, yaw {metrics['rmse_yaw']:.3f} rad, "
        f"cross-track {metrics['cross_track_rmse']:.3f} m; control {metrics['control_ms_median']:.1f} ms median "
        f"→ {args.out}"
    )
    return 0


def cmd_train(args) -> int:
    from experiments.learning.train import write_training
    from experiments.runner import build_world, check_out_dir

    cfg = _resolve(args)
    check_out_dir(args.out)
    build_world(cfg)  # bad input fails here, before anything runs or is written
    report = write_training(cfg, args.out)
    held = report["held_out"]
    parts = [
        f"{k}: held-out one-step error {abs(v['normalised_reduction']):.0%} "
        f"{'below' if v['normalised_reduction'] >= 0 else 'above'} the nominal model's"
        for k, v in held.items()
    ]
    print(
        f"{report['kind']} on {report['plant']}/{report['path']}: {'; '.join(parts)} "
        f"({report['wall_s']:.0f} s) → {args.out / 'model.pt'}"
    )
    return 0


def cmd_render(args) -> int:
    from mjx_vehicle.gl import select_gl

    select_gl(args.gl)
    from experiments.runner import render_dir

    out = render_dir(args.dir, camera=args.camera)
    print(f"wrote {out}")
    return 0


def cmd_study(args) -> int:
    from mjx_vehicle.gl import select_gl

    select_gl(args.gl)  # before anything imports mujoco; spawned workers inherit it
    from experiments.configuration.config import load_config, plant_of
    from experiments.study.run import run_study

    cfg = _resolve(args)
    plant_configs = {}
    for key in cfg.study.keys:  # each plant (in each of the study's scenarios it has) resolved on its own
        plant, scenario = plant_of(key)
        flags = {**_flags(args), **({"scenario": scenario} if scenario else {})}
        plant_configs[key] = load_config(args.preset, args.config, args.set, flags=flags, plant=plant)
    run_study(
        cfg,
        args.out,
        workers=args.workers,
        plant_configs=plant_configs,
        executor=args.executor,
        ray_address=args.ray_address,
        models=args.models,
        force=args.force,
    )
    print(f"study → {args.out} (report: {args.out / 'report.html'})")
    return 0


def cmd_mismatch(args) -> int:
    from experiments.analysis.mismatch import write_mismatch
    from experiments.runner import build_world, check_out_dir
    from mjx_vehicle.paths import PATHS

    if args.path_file:
        raise UsageError("mismatch runs the registered paths (--path NAME, or all when omitted), not --path-file")
    if args.horizon is not None and args.horizon < 1:
        raise UsageError(f"--horizon must be ≥ 1, got {args.horizon}")
    if args.fit_laps < 0 or args.test_laps < 1:
        raise UsageError(f"--fit-laps must be ≥ 0 and --test-laps ≥ 1, got {args.fit_laps}, {args.test_laps}")
    if not 1 <= args.decomposition_seeds <= 20:
        raise UsageError(f"--decomposition-seeds must be 1 … 20, got {args.decomposition_seeds}")
    cfg = _resolve(args)
    horizon, steps = args.horizon or cfg.mppi.horizon, round(cfg.duration / cfg.vehicle.dt)
    if horizon >= steps:
        raise UsageError(f"the {horizon}-step prediction needs episodes longer than {steps} steps (--duration)")
    check_out_dir(args.out)
    build_world(cfg)  # bad input fails here, before anything runs or is written
    paths = [cfg.path.name] if args.path else PATHS.names()
    report = write_mismatch(cfg, args.out, paths, args.horizon, args.fit_laps, args.test_laps, args.decomposition_seeds)
    print(f"mismatch of the nominal model on {report['plant']} ({len(report['results'])} episodes) → {args.out}")
    return 0


def cmd_bench(args) -> int:
    from experiments.bench.run import run_bench

    if args.steps < 5 or args.learned_steps < 0:
        raise UsageError(f"--steps must be ≥ 5 and --learned-steps ≥ 0, got {args.steps}, {args.learned_steps}")
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be ≥ 1, got {args.threads}")
    if not (0 <= args.plant_seconds <= 600):
        raise UsageError(f"--plant-seconds must be in [0, 600], got {args.plant_seconds}")
    if not (0 <= args.planner_steps <= 10000):
        raise UsageError(f"--planner-steps must be in [0, 10000], got {args.planner_steps}")
    result = run_bench(
        args.preset or ["quick", "paper"],
        steps=args.steps,
        out=args.out,
        threads=args.threads,
        learned_steps=args.learned_steps,
        device=args.device,
        compile=args.compile,
        plant_seconds=args.plant_seconds,
        planner_steps=args.planner_steps,
    )
    if args.publish is not None:
        import shlex

        from experiments.bench.publish import publish

        publish(result, args.publish, shlex.join(["mjx-vehicle", *args.argv]))
    missed = [t["target"] for t in result["targets"] if not t["met"]]
    if args.check and missed:
        print(f"bench: {len(missed)} speed target(s) missed: {', '.join(missed)}")
        return 1
    return 0


COMMANDS = {
    "list": cmd_list,
    "run": cmd_run,
    "train": cmd_train,
    "render": cmd_render,
    "study": cmd_study,
    "mismatch": cmd_mismatch,
    "bench": cmd_bench,
}


def _tool_command(args) -> int:
    import importlib

    return importlib.import_module(TOOLS[args.command][0]).command(args)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        args.argv = argv  # the command as typed (a tool's files record it)
        return COMMANDS.get(args.command, _tool_command)(args)
    except UsageError as exc:  # one line, even where a name or file name holds a line break
        message = str(exc).replace("\r", "\\r").replace("\n", "\\n")
        print(f"mjx-vehicle: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mjx-vehicle: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # a failure while running: one line unless debugging
        if os.environ.get("MJX_VEHICLE_DEBUG"):
            raise
        message = str(exc).replace("\r", "\\r").replace("\n", "\\n")
        print(f"mjx-vehicle: failed: {type(exc).__name__}: {message}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
