"""Every output of a study, from its directory: tables, figures, ``summary.json``, ``report.html``."""

from __future__ import annotations

from experiments.configuration.config import Config
from experiments.study.report.aggregate import aggregate
from experiments.study.report.comparisons import comparisons, floor_comparisons, observer_comparisons
from experiments.study.report.figures import write_figures
from experiments.study.report.findings import LOSS_HEAD, where_icode_loses
from experiments.study.report.headline import headline
from experiments.study.report.html import report_html
from experiments.study.report.map import map_points, map_rows, map_table
from experiments.study.report.recommend import recommendations, written_before
from experiments.study.report.seconds import seconds_table, training_seconds, training_seconds_table, unit_seconds
from experiments.study.report.tables import (
    csv_text,
    decomposition_table,
    floor_table,
    full_table,
    markdown,
    table2,
    training_table,
    transfer_table,
)
from experiments.study.roles import study_conditions
from mjx_vehicle.io import atomic_path, atomic_write_text, json_dumps


def _tables(cfg: Config, plan_, store, rows: list[dict], decompositions: dict, compared: dict):
    """Table name → (head, body) of every table, the findings, and the rows of where ICODE loses
    (``compared``: ``comparisons`` and ``observer_comparisons``)."""
    tables = {
        "table2": table2(cfg, rows),
        "full": full_table(cfg, rows),
        "transfer": transfer_table(cfg, rows, decompositions, compared["comparisons"]),
        "training": training_table(plan_, store),
        "map": map_table(cfg, rows, compared["comparisons"], compared["observer_comparisons"], decompositions),
    }
    if plan_.decompositions:
        tables["decomposition"] = decomposition_table(plan_, store)
    if compared.get("floor_comparisons"):  # none in a study written before the floor was planned
        tables["floor"] = floor_table(compared["floor_comparisons"], compared["comparisons"], cfg.study.transfer_phases)
    findings, losses = where_icode_loses(cfg, rows, compared["comparisons"])
    tables["losses"] = (LOSS_HEAD, losses)
    return tables, findings, losses


def _write_map(cfg: Config, out, rows: list[dict], decompositions: dict, compared: dict):
    """The map of where learning pays (``figures/map.png``), or None when no cell has a ratio."""
    lines = map_rows(cfg, rows, compared["comparisons"], compared["observer_comparisons"], decompositions)
    points = map_points(lines)
    if not points:
        return None
    from mjx_vehicle.plotting import plot_map

    file = out / "figures" / "map.png"
    with atomic_path(file) as tmp:
        plot_map(points, tmp, title="where learning pays: unseen conditions, the transfer model on its own path")
    return file


def _summary(plan_, store, rows: list[dict], findings: list[str], compared: dict) -> dict:
    """``summary.json``: every episode's metrics, every unit's error, the table, the comparisons
    (each learned cell against nominal MPPI and each observer; each observer against nominal
    MPPI; the exact model against both), the floor runs' records, the decompositions, the
    findings and each training's wall time."""
    reports = {k: store.training(k) for k in plan_.trainings}
    return {
        "episodes": {n: store.metrics(n) for n in plan_.episodes},
        "floors": {n: store.metrics(n, "floor") for n in plan_.floors},
        "errors": {
            f"{kind} {n}": store.error(kind, n)
            for kind, names in (
                ("train", plan_.trainings),
                ("episode", plan_.episodes),
                ("floor", plan_.floors),
                ("video", plan_.videos),
                ("decomposition", plan_.decompositions),
            )
            for n in names
            if store.error(kind, n) is not None
        },
        "table": [{k: v for k, v in r.items() if k != "episodes"} for r in rows],
        **compared,
        "decompositions": {n: store.decomposition(n) for n in plan_.decompositions},
        "findings": findings,
        "conditions": study_conditions(plan_),
        "trainings": {k: trimmed(r) for k, r in reports.items() if r is not None},
        "train_wall_s": training_seconds(plan_, store),
        "training_revision": plan_.training_revision,
    }


def study_tables(cfg: Config, plan_, store) -> tuple[dict, list[str], list, dict, list[dict], dict]:
    """Everything the tables are computed from, and the tables: ``(tables, findings, losses,
    compared, rows, decompositions)`` — from a study's store, or from a published ``summary.json``
    (:class:`~experiments.study.publish.SummaryStore`), alike."""
    rows = aggregate(plan_, store)
    records = [m for m in (store.metrics(n) for n in plan_.episodes) if m is not None]
    floors = [m for m in (store.metrics(n, "floor") for n in plan_.floors) if m is not None]
    compared = {
        "comparisons": comparisons(records),
        "observer_comparisons": observer_comparisons(records),
        "floor_comparisons": floor_comparisons(records, floors),
    }
    decompositions = {(d.plant, d.path): store.decomposition(n) for n, d in plan_.decompositions.items()}
    tables, findings, losses = _tables(cfg, plan_, store, rows, decompositions, compared)
    return tables, findings, losses, compared, rows, decompositions


def table_files(tables: dict, findings: list[str], losses: list) -> dict[str, str]:
    """File name → text of every file of ``tables/``."""
    files = {}
    for name, (head, body) in tables.items():
        files[f"{name}.md"], files[f"{name}.csv"] = markdown(head, body), csv_text(head, body)
    files["where_icode_loses.md"] = "".join(f"- {f}\n" for f in findings) + "\n" + markdown(LOSS_HEAD, losses)
    return files


def trimmed(report: dict) -> dict:
    """A ``training.json`` without its per-epoch loss curves (what the training table reads)."""
    curves = ("train_loss", "val_loss")
    return {**report, "rounds": [{k: v for k, v in r.items() if k not in curves} for r in report.get("rounds", [])]}


def write_outputs(cfg: Config, plan_, store, plant_configs: dict[str, Config]) -> dict:
    """Write every table, figure, ``summary.json`` and ``report.html``; returns the summary."""
    out = store.out
    tables, findings, losses, compared, rows, decompositions = study_tables(cfg, plan_, store)
    for name, text in table_files(tables, findings, losses).items():
        atomic_write_text(out / "tables" / name, text)
    figures = write_figures(cfg, plan_, store, plant_configs)
    map_file = _write_map(cfg, out, rows, decompositions, compared)
    if map_file is not None:
        figures.append(map_file)
    videos = {
        name: (f"videos/{name}.mp4", v.labels)
        for name, v in plan_.videos.items()
        if (out / "videos" / f"{name}.mp4").is_file()
    }
    summary = _summary(plan_, store, rows, findings, compared)
    summary["recommended"], summary["recommendation"] = recommendations(cfg.study, plan_, store)
    summary["recommendation_record"] = written_before(cfg.study, plan_, store, summary["recommended"])
    summary["headline"] = headline(
        compared["comparisons"], cfg.study.transfer_phases, summary["recommended"], compared["observer_comparisons"],
        compared["floor_comparisons"],
    )  # fmt: skip
    summary["unit_seconds"] = unit_seconds(plan_, store)
    atomic_write_text(out / "summary.json", json_dumps(summary))
    seconds = {"units": seconds_table(plan_, store), "trainings": training_seconds_table(plan_, store)}
    page = report_html(cfg, tables, findings, figures, videos, summary["headline"], seconds)
    atomic_write_text(out / "report.html", page)
    print(markdown(*tables["table2"]))
    return summary
