"""A study's outputs, all computed from its directory: tables (the paper's Table II layout, the full
table, the transfer table, the training table), the paper's figures, the "where ICODE-MPPI loses"
findings and ``report.html`` — one self-contained page (images inline, videos linked)."""

from __future__ import annotations

import base64
import html
import json
from collections import defaultdict
from pathlib import Path as FilePath

import numpy as np

from controllers.registry import LEARNED, NOMINAL
from experiments.config import Config, dumps
from mjx_vehicle.io import atomic_path, atomic_write_text, json_dumps

TABLE_METRICS = (
    ("rmse_x", "X error (m)"),
    ("rmse_y", "Y error (m)"),
    ("rmse_yaw", "Yaw error (rad)"),
    ("rmse_position", "Position RMSE (m)"),
    ("cross_track_rmse", "Cross-track RMSE (m)"),
    ("cross_track_max", "Cross-track max (m)"),
    ("steer_rate_std", "Steer-rate std (rad/s)"),
    ("accel_rate_std", "Accel-rate std (m/s³)"),
    ("fallback_fraction", "Fallback share"),
)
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
SMOOTHNESS_LIMIT = 1.1  # a learned controller's steer-rate std above this × nominal's is reported


def _stat(values: list) -> dict:
    v = np.array([np.nan if x is None else x for x in values], dtype=float)
    if not np.isfinite(v).any():
        return {"mean": None, "std": None}
    return {"mean": float(np.nanmean(v)), "std": float(np.nanstd(v))}


def aggregate(plan_, store) -> list[dict]:
    """One row per (plant, path, controller, evaluation, trained_on) in plan order: mean and std
    over the seeds that ran of every table metric, with counts of seeds, failed and errored runs."""
    groups: dict[tuple, list] = defaultdict(list)
    for name, ep in plan_.episodes.items():
        groups[ep.group].append(name)
    rows = []
    for (plant, path, controller, evaluation, trained_on), names in groups.items():
        runs = [store.metrics(n) for n in names]
        ok = [r for r in runs if r is not None]
        row = {
            "plant": plant,
            "path": path,
            "controller": controller,
            "evaluation": evaluation,
            "trained_on": trained_on,
            "seeds": len(names),
            "failed": sum(bool(r["failed"]) for r in ok),
            "errors": len(names) - len(ok),
            "episodes": names,
        }
        for key, _ in TABLE_METRICS:
            row[key] = _stat([r.get(key) for r in ok])
        rows.append(row)
    return rows


def _cell(stat: dict, digits: int = 3) -> str:
    if stat["mean"] is None:
        return "—"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def evaluation_label(row: dict) -> str:
    from experiments.study import PAPER, PHASES

    if row["evaluation"] == PHASES:
        return f"{row['seeds']} unseen phase{'s' if row['seeds'] > 1 else ''}"
    if row["evaluation"] == PAPER and row["trained_on"] and row["trained_on"] != row["path"]:
        return f"model from {row['trained_on']}"
    if row["evaluation"] == PAPER:
        return "paper's phase"
    return row["evaluation"].partition(":")[2]


def _find(rows: list[dict], **match) -> dict | None:
    for r in rows:
        if all(r[k] == v for k, v in match.items()):
            return r
    return None


