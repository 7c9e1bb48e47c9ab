"""Docs that cannot go stale: every study published under docs/results/ (``mjx-vehicle summarize
STUDY --publish docs/results/NAME``) holds exactly the tables and findings that the writers
compute from its own summary.json, and no path outside the repository."""

import json
from pathlib import Path

import pytest

from experiments.study.publish import regenerate

REPO = Path(__file__).resolve().parents[1]
PUBLISHED = sorted(p.parent for p in (REPO / "docs" / "results").glob("*/summary.json"))
BENCHES = sorted(p.parent for p in (REPO / "docs" / "results").glob("*/bench.json"))


def test_a_study_is_published():
    assert PUBLISHED, "docs/results/ holds no published study"


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_each_published_table_is_what_the_writer_computes_from_its_summary(folder):
    files = regenerate(folder)
    assert any(name.startswith("tables/table2") for name in files) and "findings.md" in files
    for name, text in files.items():
        assert (folder / name).read_text() == text, f"{folder.name}/{name} differs from what its summary.json gives"


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_each_published_recommendation_is_what_its_trainings_acceptance_gives(folder):
    import json

    from experiments.study.publish import SummaryStore, _load
    from experiments.study.report.recommend import recommendations

    summary = json.loads((folder / "summary.json").read_text())
    cfg, plan_ = _load(folder)
    assert summary.get("recommended") == recommendations(cfg.study, plan_, SummaryStore(summary))[0]


def test_a_bench_run_is_published_and_its_page_is_what_its_bench_json_gives():
    from experiments.bench.publish import regenerate as bench_page

    assert BENCHES, "docs/results/ holds no published bench run (mjx-vehicle bench --publish docs/results/NAME)"
    for folder in BENCHES:
        for name, text in bench_page(folder).items():
            assert (folder / name).read_text() == text, f"{folder.name}/{name} differs from what its bench.json gives"


def test_no_doc_names_a_path_outside_the_repository():
    for doc in [REPO / "README.md", *(REPO / "docs").rglob("*.md")]:
        text = doc.read_text()
        for outside in ("/tmp/", "/work/", "/home/", "/root/"):
            assert outside not in text, f"{doc.relative_to(REPO)} names {outside}"


def test_bench_publish_writes_a_page_that_its_bench_json_regenerates(tmp_path):
    from experiments.bench.publish import regenerate as bench_page
    from experiments.cli import main

    folder = tmp_path / "bench-small"
    args = ["bench", "--preset", "quick", "--steps", "5", "--learned-steps", "0", "--plant-seconds", "0"]
    assert main([*args, "--planner-steps", "0", "--publish", str(folder)]) == 0
    page = (folder / "README.md").read_text()
    assert page == bench_page(folder)["README.md"]
    assert "mjx-vehicle bench --preset quick" in page and "quick MPPI / pytorch-mppi" in page


def _summary(folder: Path) -> dict:
    import json

    return json.loads((folder / "summary.json").read_text())


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_no_published_evaluation_condition_was_a_choice_condition(folder):
    """Read from the published conditions alone, outside the paper's protocol (issue "Evidence")."""
    rows = _summary(folder)["conditions"]
    chosen = {r["condition"] for r in rows if r["role"] == "choice"}
    evaluated = [r for r in rows if r["role"] == "evaluation"]
    assert evaluated and chosen
    assert not [r["unit"] for r in evaluated if r["protocol"] != "paper" and r["condition"] in chosen]


def _observer(controller: str) -> bool:
    return controller.split("-")[0].endswith("dob")


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_every_published_comparison_recomputes_from_its_episodes(folder):
    """Each entry of summary.json's ``comparisons`` (every learned cell against nominal MPPI and
    each observer) and ``observer_comparisons`` (each observer against nominal MPPI), recomputed
    here from its episodes by the rule (not the project's code), and none missing: the cell's runs,
    each paired with the baseline's run at its condition; pairs with a lost run dropped; the mean
    position RMSE over the rest against the baseline's over the same pairs; no ratio where the
    baseline lost more than half its conditions."""
    summary = _summary(folder)
    episodes = list(summary["episodes"].values())
    cell = ("plant", "scenario", "path", "evaluation", "controller", "trained_on", "model")
    expected = set()
    for e in episodes:
        learned = e["training_seed"] is not None
        if not (learned or _observer(e["controller"])):
            continue
        for b in episodes:
            fits = b["controller"] == "mppi" or (learned and _observer(b["controller"]))
            if (
                fits
                and all(b[k] == e[k] for k in cell[:3])
                and (b["condition"], b["seed"]) == (e["condition"], e["seed"])
            ):
                expected.add((*(e[k] for k in cell), b["controller"]))
    entries = summary["comparisons"] + summary.get("observer_comparisons", [])
    assert {(*(c[k] for k in cell), c["baseline"]) for c in entries} == expected
    for c in entries:
        runs = [e for e in episodes if all(e[k] == c[k] for k in cell)]
        base = {(e["condition"], e["seed"]): e for e in episodes
                if e["controller"] == c["baseline"] and all(e[k] == c[k] for k in cell[:3])}  # fmt: skip
        pairs = [(r, base[r["condition"], r["seed"]]) for r in runs if (r["condition"], r["seed"]) in base]
        conditions = {(r["condition"], r["seed"]) for r, _ in pairs}
        kept = [(r, b) for r, b in pairs if not r["lost"] and not b["lost"]]
        assert (c["pairs"], c["n"], c["conditions"]) == (len(pairs), len(kept), len(conditions)), c
        assert c["lost"] == sum(r["lost"] for r, _ in pairs)
        assert c["baseline_lost"] == sum(base[k]["lost"] for k in conditions)
        assert sorted(c["training_seeds"]) == sorted({r["training_seed"] for r, _ in pairs} - {None})
        if 2 * c["baseline_lost"] > c["conditions"] or not kept:
            assert c["ratio"] is None
            continue
        ratio = sum(r["rmse_position"] for r, _ in kept) / sum(b["rmse_position"] for _, b in kept)
        assert c["ratio"] == pytest.approx(ratio, rel=1e-6, abs=1e-9), c
        assert c["ci"][0] <= c["ratio"] <= c["ci"][1]


