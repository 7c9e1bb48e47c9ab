"""``mjx-vehicle summarize STUDY_DIR --publish DOCS_DIR``: a study's tables and findings into the
docs, with what they are computed from, so that no published number is edited by hand.

``DOCS_DIR`` gets ``summary.json``, ``config.toml`` and ``configs/`` (what the tables are computed
from), ``tables/`` (every Markdown table), ``findings.md`` (the report's first-screen findings and
where ICODE-MPPI loses), ``map.png`` and a ``README.md`` that names the command and the commit.
:func:`regenerate` recomputes every published table from ``summary.json`` alone; a test checks
each folder under ``docs/results/`` against it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path as FilePath

from experiments.configuration.config import loads
from experiments.study.report.headline import headline
from experiments.study.report.recommend import recommendations
from experiments.study.report.seconds import SECONDS_HEAD, seconds_body, training_seconds_table
from experiments.study.report.tables import markdown
from experiments.study.report.write import study_tables, table_files
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text


class SummaryStore:
    """The part of :class:`~experiments.study.store.Store` the tables read, served from a study's
    ``summary.json`` (its episodes' records, errors, decompositions and trainings)."""

    def __init__(self, summary: dict):
        self.summary = summary
        self.errors = summary.get("errors", {})

    def metrics(self, name: str, kind: str = "episode") -> dict | None:
        return self.summary.get("floors" if kind == "floor" else "episodes", {}).get(name)

    def error(self, kind: str, name: str) -> str | None:
        return self.errors.get(f"{kind} {name}")

    def decomposition(self, name: str) -> dict | None:
        return self.summary.get("decompositions", {}).get(name)

    def training(self, key: str) -> dict | None:
        return self.summary.get("trainings", {}).get(key)

    def done(self, kind: str, name: str) -> bool:
        if self.error(kind, name) is not None:
            return True
        return self.training(name) is not None if kind == "train" else self.metrics(name, kind) is not None


def findings_text(summary: dict, losses_md: str) -> str:
    """``findings.md``: the first screen's findings (``summary.json`` ``headline``), then where ICODE-MPPI loses."""
    lines = ["# Findings", "", *(f"- {h}" for h in summary.get("headline", [])), "", "## Where ICODE-MPPI loses", ""]
    return "\n".join(lines) + "\n" + losses_md


def _load(folder: FilePath):
    from experiments.study.plan import plan, written_revision

    cfg = loads((folder / "config.toml").read_text())
    plant_configs = {p: loads((folder / "configs" / f"{p}.toml").read_text()) for p in cfg.study.keys}
    return cfg, plan(cfg, plant_configs, written_revision(folder))


def regenerate(folder: FilePath) -> dict[str, str]:
    """Relative path → text of every published table and of ``findings.md``, recomputed from the
    folder's ``summary.json``, ``config.toml`` and ``configs/``."""
    summary = json.loads((folder / "summary.json").read_text())
    cfg, plan_ = _load(folder)
    tables, findings, losses, compared, _, _ = study_tables(cfg, plan_, SummaryStore(summary))
    files = {f"tables/{k}": v for k, v in table_files(tables, findings, losses).items() if k.endswith(".md")}
    recommended, _ = recommendations(cfg.study, plan_, SummaryStore(summary))  # recomputed, as the tables are
    lines = headline(
        compared["comparisons"], cfg.study.transfer_phases, recommended, compared["observer_comparisons"],
        compared["floor_comparisons"],
    )  # fmt: skip
    files["findings.md"] = findings_text({**summary, "headline": lines}, files["tables/where_icode_loses.md"])
    if summary.get("unit_seconds"):  # what the study cost: timings, so beside tables/, not in it
        files["cost/units.md"] = markdown(SECONDS_HEAD, seconds_body(summary["unit_seconds"]))
        files["cost/trainings.md"] = markdown(*training_seconds_table(plan_, SummaryStore(summary)))
    return files


def git_commit() -> str:
    try:
        done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10)
        return done.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def publish(study: FilePath, dest: FilePath, command: str = "") -> list[str]:
    """Copy what :func:`regenerate` needs from the study directory ``study`` into ``dest`` (replaced
    whole), and write the tables and findings recomputed from it; returns the files written."""
    if not (study / "summary.json").is_file() or not (study / "config.toml").is_file():
        raise UsageError(f"{study} holds no finished study (no summary.json or config.toml)")
    if dest.exists() and not (dest / "summary.json").is_file() and any(dest.iterdir()):
        raise UsageError(f"--publish {dest} exists and holds no published study; choose a new folder")
    summary = json.loads((study / "summary.json").read_text())
    if dest.exists():
        shutil.rmtree(dest)
    (dest / "configs").mkdir(parents=True)
    (dest / "tables").mkdir()
    (dest / "cost").mkdir()
    shutil.copy(study / "summary.json", dest / "summary.json")
    shutil.copy(study / "config.toml", dest / "config.toml")
    for f in sorted((study / "configs").glob("*.toml")):
        shutil.copy(f, dest / "configs" / f.name)
    if (study / "figures" / "map.png").is_file():
        shutil.copy(study / "figures" / "map.png", dest / "map.png")
    files = regenerate(dest)
    for name, text in files.items():
        atomic_write_text(dest / name, text)
    seconds = summary.get("unit_seconds", {})
    trainings = sorted(summary.get("train_wall_s", {}).values())
    timed = sum(len(v) for v in seconds.values())
    cost = (
        f"Its {timed} timed units took {sum(sum(v) for v in seconds.values()) / 60:.0f} min of wall time summed "
        f"over the workers (`summary.json` `unit_seconds`: {', '.join(f'{k} × {len(v)}' for k, v in seconds.items())})"
        if seconds
        else "Its units' own wall times were not recorded (a study begun before `timings.jsonl`)"
    )
    if trainings:
        cost += f"; its {len(trainings)} trainings took {trainings[0]:.0f}–{trainings[-1]:.0f} s each (`train_wall_s`)"
    readme = [
        f"# {dest.name}: a published study",
        "",
        f"Written by `mjx-vehicle summarize STUDY_DIR --publish {dest}` at commit {git_commit()}"
        + (f", from the study of `{command}`" if command else "") + ".",
        "Every table here is recomputed from `summary.json` (a test checks it);",
        "`findings.md` holds the report's first-screen findings"
        + (", `map.png` its map" if (dest / "map.png").is_file() else "")
        + "; `cost/` what each unit",
        "kind and each training took (timings, from `summary.json` `unit_seconds` and `trainings`).",
        cost + ".",
        "",
        *(f"- [{n}]({n})" for n in sorted(files)),
    ]  # fmt: skip
    atomic_write_text(dest / "README.md", "\n".join(readme) + "\n")
    return sorted(files)
