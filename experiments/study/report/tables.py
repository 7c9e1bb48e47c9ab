"""The study's tables, each ``(head, body)`` of strings: Table II in the paper's layout, every
controller (full), the transfer table, the training table, the floor and the map of who wins
where; written as Markdown and CSV."""

from __future__ import annotations

from controllers.families.learned import residual_kind
from controllers.registry import NOMINAL
from experiments.configuration.config import Config
from experiments.study.report.aggregate import TABLE_METRICS, evaluation_label, find_row, transfer_rows
from experiments.study.report.comparisons import floor_for, paired_with, ratio_text
from experiments.study.vocabulary import OBSERVER, PAPER, PAPER_MODEL, PHASES, TRANSFER_MODEL

PAPER_TABLE_II = {
    "ellipse": {"mppi": (0.589, 0.557, 0.231), "icode-mppi": (0.448, 0.171, 0.244)},
    "sine": {"mppi": (0.681, 0.314, 0.214), "icode-mppi": (0.587, 0.213, 0.266)},
    "figure8": {"mppi": (0.655, 0.589, 0.259), "icode-mppi": (0.442, 0.216, 0.267)},
}
"""The paper's Table II (X, Y, yaw RMSE): kinematic bicycle with δ(t), trained and tested under
the same δ(t), one run each (reference/icode-mppi-paper.tex)."""


PATH_TITLES = {"ellipse": "Ellipse", "sine": "Sine-wave", "figure8": "Figure-8"}


PAPER_PLANT = "kinematic"


ICODE = "icode-mppi"