AGAINST = sorted((REPO / "docs" / "results").glob("*/against-*.md"))


def test_a_rerun_is_published_against_the_run_before_it():
    assert {p.relative_to(REPO / "docs" / "results").as_posix() for p in AGAINST} >= {
        "main-rerun/against-241f0d7.md",
        "main-82da6d5/against-241f0d7.md",
        "main/against-82da6d5.md",
    }


@pytest.mark.parametrize("file", AGAINST, ids=[f"{p.parent.name}/{p.name}" for p in AGAINST])
def test_each_against_page_is_what_compare_studies_gives_from_the_two_published_summaries(file):
    """Every docs/results/*/against-*.md is what ``compare-studies A B`` computes from the two
    published studies its first line names; a study compared with itself keeps every verdict and
    moves no episode."""
    from experiments.analysis.study_diff import episode_moves, page, verdict_rows

    command = file.read_text().split("`")[1]
    a, b = command.split()[2:4]
    assert a.startswith("docs/results/") and b.startswith("docs/results/"), command
    assert file.read_text() == page(REPO / a, REPO / b, command)
    summary = json.loads((REPO / a / "summary.json").read_text())
    assert all(hi == 0 and flips == 0 for *_, hi, _med, flips in episode_moves(summary, summary))
    rows = verdict_rows(summary, summary)
    assert len(rows) == len(summary["comparisons"]) and not any(r[-1] for r in rows)


@pytest.mark.parametrize(
    "before_name, after_name",
    [
        ("main-241f0d7", "main-82da6d5"),
        ("car-both-93cd963", "car-both"),
        ("car-inputs-map-bc9362c", "car-inputs-map"),
        ("car-inputs-hold-bc9362c", "car-inputs-hold"),
    ],
)
def test_the_finite_path_lap_changed_only_the_cars_held_out_lane_change(before_name, after_name):
    """A study before and after 7ac2826 (a lap ends where a finite path does), on one machine:
    every episode but the car's on its CSV path (which ends before the study's duration) is the
    same to the last digit; the car's lane-change laps moved, save any that was lost before the
    path's end."""
    before, after = (json.loads((REPO / "docs" / "results" / n / "summary.json").read_text())["episodes"]
                     for n in (before_name, after_name))  # fmt: skip
    assert before.keys() == after.keys()
    moved = {k for k in after if before[k]["rmse_position"] != after[k]["rmse_position"]}
    lane = {k for k, e in after.items() if (e["plant"], e["path"]) == ("mujoco-car", "lane_change")}
    assert moved and moved <= lane and all(after[k]["lost"] for k in lane - moved)


def test_the_floor_added_its_runs_and_moved_no_episode():
    """``make study`` before and after e587b64 (the floor in every study), on one machine: the same
    episodes to the last digit (every field but the control step's timings), and the floor's runs
    beside them, one per condition of the untrained controllers, each paired in
    ``floor_comparisons``; the observer's floor is what ``mjx-vehicle floor`` had published from
    its own runs (``floor.md``, the same page)."""
    results = REPO / "docs" / "results"
    before, after = (json.loads((results / n / "summary.json").read_text()) for n in ("main-82da6d5", "main"))

    def numbers(summary):  # each record but its control step's timings
        episodes = summary["episodes"].items()
        return {n: {k: v for k, v in e.items() if not k.startswith("control_ms")} for n, e in episodes}

    assert numbers(before) == numbers(after) and "floors" not in before
    tasks = {(e["plant"], e["scenario"], e["path"], e["evaluation"], e["seed"])
             for e in after["episodes"].values() if e["training_seed"] is None}  # fmt: skip
    floors = after["floors"].values()
    assert len(after["floors"]) == len(tasks) == 27 and all(f["controller"] == "exact-model" for f in floors)
    assert {(f["plant"], f["scenario"], f["path"], f["evaluation"], f["seed"]) for f in floors} == tasks
    observer = {c["path"]: c for c in after["floor_comparisons"] if c["baseline"] == "dob-mppi"}
    page = (results / "main-82da6d5" / "floor.md").read_text()
    for path, c in observer.items():
        assert f"| mujoco-car | car | {path} | unseen | 3 (0) |" in page and f"| {c['ratio']:.2f} [" in page
    assert (results / "main" / "floor.md").read_text().split("\n")[1:] == page.split("\n")[1:]


def test_the_car_inputs_hold_study_is_make_studys_car_half():
    """car-inputs.toml names the residual's inputs that ``auto`` gives on the car (``car``, the
    ground held): its trainings are keyed anew but its 144 episodes are ``make study``'s car half,
    to the last digit."""
    results = REPO / "docs" / "results"
    hold, main = (
        json.loads((results / n / "summary.json").read_text())["episodes"] for n in ("car-inputs-hold", "main")
    )
    assert len(hold) == 144 and all(hold[n]["rmse_position"] == main[n]["rmse_position"] for n in hold)
