"""Docs that cannot go stale: every study published under docs/results/ (``mjx-vehicle summarize
STUDY --publish docs/results/NAME``) holds exactly the tables and findings that the writers
compute from its own summary.json, and no path outside the repository."""

from pathlib import Path

import pytest

from experiments.study.publish import regenerate

REPO = Path(__file__).resolve().parents[1]
PUBLISHED = sorted(p.parent for p in (REPO / "docs" / "results").glob("*/summary.json"))


def test_a_study_is_published():
    assert PUBLISHED, "docs/results/ holds no published study"


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_each_published_table_is_what_the_writer_computes_from_its_summary(folder):
    files = regenerate(folder)
    assert any(name.startswith("tables/table2") for name in files) and "findings.md" in files
    for name, text in files.items():
        assert (folder / name).read_text() == text, f"{folder.name}/{name} differs from what its summary.json gives"


def test_no_doc_names_a_path_outside_the_repository():
    for doc in [REPO / "README.md", *(REPO / "docs").rglob("*.md")]:
        text = doc.read_text()
        for outside in ("/tmp/", "/work/", "/home/", "/root/"):
            assert outside not in text, f"{doc.relative_to(REPO)} names {outside}"
