"""The map of where learning pays (``tables/map.md``, ``figures/map.png``): per plant (and
scenario) and path, over the unseen phases, every learned method and every observer — no best-of
on the reported runs — each with its paired ratio against nominal MPPI and against each observer
(:mod:`~experiments.study.report.comparisons`), its interval and its lost runs, beside the
ceilings and the scenario's state and clock shares."""

from __future__ import annotations

from pathlib import Path as FilePath

from controllers.families.learned import residual_kind
from controllers.registry import NOMINAL
from experiments.configuration.config import Config
from experiments.study.report.comparisons import find, is_observer, ratio_text
from experiments.study.report.tables import cell
from experiments.study.vocabulary import PHASES, TRANSFER_MODEL, evaluation_kind

CEILINGS = ("oracle-mppi", "mujoco-mppi")
"""Controllers that know what no other may (δ(t), or the plant's own physics): shown beside the
others, never compared as one of them."""


def held_out_paths(cfg: Config) -> list[str]:
    """The CSV paths that transfer cells run on (their stems): paths no model was trained on."""
    stems = [FilePath(f).stem for f in cfg.study.csv_paths] if cfg.study.transfer else []
    return [p for p in stems if not cfg.study.transfer_to or p in cfg.study.transfer_to]


def _cells(rows: list[dict], plant: str, path: str, own: bool) -> list[dict]:
    """The rows of one plant and path over the unseen phases: the baselines, and the learned
    controllers with the transfer model (on its own path; on a held-out path, any path's)."""
    cells = []
    for r in rows:
        if (r["plant"], r["path"], r["evaluation"]) != (plant, path, PHASES):
            continue
        learned = residual_kind(r["controller"]) is not None
        if learned and (r["model"] != TRANSFER_MODEL or (own and r["trained_on"] != path)):
            continue
        cells.append(r)
    return cells


def _line(r: dict, plant: str, comparisons: list[dict], observer_comparisons: list[dict], observers: list[str]):
    """One method's line: its row, and its comparisons against nominal MPPI and each observer."""
    if residual_kind(r["controller"]) is None:  # an observer, against nominal MPPI
        c = find(observer_comparisons, plant, path=r["path"], controller=r["controller"], baseline=NOMINAL)
        return {"method": r, "vs_nominal": c, "vs_observers": {}}
    match = {
        "path": r["path"],
        "evaluation": evaluation_kind(PHASES, r["trained_on"], r["path"]),
        "controller": r["controller"],
        "trained_on": r["trained_on"],
        "model": r["model"],
    }
    return {
        "method": r,
        "vs_nominal": find(comparisons, plant, baseline=NOMINAL, **match),
        "vs_observers": {b: find(comparisons, plant, baseline=b, **match) for b in observers},
    }


def map_rows(
    cfg: Config, rows: list[dict], comparisons: list[dict], observer_comparisons: list[dict], decompositions=None
) -> list[dict]:
    """One line per plant (and scenario), path and method (every learned controller, then every
    observer), over the unseen phases: ``method`` (its aggregate row), ``vs_nominal`` and
    ``vs_observers`` (observer → its comparison), ``nominal``, ``ceilings`` (rows), and the
    decomposition's ``state_share`` and ``clock_share`` (what a state-only residual could remove of
    the bicycle's H-step error there, and what δ(t) is of it)."""
    decompositions = decompositions or {}
    out = []
    for plant in cfg.study.keys:
        for path in (*cfg.study.paths, *held_out_paths(cfg)):
            own = path in cfg.study.paths
            cells = _cells(rows, plant, path, own)
            learned = [r for r in cells if residual_kind(r["controller"]) is not None]
            observers = [r for r in cells if is_observer(r["controller"])]
            if not learned and not observers:
                continue
            d = decompositions.get((plant, path)) or {}
            shared = {
                "plant": plant,
                "path": path if own else f"{path} (held out)",
                "nominal": next((r for r in cells if r["controller"] == NOMINAL), None),
                "ceilings": [r for r in cells if r["controller"] in CEILINGS],
                "best": _best_mean(cells),
                "state_share": d.get("state_share"),
                "clock_share": d.get("clock_share"),
            }
            names = [r["controller"] for r in observers]
            for r in (*learned, *observers):
                out.append({**shared, **_line(r, plant, comparisons, observer_comparisons, names)})
    return out


