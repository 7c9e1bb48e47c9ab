"""``mjx-vehicle mismatch``: the nominal kinematic model's prediction error on a plant, along each
path, one step and H steps ahead, per state component, with the disturbance on and off, against
speed and lateral acceleration — how much of it is left when δ(t) is known, and the decomposition
of its H-step error into the clock's share, the state's share (what a strong state-only regressor
removes) and the rest (:mod:`experiments.analysis.decomposition`).

The plant is driven by the config's controller (nominal MPPI by default) for one episode per path
and disturbance setting; the errors come from those logs (:mod:`mjx_vehicle.mismatch`).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path as FilePath

import numpy as np

from experiments.analysis.decomposition import decompose
from experiments.configuration.config import Config, dumps
from experiments.runner import build_parts, check_out_dir, run_config
from mjx_vehicle.conventions import STATE_NAMES, STATE_UNITS, X, Y
from mjx_vehicle.io import atomic_dir, json_dumps
from mjx_vehicle.mismatch import binned_rms, lateral_acceleration, prediction_errors

MODELS = ("nominal", "delta-known")
SHARES = ("clock_share", "state_share", "unexplained_share")
SPEED_BINS = 6
LATERAL_BINS = 6


def _position(errors: np.ndarray) -> np.ndarray:
    return np.hypot(errors[:, X], errors[:, Y])


def _decomposition(
    cfg: Config, path: str, horizon: int, fit_laps: int, test_laps: int, progress: bool, seeds: int = 1
) -> dict:
    """The decomposition of the bicycle's ``horizon``-step error on ``path`` (printed with ``progress``)."""
    path_cfg = dataclasses.replace(cfg, path=dataclasses.replace(cfg.path, name=path, file=""))
    d = decompose(path_cfg, horizon, fit_laps, test_laps, seeds=seeds)
    if progress and d["windows"]:
        print(
            f"{path}: of the bicycle's {horizon}-step position MSE ({d['nominal_mse']:.4f} m²) knowing δ(t) "
            f"removes {d['clock_share']:.0%}, a state-only regressor {d['state_share']:.0%} "
            f"(unexplained {d['unexplained_share']:.0%}; {d['windows']} windows)",
            file=sys.stderr,
            flush=True,
        )
    return d


def _model_errors(log, vehicle, known, steps: int, a_y: np.ndarray) -> dict:
    """One model's ``steps``-step prediction errors on ``log``: overall, and binned by speed and by
    lateral acceleration ``a_y``."""
    err = prediction_errors(log, vehicle, known, steps)
    speed = log.state[: len(err), 3]
    lat = np.abs(a_y[: len(err)])
    return {
        "rmse": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "position_rmse": float(np.sqrt(np.mean(_position(err) ** 2))),
        "by_speed": binned_rms(speed, err, np.linspace(speed.min(), speed.max() + 1e-9, SPEED_BINS + 1)),
        "by_lateral_acceleration": binned_rms(lat, err, np.linspace(0.0, lat.max() + 1e-9, LATERAL_BINS + 1)),
    }


def _episode_entry(cfg: Config, path: str, on: bool, horizon: int, progress: bool) -> dict:
    """One episode on ``path`` with the disturbance ``on`` or off, and the models' errors on it."""
    run_cfg = dataclasses.replace(
        cfg,
        path=dataclasses.replace(cfg.path, name=path, file=""),
        disturbance=dataclasses.replace(cfg.disturbance, enabled=on),
    )
    parts = build_parts(run_cfg)
    log, metrics = run_config(run_cfg, parts=parts)
    a_y = lateral_acceleration(log)
    entry = {
        "path": path,
        "disturbance": on,
        "failed": bool(log.failed),
        "tracking": {k: metrics[k] for k in ("rmse_x", "rmse_y", "cross_track_rmse")},
        "speed_range": [float(log.state[:, 3].min()), float(log.state[:, 3].max())],
        "lateral_acceleration_max": float(np.abs(a_y).max()),
        "models": {},
    }
    for model in MODELS:
        known = parts.disturbance if model == "delta-known" else None
        entry["models"][model] = {
            f"{steps}": _model_errors(log, cfg.vehicle, known, steps, a_y) for steps in (1, horizon)
        }
    if progress:
        n1 = entry["models"]["nominal"]["1"]["position_rmse"]
        k1 = entry["models"]["delta-known"]["1"]["position_rmse"]
        print(
            f"{path}, disturbance {'on' if on else 'off'}: one-step position error {1e3 * n1:.1f} mm "
            f"({1e3 * k1:.1f} mm with δ known); tracking x {metrics['rmse_x']:.3f} y {metrics['rmse_y']:.3f}"
            f"{' FAILED' if log.failed else ''}",
            file=sys.stderr,
            flush=True,
        )
    return entry


