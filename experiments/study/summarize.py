"""``mjx-vehicle summarize STUDY_DIR``: the tables of a study directory (one aggregator:
:mod:`experiments.study.report`), and what its trained models learned (``--models``, ``--sensitivity``,
``--rounds``, which read every ``model.pt`` / ``training.json`` under the directory given — a
study's ``models/`` cache, or a ``train`` output)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from experiments.configuration.config import loads
from mjx_vehicle.conventions import POSE, SPEED, STEER


def load_study(root: Path):
    """``(cfg, plan, store, plant_configs)`` of the study directory ``root`` (as ``study`` wrote it)."""
    from experiments.study.plan import plan, written_revision
    from experiments.study.store import Store
    from mjx_vehicle.errors import UsageError

    cfg_file = root / "config.toml"
    if not cfg_file.is_file():
        raise UsageError(f"{root} holds no study (no config.toml)")

    def text(file: Path) -> str:
        try:
            return file.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{root} is not a whole study: cannot read {file.relative_to(root)} ({exc})") from None

    cfg = loads(text(cfg_file))
    plant_configs = {p: loads(text(root / "configs" / f"{p}.toml")) for p in cfg.study.keys}
    return cfg, plan(cfg, plant_configs, written_revision(root)), Store(root, root / "models"), plant_configs


def summarize(root: Path) -> str:
    """Table II (the paper's layout), the transfer table and the full table of a study directory,
    recomputed from its episodes (runs that have not finished yet count as errors)."""
    from experiments.study.report.aggregate import aggregate
    from experiments.study.report.comparisons import comparisons
    from experiments.study.report.tables import full_table, markdown, table2, transfer_table

    cfg, plan_, store, _ = load_study(root)
    rows = aggregate(plan_, store)
    compared = comparisons([m for m in (store.metrics(n) for n in plan_.episodes) if m is not None])
    decompositions = {(d.plant, d.path): store.decomposition(n) for n, d in plan_.decompositions.items()}
    tables = (
        ("Table II", table2(cfg, rows)),
        ("Transfer", transfer_table(cfg, rows, decompositions, compared)),
        ("All controllers", full_table(cfg, rows)),
    )
    return "\n".join(f"## {title}\n\n" + markdown(*table) for title, table in tables)


def _trained(root: Path):
    """``(cfg, residual, header, data)`` of every ``train`` output (model.pt, config.toml,
    dataset.npz) under ``root``, in path order."""
    from controllers.checkpoint import load_checkpoint
    from controllers.transitions import Transitions

    for model_file in sorted(root.rglob("model.pt")):
        cfg = loads((model_file.parent / "config.toml").read_text())
        residual, header = load_checkpoint(model_file)
        data, _ = Transitions.load(model_file.parent / "dataset.npz")
        yield cfg, residual, header, data


def held_out(root: Path) -> str:
    """Held-out one-step error of every ``model.pt`` under ``root`` (D_rand: the same split as its
    training; D_task: its held-out laps), learned vs nominal."""
    from controllers.models import PredictiveModel, learned_model
    from controllers.trainer import RANDOM, TASK, Trainer, error_report
    from controllers.transitions import HELD_OUT

    lines = [
        "| plant | path | residual | D_rand: one-step error vs nominal | D_task: one-step error vs nominal "
        "| training seed |",
        "|---|---|---|---|---|---|",
    ]
    for cfg, residual, header, data in _trained(root):
        laps = data.episode >= HELD_OUT
        _, val = Trainer(cfg.vehicle, cfg.training, cfg.seed, progress=False).split(data.select(~laps), laps.any())
        held = laps.copy()
        held[np.flatnonzero(~laps)[val]] = True
        cells = []
        for source in (RANDOM, TASK):
            rep = error_report(
                learned_model(cfg.vehicle, residual, cfg.training.hold),
                PredictiveModel(cfg.vehicle),
                data.select(held & (data.source == source)),
                cfg.vehicle.dt,
            )
            cells.append(f"{-rep['normalised_reduction']:+.0%}" if rep else "—")
        lines.append(
            f"| {cfg.plant.name} | {cfg.path.name} | {header['kind']} | {cells[0]} | {cells[1]} | {cfg.seed} |"
        )
    return "\n".join(lines) + "\n"


# A typical excursion of one MPPI sample from the task trajectory in speed and steering; the
# control moves by one noise standard deviation of MPPI's Σ (the config's mppi.noise_cov).
EXCURSIONS = (("speed", SPEED, 0.5), ("steer", STEER, 0.1))


def input_sensitivity(residual, data, noise_cov) -> dict[str, float]:
    """How far ``residual``'s pose output (x, y, θ) moves on ``data``'s transitions when speed,
    steering or the control moves by a typical MPPI-sample excursion (:data:`EXCURSIONS`, and
    ±√``noise_cov`` for the control), in units of the residual's own RMS there (mean over x, y, θ
    and over + and −)."""
    from controllers.residuals.inputs import data_context

    x, u = torch.as_tensor(data.x, dtype=torch.float32), torch.as_tensor(data.u, dtype=torch.float32)
    context = data_context(residual, data)

    def pose(xx, uu):
        with torch.no_grad():
            out = residual(xx, uu, *context)
        return out[:, POSE].double().cpu().numpy()

    base = pose(x, u)
    size = np.sqrt((base**2).mean(0)).clip(min=1e-12)

    def moved(pairs) -> float:
        return float(np.mean([np.sqrt(((pose(xx, uu) - base) ** 2).mean(0)) / size for xx, uu in pairs]))

    out = {}
    for name, i, d in EXCURSIONS:
        up, down = x.clone(), x.clone()
        up[:, i] += d
        down[:, i] -= d
        out[name] = moved(((up, u), (down, u)))
    du = torch.tensor(np.sqrt(noise_cov), dtype=torch.float32)
    out["control"] = moved(((x, u + du), (x, u - du)))
    return out


def sensitivity(root: Path) -> str:
    """:func:`input_sensitivity` of every ``model.pt`` under ``root`` on its own task transitions.
    With the kinematic plant and an additive δ(t) the true residual does not depend on speed,
    steering or control at all: anything above 0 was learned from correlations along the task, and
    it is what MPPI's samples can exploit."""
    from controllers.transitions import TASK

    lines = [
        "| plant | path | residual | features | speed ±0.5 m/s | steer ±0.1 rad | control ±1σ | training seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cfg, residual, header, data in _trained(root):
        task = data.select(data.source == TASK)
        if len(task) == 0:
            continue
        s = input_sensitivity(residual, task, cfg.mppi.noise_cov)
        lines.append(
            f"| {cfg.plant.name} | {cfg.path.name} | {header['kind']} | {', '.join(header['features'])} | "
            + " | ".join(f"{s[k]:.0%}" for k in ("speed", "steer", "control"))
            + f" | {cfg.seed} |"
        )
    return "\n".join(lines) + "\n"


def rounds(root: Path) -> str:
    """The task episode of every aggregation round of each ``training.json`` under ``root``: X / Y
    RMSE (m) and the guard's fallback share, the training seed, and the training's wall time."""
    files = sorted(root.rglob("training.json"))
    reports = [json.loads(f.read_text()) for f in files]
    seeds = [loads((f.parent / "config.toml").read_text()).seed for f in files]
    n = max((len(r["rounds"]) - 1 for r in reports), default=0)
    lines = [
        "| plant | path | residual | training seed | "
        + " | ".join(f"round {i}" for i in range(1, n + 1))
        + " | train wall time (s) |",
        "|" + "---|" * (n + 5),
    ]
    for r, seed in zip(reports, seeds, strict=True):
        cells = []
        for entry in r["rounds"][1:]:
            ep = entry["task_episode"]
            fail = " FAILED" if ep["failed"] else ""
            cells.append(f"{ep['rmse_x']:.2f} / {ep['rmse_y']:.2f} ({ep['fallback_fraction']:.0%}){fail}")
        cells += ["—"] * (n - len(cells))
        lines.append(
            f"| {r['plant']} | {r['path']} | {r['kind']} | {seed} | " + " | ".join(cells) + f" | {r['wall_s']:.0f} |"
        )
    return "\n".join(lines) + "\n"


MODES = {"models": "held_out", "sensitivity": "sensitivity", "rounds": "rounds"}
"""``summarize --what``: a study's tables (the default), or what its trained models learned."""


def add_arguments(p) -> None:
    """``mjx-vehicle summarize``'s arguments."""
    p.add_argument("dir", type=Path, help="a study directory, or (with --what) a directory of trained models")
    p.add_argument(
        "--what", choices=["tables", *MODES], default="tables",
        help="tables (a study's; the default), models (held-out errors), sensitivity (input sensitivity), "
        "rounds (each aggregation round)",
    )  # fmt: skip
    p.add_argument(
        "--publish", type=Path, metavar="DOCS_DIR",
        help="write the study's tables, findings and map into DOCS_DIR (e.g. docs/results/NAME), recomputed "
        "from its summary.json, which goes with them",
    )  # fmt: skip
    p.add_argument(
        "--command", dest="study_command", default="",
        help="with --publish: the command that ran the study (and where, when), for its README",
    )  # fmt: skip


def command(args) -> int:
    """``mjx-vehicle summarize``: the Markdown on stdout."""
    from mjx_vehicle.errors import UsageError

    if not args.dir.is_dir():
        raise UsageError(f"{args.dir} is not a directory")
    if args.publish is not None:
        from experiments.study.publish import publish

        files = publish(args.dir, args.publish, args.study_command)
        print(f"published {len(files)} files into {args.publish}")
        return 0
    print((summarize if args.what == "tables" else globals()[MODES[args.what]])(args.dir), end="")
    return 0