def cell(stat: dict, digits: int = 3) -> str:
    if stat["mean"] is None:
        return "—"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def markdown(head: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def csv_text(head: list[str], body: list[list[str]]) -> str:
    def quote(c: str) -> str:
        return f'"{c}"' if "," in c or '"' in c else c

    return "\n".join(",".join(quote(c) for c in line) for line in [head, *body]) + "\n"


def table2(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The paper's Table II layout: per plant and path, MPPI against ICODE-MPPI — the paper's
    published numbers (kinematic plant only), ours at the paper's phase (the paper-protocol model
    on ``study.paper_protocol`` plants, else the transfer model), ours over unseen phases (the
    transfer model)."""
    study = cfg.study
    head = ["Plant", "Trajectory", "Method", "X Error (m)", "Y Error (m)", "Yaw Error (rad)", "Runs"]
    body = []
    methods = [c for c in (NOMINAL, ICODE) if c in study.controllers]
    for plant in study.keys:
        for path in study.paths:
            title = PATH_TITLES.get(path, path)
            if plant == PAPER_PLANT and path in PAPER_TABLE_II:
                for c in (NOMINAL, ICODE):
                    x, y, yaw = PAPER_TABLE_II[path][c]
                    body.append(
                        [plant, title, f"{_method(c)} (paper)", f"{x:.3f}", f"{y:.3f}", f"{yaw:.3f}", "published"]
                    )
            for evaluation, label in ((PAPER, "paper's realisation"), (PHASES, "unseen conditions")):
                for c in methods:
                    learned = residual_kind(c) is not None
                    paper_model = evaluation == PAPER and study.on_paper_protocol(plant)
                    r = find_row(
                        rows,
                        plant=plant,
                        path=path,
                        controller=c,
                        evaluation=evaluation,
                        trained_on=path if learned else "",
                        model=(PAPER_MODEL if paper_model else TRANSFER_MODEL) if learned else "",
                    )
                    if r is None:
                        continue
                    runs = runs_text(r)
                    body.append(
                        [
                            plant,
                            title,
                            f"{_method(c)}, {label}",
                            *(cell(r[k]) for k in ("rmse_x", "rmse_y", "rmse_yaw")),
                            runs,
                        ]
                    )
    return head, body


def runs_text(r: dict) -> str:
    """What a row's mean ± std is over: its seeds, or ``T training seeds × S seeds`` where a learned
    controller has several (the std is then over the training seeds), and its lost and errored runs."""
    seeds = f"{r['seeds']} seed{'s' if r['seeds'] > 1 else ''}"
    if len(r.get("training_seeds", [])) > 1:
        seeds = f"{len(r['training_seeds'])} training seeds × {seeds}"
    lost = f", {r['lost']} lost" if r.get("lost") else ""
    return seeds + lost + (f", {r['errors']} errors" if r["errors"] else "")


def _method(controller: str) -> str:
    return {NOMINAL: "MPPI", ICODE: "ICODE-MPPI"}.get(controller, controller)


def full_table(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Every controller on its own path, at the paper's phase and over unseen phases: each metric's
    mean ± std over the runs not lost (over training seeds where there are several)."""
    head = ["Plant", "Trajectory", "Evaluation", "Method", *(label for _, label in TABLE_METRICS), "Runs", "Failed",
            "Lost", "Errors"]  # fmt: skip
    body = []
    for r in rows:
        if r["trained_on"] not in ("", r["path"]) or r["evaluation"] not in ("phases", "paper"):
            continue
        cells = [r["plant"], r["path"], evaluation_label(r), r["controller"]]
        cells += [cell(r[k]) for k, _ in TABLE_METRICS]
        cells += [runs_text({**r, "lost": 0, "errors": 0}), f"{r['failed']}/{r['runs']}", f"{r['lost']}/{r['runs']}"]
        cells.append(str(r["errors"]))
        body.append(cells)
    return head, body


def _pair(x: float | None, y: float | None) -> str:
    return "—" if x is None or y is None else f"{x:.2f} / {y:.2f}"


def _count(n: int | None) -> str:
    return "—" if n is None else str(n)


def _shares(d: dict | None) -> str:
    if d is None or d.get("state_share") is None or d.get("clock_share") is None:
        return "—"
    return f"{d['state_share']:.2f} / {d['clock_share']:.2f}"


def transfer_table(
    cfg: Config, rows: list[dict], decompositions: dict | None = None, comparisons: list[dict] | None = None
) -> tuple[list[str], list[list[str]]]:
    """Each learned row against nominal MPPI and the observer — X / Y ratios of the means, and the
    paired position ratio with its 95% interval (``comparisons``) — beside the decomposition of its
    plant and path (``decompositions``: (plant, path) → ``decompose``'s answer): what a
    state-only residual could remove of the bicycle's H-step error there, and what δ(t) is of it."""
    decompositions, comparisons = decompositions or {}, comparisons or []
    head = [
        "Plant", "Evaluation", "Trajectory", "Trained on", "Method", "X / Y RMSE (m)",
        "X / Y ÷ mppi", "X / Y ÷ dob-mppi", "Position ÷ mppi, paired [95% CI]", "Position ÷ dob-mppi, paired [95% CI]",
        "Steer-rate std ÷ mppi", "Fallback share", "Lost", "Lost: mppi / dob-mppi", "State / clock share",
    ]  # fmt: skip
    body = []
    for t in transfer_rows(cfg, rows):
        r = t["row"]
        xy = "—" if r["rmse_x"]["mean"] is None else f"{r['rmse_x']['mean']:.3f} / {r['rmse_y']['mean']:.3f}"
        steer = "—" if t["steer_vs_nominal"] is None else f"{t['steer_vs_nominal']:.2f}"
        fb = "—" if r["fallback_fraction"]["mean"] is None else f"{r['fallback_fraction']['mean']:.0%}"
        body.append([
            r["plant"], f"{t['kind']}: {t['label']}", r["path"], r["trained_on"], r["controller"], xy,
            _pair(*t["vs_nominal"]), _pair(*t["vs_observer"]),
            *(ratio_text(paired_with(comparisons, r, b)) for b in (NOMINAL, OBSERVER)), steer, fb,
            f"{r['lost']}/{r['runs']}" + (f" ({r['errors']} errors)" if r["errors"] else ""),
            f"{_count(t['nominal_lost'])} / {_count(t['observer_lost'])}",
            _shares(decompositions.get((r["plant"], r["path"]))),
        ])  # fmt: skip
    return head, body


def _number(rep: dict, key: str, digits: int) -> str:
    return "—" if rep.get(key) is None else f"{rep[key]:.{digits}f}"


def decomposition_table(plan_, store) -> tuple[list[str], list[list[str]]]:
    """Per plant and path: the bicycle's H-step position MSE on held-out laps and its shares —
    what knowing δ(t) removes, what a state-only regressor removes (the ceiling of a learned
    state-only residual), the rest (``experiments.analysis.decomposition``); the shares ± their
    standard deviation over the replicas (each its own draw of test worlds) and, at several
    decomposition seeds, over the seeds (each its own draw of fit laps, regressor and worlds)."""
    head = ["Plant", "Trajectory", "Nominal H-step MSE (m²)", "Clock share", "State share", "Unexplained",
            "Replicas", "Windows", "Failed laps: fit / test"]  # fmt: skip
    body = []
    for name, d in plan_.decompositions.items():
        err, rep = store.error("decomposition", name), store.decomposition(name)
        if rep is None:
            body.append([d.plant, d.path, f"ERROR {err}" if err else "not run", *["—"] * 6])
            continue
        shares = [_number(rep, k, 2) for k in ("clock_share", "state_share", "unexplained_share")]
        for i, k in enumerate(("clock_share", "state_share")):
            if shares[i] != "—" and isinstance(rep.get(f"{k}_std"), (int, float)):
                shares[i] += f" ± {rep[f'{k}_std']:.2f}"
            if shares[i] != "—" and isinstance(rep.get(f"{k}_seed_std"), (int, float)):
                shares[i] += f" (seeds ± {rep[f'{k}_seed_std']:.2f})"
        replicas = str(rep.get("replicas", 1)) + (f" × {rep['seeds']} seeds" if rep.get("seeds", 1) > 1 else "")
        body.append([d.plant, d.path, _number(rep, "nominal_mse", 4), *shares, replicas,
                     str(rep["windows"]), f"{rep['fit_laps_failed']} / {rep['test_laps_failed']}"])  # fmt: skip
    return head, body


def _horizon(rep: dict, source: str) -> str:
    h = rep["held_out"].get(source, {}).get("position_rmse_h") or {}
    if not h:
        return "—"
    return f"{h['learned']:.3f} / {h['nominal']:.3f} ({h['learned'] / max(h['nominal'], 1e-12):.2f}×)"


def _branched(rep: dict) -> str:
    """The held-out task laps' H-step position RMSE on branches whose controls do not depend on the
    lap's realisation (learned ÷ bicycle; ``other``: the branches under another realisation), with
    the leak: the closed-loop ratio over the branched one (< 1: the laps' own controls flatter the model)."""
    h, parts = rep["held_out"].get("D_task", {}), []
    for suffix, name in (("", "own"), ("_other", "other")):
        b, leak = h.get(f"position_rmse_h_branched{suffix}"), h.get(f"control_leak{suffix}")
        if b and leak:
            parts.append(f"{name} {b['ratio']:.2f}× (leak {leak['ratio_of_ratios']:.2f})")
    return "; ".join(parts) or "—"


def training_table(plan_, store) -> tuple[list[str], list[list[str]]]:
    """Per trained model: its protocol and inputs, the task episode of each aggregation round
    (X / Y RMSE, fallback share), the held-out one-step error against the nominal model, the H-step
    position RMSE (learned / bicycle, m) on the held-out task laps and D_rand episodes and, free of
    the laps' own controls, on the task laps' branches (:func:`_branched`), the gate β,
    and what the acceptance against ``dob-mppi`` kept of ICODE under the observer and of the online
    head (1: kept; 0: that controller is ``dob-mppi``; —: not tested). (Wall times are timings, not
    results: they are in ``summary.json``, so that the tables are functions of config and seeds.)"""
    head = [
        "Plant", "Trajectory", "Residual", "Protocol", "Training seed", "Inputs", "Rounds: task X / Y (fallback)",
        "One-step, held-out D_rand", "One-step, held-out task laps", "H-step position RMSE, held-out task laps",
        "H-step, held-out task-lap branches (leak-free)", "H-step position RMSE, held-out D_rand",
        "Gate β (x, y, θ, v, δ)", "Kept against dob-mppi (ICODE + observer / head)",
    ]  # fmt: skip
    body = []
    for key, t in plan_.trainings.items():
        err = store.error("train", key)
        if err is not None or not store.done("train", key):
            body.append([t.plant, t.path, t.kind, t.protocol, str(t.seed), f"ERROR {err}" if err else "not run",
                         *["—"] * 8])  # fmt: skip
            continue
        rep = store.training(key)
        try:
            rounds = []
            for entry in rep["rounds"][1:]:
                ep = entry["task_episode"]
                rounds.append(
                    f"{ep['rmse_x']:.2f} / {ep['rmse_y']:.2f} ({ep['fallback_fraction']:.0%})"
                    + (" FAILED" if ep["failed"] else "")
                )
            held = [
                f"{-rep['held_out'][s]['normalised_reduction']:+.0%}" if s in rep["held_out"] else "—"
                for s in ("D_rand", "D_task")
            ]
            cells = [rep["inputs"], "; ".join(rounds) or "—", *held, _horizon(rep, "D_task"), _branched(rep)]
            cells.append(_horizon(rep, "D_rand"))
            cells.append(", ".join(f"{b:g}" for b in rep["gate"]))
            accepted = rep.get("acceptance") or {}
            cells.append(
                " / ".join(f"{accepted[k]['scale']:g}" if k in accepted else "—" for k in ("observed", "adapted"))
            )
        except (KeyError, TypeError, ValueError, IndexError, AttributeError):  # edited by hand, not by `train`
            cells = ["—", "damaged training.json", *["—"] * 7]
        body.append([t.plant, t.path, t.kind, t.protocol, str(t.seed), *cells])
    return head, body


FLOOR_HEAD = ["Plant", "Scenario", "Path", "Evaluation", "Baseline", "Conditions (baseline lost)",
              "Exact model ÷ baseline", "Learned ÷ baseline (each learned controller, its model's path)"]  # fmt: skip


def floor_table(floors: list[dict], comparisons: list[dict], transfer_phases: bool) -> tuple[list[str], list]:
    """The exact model (nominal MPPI on a plant its model describes exactly, at each baseline
    run's task: MPPI's own error) against each baseline, beside every learned controller against
    the same baseline in the same cell — the share of the baseline's error that any model could
    remove, then what the learned ones did remove."""
    body = []
    for f in floors:
        learned = [c for c in comparisons if floor_for(c, [f], transfer_phases) is f]
        text = "; ".join(
            f"{c['controller']}" + (f" ({c['trained_on']}'s)" if c["trained_on"] not in ("", c["path"]) else "")
            + (" (paper model)" if c["model"] == PAPER_MODEL else "") + f" {ratio_text(c)}" for c in learned
        )  # fmt: skip
        runs = f"{f['conditions']} ({f['baseline_lost']})"
        cell_ = [f["plant"], f["scenario"], f["path"], f["evaluation"], f["baseline"]]
        body.append([*cell_, runs, ratio_text(f), text or "—"])
    return FLOOR_HEAD, body