def measure(
    cfg: Config,
    paths: list[str],
    horizon: int,
    progress: bool = True,
    fit_laps: int = 6,
    test_laps: int = 2,
    seeds: int = 1,
) -> dict:
    """Drive each path with the disturbance on and off and measure the nominal model's errors;
    with ``fit_laps`` > 0 also the decomposition of its H-step error on each path
    (:mod:`experiments.analysis.decomposition`), drawn at ``seeds`` decomposition seeds."""
    results, decomposition = [], {}
    for path in paths:
        if fit_laps > 0:
            decomposition[path] = _decomposition(cfg, path, horizon, fit_laps, test_laps, progress, seeds)
        for on in (True, False):
            results.append(_episode_entry(cfg, path, on, horizon, progress))
    report = {"plant": cfg.plant.name, "horizon": horizon, "dt": cfg.vehicle.dt, "results": results}
    if decomposition:
        report["decomposition"] = decomposition
    return report


def table_markdown(report: dict) -> str:
    h = report["horizon"]
    comps = [f"{n} ({u})" for n, u in zip(STATE_NAMES, STATE_UNITS, strict=True)]
    head = ["path", "δ(t)", "model", "steps", "position (m)", *comps]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in report["results"]:
        for model in MODELS:
            for steps in ("1", str(h)):
                m = r["models"][model][steps]
                cells = [r["path"], "on" if r["disturbance"] else "off", model, steps, f"{m['position_rmse']:.4f}"]
                cells += [f"{v:.4f}" for v in m["rmse"]]
                lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if "decomposition" in report:
        lines += [
            f"| path | nominal {h}-step position MSE (m²) | clock_share | state_share | unexplained_share | windows "
            "| state_share per replica | laps failed (fit, test) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for path, d in report["decomposition"].items():
            if d["windows"] == 0:
                cells = ["—", "—", "—", "—", "0", "—"]
            else:
                cells = [f"{d['nominal_mse']:.4f}", *(f"{d[k]:.2f}" for k in SHARES), str(d["windows"])]
                cells.append(", ".join(f"{v:.2f}" for v in d.get("state_share_per_replica", [])) or "—")
                if d.get("seeds", 1) > 1:  # the spread over decomposition seeds, beside the replicas'
                    per_seed = ", ".join(f"{v:.2f}" for v in d["state_share_per_seed"])
                    cells[-1] += f"; per seed ({d['seeds']}): {per_seed}"
            cells.append(f"{d['fit_laps_failed']} of {d['fit_laps']}, {d['test_laps_failed']} of {d['test_laps']}")
            lines.append(f"| {path} | " + " | ".join(cells) + " |")
        first = next(iter(report["decomposition"].values()))
        lines += [
            "",
            f"The decomposition (δ(t) as configured): of the bicycle's {h}-step position MSE from the branches of "
            f"{first['test_laps']} held-out laps (at phases no fit lap ran under, each branch driven open loop by "
            f"another lap's controls plus Σ-noise, {first.get('replicas', 0)} times, each in another world placed at "
            "its start's state and time (0: in the held-out lap's own, whose δ(t) its start state carries)), "
            "`clock_share` is what knowing δ(t) removes and `state_share` what "
            f"a regressor of the one-step residual on the state and control removes ({first['regressor']}; sees "
            f"{first['features']}; fitted on D_rand and on {first['fit_laps']} Σ-perturbed nominal-MPPI laps at other "
            "phases, branched like the held-out ones into other worlds where the plant can be placed): the ceiling "
            "of a state-only residual. `unexplained_share` = 1 − the two (negative where both "
            "explain the same part).",
            "",
        ]
    lines.append(
        f"RMSE over every step of one episode per row; `steps` = 1 (one control period, {report['dt']} s) or H = {h} "
        "(the bicycle rolled out open loop under the applied controls). `delta-known`: the bicycle plus the realised "
        "δ(t) — what is left there is the plant's own mismatch (slip, servo lag, limits), not the clock's."
    )
    return "\n".join(lines) + "\n"


def table_csv(report: dict) -> str:
    lines = ["path,disturbance,model,steps,position_rmse," + ",".join(f"{n}_rmse" for n in STATE_NAMES)]
    for r in report["results"]:
        for model in MODELS:
            for steps, m in r["models"][model].items():
                values = ",".join(f"{v:.6g}" for v in m["rmse"])
                lines.append(f"{r['path']},{int(r['disturbance'])},{model},{steps},{m['position_rmse']:.6g},{values}")
    return "\n".join(lines) + "\n"


def plot(report: dict, file: FilePath) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = report["results"]
    paths = list(dict.fromkeys(r["path"] for r in results))
    h = str(report["horizon"])
    fig, axes = plt.subplots(len(paths), 4, figsize=(15, 3.2 * len(paths)), squeeze=False)
    for row, path in enumerate(paths):
        for r in (r for r in results if r["path"] == path):
            for model, style in zip(MODELS, ("-", "--"), strict=True):
                label = f"δ {'on' if r['disturbance'] else 'off'}, {model}"
                color = "C3" if r["disturbance"] else "C0"
                for col, (steps, key) in enumerate(
                    (
                        ("1", "by_speed"),
                        ("1", "by_lateral_acceleration"),
                        (h, "by_speed"),
                        (h, "by_lateral_acceleration"),
                    )
                ):
                    bins = r["models"][model][steps][key]
                    centre = [0.5 * (b["low"] + b["high"]) for b in bins]
                    pos = [np.hypot(b["rms"][X], b["rms"][Y]) for b in bins]
                    axes[row, col].plot(centre, pos, style, color=color, marker="o", ms=3, label=label)
        for col, (steps, xlabel) in enumerate(
            (("1", "speed (m/s)"), ("1", "|lateral acceleration| (m/s²)"), (h, "speed (m/s)"), (h, "|a_y| (m/s²)"))
        ):
            ax = axes[row, col]
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"position error, {steps} step{'s' if steps != '1' else ''} (m)")
            ax.set_title(f"{path}: {steps}-step", fontsize=9)
            ax.grid(alpha=0.3)
        axes[row, 0].legend(fontsize=7)
    fig.suptitle(f"nominal kinematic model on {report['plant']}: prediction error (RMS per bin)")
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)


def write_mismatch(
    cfg: Config,
    out: FilePath,
    paths: list[str],
    horizon: int | None = None,
    fit_laps: int = 6,
    test_laps: int = 2,
    seeds: int = 1,
) -> dict:
    """``mismatch`` into a new directory: mismatch.md, mismatch.csv, mismatch.json, mismatch.png, config.toml."""
    import torch

    check_out_dir(out)
    torch.set_num_threads(cfg.threads)
    report = measure(cfg, paths, horizon or cfg.mppi.horizon, fit_laps=fit_laps, test_laps=test_laps, seeds=seeds)
    with atomic_dir(out) as tmp:
        (tmp / "config.toml").write_text(dumps(cfg))
        (tmp / "mismatch.md").write_text(table_markdown(report))
        (tmp / "mismatch.csv").write_text(table_csv(report))
        (tmp / "mismatch.json").write_text(json_dumps(report))
        plot(report, tmp / "mismatch.png")
    return report
