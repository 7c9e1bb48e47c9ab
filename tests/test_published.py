"""Docs that cannot go stale: every study published under docs/results/ (``mjx-vehicle summarize
STUDY --publish docs/results/NAME``) holds exactly the tables and findings that the writers
compute from its own summary.json, and no path outside the repository."""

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