def _markdown(head: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def _csv(head: list[str], body: list[list[str]]) -> str:
    def quote(c: str) -> str:
        return f'"{c}"' if "," in c or '"' in c else c

    return "\n".join(",".join(quote(c) for c in line) for line in [head, *body]) + "\n"


def table2(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The paper's Table II layout: per plant and path, MPPI against ICODE-MPPI — the paper's
    published numbers (kinematic plant only), ours at the paper's phase, ours over unseen phases."""
    from experiments.study import PAPER, PHASES

    study = cfg.study
    head = ["Plant", "Trajectory", "Method", "X Error (m)", "Y Error (m)", "Yaw Error (rad)", "Runs"]
    body = []
    methods = [c for c in (NOMINAL, ICODE) if c in study.controllers]
    for plant in study.plants:
        for path in study.paths:
            title = PATH_TITLES.get(path, path)
            if plant == PAPER_PLANT and path in PAPER_TABLE_II:
                for c in (NOMINAL, ICODE):
                    x, y, yaw = PAPER_TABLE_II[path][c]
                    body.append(
                        [plant, title, f"{_method(c)} (paper)", f"{x:.3f}", f"{y:.3f}", f"{yaw:.3f}", "published"]
                    )
            for evaluation, label in ((PAPER, "paper's phase"), (PHASES, "unseen phases")):
                for c in methods:
                    r = _find(
                        rows,
                        plant=plant,
                        path=path,
                        controller=c,
                        evaluation=evaluation,
                        trained_on=path if c in LEARNED else "",
                    )
                    if r is None:
                        continue
                    runs = (
                        f"{r['seeds']} seed{'s' if r['seeds'] > 1 else ''}"
                        + (f", {r['failed']} failed" if r["failed"] else "")
                        + (f", {r['errors']} errors" if r["errors"] else "")
                    )
                    body.append(
                        [
                            plant,
                            title,
                            f"{_method(c)}, {label}",
                            *(_cell(r[k]) for k in ("rmse_x", "rmse_y", "rmse_yaw")),
                            runs,
                        ]
                    )
    return head, body


def _method(controller: str) -> str:
    return {NOMINAL: "MPPI", ICODE: "ICODE-MPPI"}.get(controller, controller)


def full_table(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Every controller on its own path, at the paper's phase and over unseen phases."""
    head = ["Plant", "Trajectory", "Evaluation", "Method", *(label for _, label in TABLE_METRICS), "Failed", "Errors"]
    body = []
    for r in rows:
        if r["trained_on"] not in ("", r["path"]) or r["evaluation"] not in ("phases", "paper"):
            continue
        cells = [r["plant"], r["path"], evaluation_label(r), r["controller"]]
        cells += [_cell(r[k]) for k, _ in TABLE_METRICS]
        cells += [f"{r['failed']}/{r['seeds']}", str(r["errors"])]
        body.append(cells)
    return head, body


def _ratio(a: dict, b: dict | None, key: str) -> float | None:
    if b is None or a[key]["mean"] is None or b[key]["mean"] in (None, 0.0):
        return None
    return a[key]["mean"] / b[key]["mean"]


def _pair(x: float | None, y: float | None) -> str:
    return "—" if x is None or y is None else f"{x:.2f} / {y:.2f}"


def transfer_rows(cfg: Config, rows: list[dict]) -> list[dict]:
    """Each learned controller under each evaluation with its X and Y RMSE ratios against nominal
    MPPI and against the observer (``dob-mppi``) in the same evaluation on the same plant and path."""
    from experiments.study import OBSERVER, PAPER

    out = []
    for r in rows:
        if r["controller"] not in LEARNED:
            continue
        evaluation = r["evaluation"]
        base = {"plant": r["plant"], "path": r["path"], "evaluation": evaluation, "trained_on": ""}
        nominal = _find(rows, controller=NOMINAL, **base)
        observer = _find(rows, controller=OBSERVER, **base)
        if evaluation == PAPER and r["trained_on"] != r["path"]:
            kind = "(c) path not trained on"
        elif evaluation == PAPER:
            kind = "(a) trained δ(t)"
        elif evaluation == "phases":
            kind = "(b) unseen δ(t)"
        else:
            kind = "(d) plant variant"
        out.append(
            {
                "row": r,
                "kind": kind,
                "label": evaluation_label(r),
                "vs_nominal": (_ratio(r, nominal, "rmse_x"), _ratio(r, nominal, "rmse_y")),
                "vs_observer": (_ratio(r, observer, "rmse_x"), _ratio(r, observer, "rmse_y")),
                "position": (_ratio(r, nominal, "rmse_position"), _ratio(r, observer, "rmse_position")),
                "steer_vs_nominal": _ratio(r, nominal, "steer_rate_std"),
                "nominal_failed": nominal["failed"] if nominal else None,
                "observer_failed": observer["failed"] if observer else None,
            }
        )
    order = {"(a) trained δ(t)": 0, "(b) unseen δ(t)": 1, "(c) path not trained on": 2, "(d) plant variant": 3}
    return sorted(out, key=lambda t: (t["row"]["plant"], order[t["kind"]], t["row"]["controller"]))


def _count(n: int | None) -> str:
    return "—" if n is None else str(n)


def transfer_table(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    head = [
        "Plant", "Evaluation", "Trajectory", "Trained on", "Method", "X / Y RMSE (m)",
        "X / Y ÷ mppi", "X / Y ÷ dob-mppi", "Position ÷ mppi / ÷ dob-mppi", "Steer-rate std ÷ mppi",
        "Fallback share", "Failed", "Failed: mppi / dob-mppi",
    ]  # fmt: skip
    body = []
    for t in transfer_rows(cfg, rows):
        r = t["row"]
        xy = "—" if r["rmse_x"]["mean"] is None else f"{r['rmse_x']['mean']:.3f} / {r['rmse_y']['mean']:.3f}"
        steer = "—" if t["steer_vs_nominal"] is None else f"{t['steer_vs_nominal']:.2f}"
        fb = "—" if r["fallback_fraction"]["mean"] is None else f"{r['fallback_fraction']['mean']:.0%}"
        body.append([
            r["plant"], f"{t['kind']}: {t['label']}", r["path"], r["trained_on"], r["controller"], xy,
            _pair(*t["vs_nominal"]), _pair(*t["vs_observer"]), _pair(*t["position"]), steer, fb,
            f"{r['failed']}/{r['seeds']}" + (f" ({r['errors']} errors)" if r["errors"] else ""),
            f"{_count(t['nominal_failed'])} / {_count(t['observer_failed'])}",
        ])  # fmt: skip
    return head, body


def training_table(plan_, store) -> tuple[list[str], list[list[str]]]:
    """Per trained model: the task episode of each aggregation round (X / Y RMSE, fallback share)
    and the held-out one-step error against the nominal model. (Wall times are timings, not
    results: they are in ``summary.json``, so that the tables are functions of config and seeds.)"""
    head = [
        "Plant",
        "Trajectory",
        "Residual",
        "Rounds: task X / Y (fallback)",
        "Held-out D_rand",
        "Held-out D_task",
    ]
    body = []
    for key, t in plan_.trainings.items():
        err = store.error("train", key)
        report_file = store.model_dir(key) / "training.json"
        if err is not None or not report_file.is_file():
            body.append([t.plant, t.path, t.kind, f"ERROR {err}" if err else "not run", "—", "—"])
            continue
        rep = json.loads(report_file.read_text())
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
        body.append([t.plant, t.path, t.kind, "; ".join(rounds) or "—", *held])
    return head, body


def where_icode_loses(cfg: Config, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Findings computed from the numbers: per evaluation, how often the ICODE controllers beat
    nominal MPPI and the observer (both X and Y lower), then one row per cell in which an ICODE
    controller is not better than nominal MPPI or than the observer, fails, falls back to the
    nominal model on most steps, or steers more roughly than nominal MPPI."""
    icode = [t for t in transfer_rows(cfg, rows) if LEARNED.get(t["row"]["controller"]) == "icode"]
    if not icode:
        return ["No ICODE controller ran in this study."], []
    summary: dict[tuple, list[int]] = defaultdict(lambda: [0, 0, 0])
    losses = []
    for t in icode:
        r = t["row"]
        (nx, ny), (ox, oy) = t["vs_nominal"], t["vs_observer"]
        count = summary[(t["kind"], r["controller"])]
        count[0] += 1
        count[1] += nx is not None and max(nx, ny) < 1
        count[2] += ox is not None and max(ox, oy) < 1
        reasons = []
        if nx is not None and max(nx, ny) >= 1:
            reasons.append(f"X / Y {nx:.2f} / {ny:.2f} × nominal MPPI")
        if ox is not None and max(ox, oy) >= 1:
            reasons.append(f"X / Y {ox:.2f} / {oy:.2f} × dob-mppi (the observer learns nothing)")
        if r["failed"] or r["errors"]:
            reasons.append(
                f"{r['failed']} of {r['seeds']} episodes failed" + (f", {r['errors']} raised" if r["errors"] else "")
            )
        fb = r["fallback_fraction"]["mean"]
        if fb is not None and fb > 0.5:
            reasons.append(f"the guard used the nominal model on {fb:.0%} of steps")
        s = t["steer_vs_nominal"]
        if s is not None and s > SMOOTHNESS_LIMIT:
            reasons.append(f"steering-rate std {s:.2f} × nominal MPPI's")
        if reasons:
            losses.append([r["controller"], r["plant"], r["path"], f"{t['kind']}: {t['label']}", "; ".join(reasons)])
    lines = [
        f"{kind}, {controller}: better than nominal MPPI (X and Y) in {n_nom} of {n}, "
        f"better than the observer in {n_obs} of {n}."
        for (kind, controller), (n, n_nom, n_obs) in summary.items()
    ]
    return lines, losses


LOSS_HEAD = ["Method", "Plant", "Trajectory", "Evaluation", "Where it loses"]


# ----------------------------------------------------------------------------- figures


def _load(store, name: str):
    from mjx_vehicle.episode import EpisodeLog

    f = store.out / "episodes" / f"{name}.npz"
    return EpisodeLog.load(f) if f.is_file() else None


def write_figures(cfg: Config, plan_, store, plant_configs: dict[str, Config]) -> list[FilePath]:
    """Trajectory overlays and error over time (per plant and path, the paper's phase or the first
    unseen phase), box plots of the absolute X / Y errors and control-rate densities (per plant,
    over the unseen phases)."""
    from experiments.runner import build_path
    from experiments.study import PAPER, PHASES, _with_path
    from mjx_vehicle.metrics import control_rates
    from mjx_vehicle.plotting import plot_error_boxes, plot_error_over_time, plot_rate_densities, plot_trajectory

    study, figures, written = cfg.study, store.out / "figures", []
    for plant in study.plants:
        boxes: dict[str, dict] = {}
        rates: dict[str, list] = defaultdict(list)
        paper_rates: dict[str, list] = defaultdict(list)
        for path in study.paths:
            evaluation, seed = (PAPER, study.paper_seeds[0]) if study.paper_seeds else (PHASES, study.seeds[0])
            logs = {}
            for ep in plan_.episodes.values():
                if (ep.plant, ep.path, ep.evaluation, ep.seed) == (plant, path, evaluation, seed) and ep.trained_on in (
                    "",
                    path,
                ):
                    log = _load(store, ep.name)
                    if log is not None:
                        logs[ep.controller] = log
                        if evaluation == PAPER:
                            paper_rates[ep.controller].append(control_rates(log))
            if logs:
                ref = build_path(_with_path(plant_configs[plant], plan_.path_configs[path]))
                title = f"{path} on {plant} ({'paper' if evaluation == PAPER else 'unseen'} phase, seed {seed})"
                for stem in ("trajectories", "error"):
                    file = figures / f"{stem}_{plant}_{path}.png"
                    with atomic_path(file) as tmp:
                        if stem == "trajectories":
                            plot_trajectory(logs, ref, tmp, title=title)
                        else:
                            plot_error_over_time(logs, tmp, title=f"position error: {title}")
                    written.append(file)
            panel: dict[str, list] = defaultdict(list)
            for ep in plan_.episodes.values():
                if (ep.plant, ep.path, ep.evaluation) == (plant, path, PHASES):
                    log = _load(store, ep.name)
                    if log is None:
                        continue
                    panel[ep.controller].append(np.abs(log.state[:, :2] - log.reference[:, :2]))
                    rates[ep.controller].append(control_rates(log))
            if panel:
                boxes[path] = {c: np.concatenate(v) for c, v in panel.items()}
        if boxes:
            file = figures / f"boxplot_{plant}.png"
            with atomic_path(file) as tmp:
                plot_error_boxes(boxes, tmp, title=f"absolute errors on {plant}, unseen phases (all seeds)")
            written.append(file)
        for stem, got, label in (
            (f"kde_{plant}", rates, "unseen phases"),
            (f"kde_{plant}_paper", paper_rates, "paper's phase"),
        ):
            if got:
                pooled = {
                    c: (np.concatenate([a for a, _ in v]), np.concatenate([s for _, s in v])) for c, v in got.items()
                }
                file = figures / f"{stem}.png"
                with atomic_path(file) as tmp:
                    plot_rate_densities(pooled, tmp, title=f"control-rate densities on {plant}, {label}, all paths")
                written.append(file)
    return written


# ----------------------------------------------------------------------------- the page

CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:24px auto;max-width:1400px;padding:0 16px;color:#222}
table{border-collapse:collapse;margin:8px 0 20px;font-size:12.5px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left}th{background:#f2f2f2}
img{max-width:100%;border:1px solid #ddd;margin:4px 0}pre{background:#f7f7f7;padding:8px;overflow:auto;font-size:12px}
.fig{display:inline-block;vertical-align:top;width:48%;margin-right:1%}li{margin:2px 0}
"""
CHECK = """
window.addEventListener('load', function () {
  var imgs = Array.from(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); }).length;
  document.documentElement.setAttribute('data-images', String(imgs.length));
  document.documentElement.setAttribute('data-broken-images', String(broken));
});
"""


def _html_table(head: list[str], body: list[list[str]]) -> str:
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>" for cells in body)
    return "<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>" + rows + "</table>"


def _list(items) -> str:
    return html.escape(", ".join(items))


def _img(file: FilePath) -> str:
    data = base64.b64encode(file.read_bytes()).decode()
    name = html.escape(file.stem)
    return f'<div class="fig"><img alt="{name}" src="data:image/png;base64,{data}"><br>{name}</div>'


def report_html(
    cfg: Config, tables: dict[str, tuple], findings: list[str], figures: list[FilePath], videos: dict[str, tuple]
) -> str:
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>mjx-vehicle study</title>",
        f"<style>{CSS}</style><script>{CHECK}</script></head><body>",
        "<h1>mjx-vehicle study</h1>",
        f"<p>Plants: {_list(cfg.study.plants)}; paths: {_list(cfg.study.paths)}; "
        f"controllers: {_list(cfg.study.controllers)}; residuals: {_list(cfg.study.residuals) or 'none'}; "
        f"{len(cfg.study.seeds)} unseen-phase seeds, {len(cfg.study.paper_seeds)} at the paper's phase. "
        "Mean ± std over seeds. Every number on this page is computed from the study directory.</p>",
        "<h2>Table II (the paper's layout)</h2>",
        _html_table(*tables["table2"]),
        "<h2>Where ICODE-MPPI loses</h2><ul>" + "".join(f"<li>{html.escape(f)}</li>" for f in findings) + "</ul>",
        _html_table(*tables["losses"]),
        "<h2>Transfer: every learned controller, against nominal MPPI and the observer</h2>",
        _html_table(*tables["transfer"]),
        "<h2>All controllers</h2>",
        _html_table(*tables["full"]),
        "<h2>Training</h2>",
        _html_table(*tables["training"]),
        "<h2>Figures</h2>",
        "".join(_img(f) for f in figures),
        "<h2>Videos</h2><ul>",
    ]
    for name, (file, labels) in videos.items():
        parts.append(f"<li><a href='{html.escape(file)}'>{html.escape(name)}</a> (left to right: {_list(labels)})</li>")
    parts += ["</ul>", "<h2>Config</h2>", f"<pre>{html.escape(dumps(cfg))}</pre>", "</body></html>"]
    return "\n".join(parts)


def write_outputs(cfg: Config, plan_, store, plant_configs: dict[str, Config]) -> dict:
    """Write every table, figure, ``summary.json`` and ``report.html``; returns the summary."""
    out = store.out
    rows = aggregate(plan_, store)
    tables = {
        "table2": table2(cfg, rows),
        "full": full_table(cfg, rows),
        "transfer": transfer_table(cfg, rows),
        "training": training_table(plan_, store),
    }
    findings, losses = where_icode_loses(cfg, rows)
    tables["losses"] = (LOSS_HEAD, losses)
    for name, (head, body) in tables.items():
        atomic_write_text(out / "tables" / f"{name}.md", _markdown(head, body))
        atomic_write_text(out / "tables" / f"{name}.csv", _csv(head, body))
    atomic_write_text(
        out / "tables" / "where_icode_loses.md",
        "".join(f"- {f}\n" for f in findings) + "\n" + _markdown(LOSS_HEAD, losses),
    )
    figures = write_figures(cfg, plan_, store, plant_configs)
    videos = {
        name: (f"videos/{name}.mp4", v.labels)
        for name, v in plan_.videos.items()
        if (out / "videos" / f"{name}.mp4").is_file()
    }
    summary = {
        "episodes": {n: store.metrics(n) for n in plan_.episodes},
        "errors": {
            f"{kind} {n}": store.error(kind, n)
            for kind, names in (("train", plan_.trainings), ("episode", plan_.episodes), ("video", plan_.videos))
            for n in names
            if store.error(kind, n) is not None
        },
        "table": [{k: v for k, v in r.items() if k != "episodes"} for r in rows],
        "findings": findings,
        "train_wall_s": {
            k: json.loads((store.model_dir(k) / "training.json").read_text())["wall_s"]
            for k in plan_.trainings
            if (store.model_dir(k) / "training.json").is_file()
        },
    }
    atomic_write_text(out / "summary.json", json_dumps(summary))
    atomic_write_text(out / "report.html", report_html(cfg, tables, findings, figures, videos))
    print(_markdown(*tables["table2"]))
    return summary