def _best_mean(cells: list[dict]) -> float | None:
    """The lowest mean position RMSE of the cell's controllers (runs not lost), None if none has one."""
    means = [r["rmse_position"]["mean"] for r in cells if r["rmse_position"]["mean"] is not None]
    return min(means) if means else None


def _ceiling(c: dict, best: float | None) -> str:
    """A ceiling's entry: the oracle (it knows δ(t)) as it is; the physics planner named a ceiling only
    where it is the best controller of its cell, else "the physics planner, not the best here"."""
    text = f"{c['controller']} {_rmse(c)}"
    if c["controller"] != "mujoco-mppi":
        return text
    mean = c["rmse_position"]["mean"]
    if mean is not None and best is not None and mean <= best:
        return text + " (the best here: a ceiling)"
    return text + " (the physics planner, not the best here: no ceiling)"


def _runs(r: dict) -> str:
    """How many runs a row's mean ± std is over: its training seeds (the std over them), else its seeds."""
    if len(r.get("training_seeds", [])) > 1:
        return f"{len(r['training_seeds'])} training seeds × {r['seeds']} seeds"
    return f"{r['seeds']} seed{'s' if r['seeds'] > 1 else ''}"


def _method(r: dict) -> str:
    model = f" (from {r['trained_on']})" if r["trained_on"] and r["trained_on"] != r["path"] else ""
    return f"{r['controller']}{model}"


def _rmse(r: dict | None) -> str:
    if r is None:
        return "—"
    lost = f", lost {r['lost']}/{r['runs']}" if r["lost"] else ""
    return f"{cell(r['rmse_position'])}{lost}"


def map_table(
    cfg: Config, rows: list[dict], comparisons: list[dict], observer_comparisons: list[dict], decompositions=None
) -> tuple[list[str], list[list[str]]]:
    """The map (:func:`map_rows`), one line per plant, path and method. Position RMSE: mean ± std
    over the runs not lost (over training seeds where there are several); a ratio: the paired
    ratio of means and its 95% bootstrap interval, or "baseline lost k/n"."""
    head = [
        "Plant", "Trajectory", "Method", "Position RMSE (m)", "Runs", "Lost", "÷ mppi [95% CI]",
        "÷ observer [95% CI]", "mppi (m)", "Oracle, physics planner (m)", "State / clock share",
    ]  # fmt: skip
    body = []
    for m in map_rows(cfg, rows, comparisons, observer_comparisons, decompositions):
        r = m["method"]
        share = "—" if m["state_share"] is None else f"{m['state_share']:.2f} / {m['clock_share']:.2f}"
        observers = "; ".join(f"{b} {ratio_text(c)}" for b, c in m["vs_observers"].items()) or "—"
        ceilings = "; ".join(_ceiling(c, m["best"]) for c in m["ceilings"]) or "—"
        body.append([
            m["plant"], m["path"], _method(r), cell(r["rmse_position"]), _runs(r), f"{r['lost']}/{r['runs']}",
            ratio_text(m["vs_nominal"]), observers, _rmse(m["nominal"]), ceilings, share,
        ])  # fmt: skip
    return head, body


def map_points(lines: list[dict]) -> list[dict]:
    """The figure's points: each learned line against each observer with a ratio, beside the
    state share: ``label``, ``observer``, ``state_share``, ``ratio``, ``ci``, ``lost`` (either side lost a run)."""
    points = []
    for m in lines:
        for b, c in m["vs_observers"].items():
            if c is None or c["ratio"] is None or m["state_share"] is None:
                continue
            points.append({
                "label": f"{m['plant']} {m['path']} {_method(m['method'])}", "observer": b,
                "state_share": m["state_share"], "ratio": c["ratio"], "ci": c["ci"],
                "lost": bool(c["lost"] or c["baseline_lost"]),
            })  # fmt: skip
    return points
