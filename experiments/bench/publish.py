"""``mjx-vehicle bench --publish docs/results/NAME``: one bench run's tables as a page of docs/, with
the command and the commit that produced them, regenerated from its ``bench.json`` by a test
(tests/test_published.py) — no timing in docs/ is copied by hand."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path as FilePath

from experiments.bench.run import print_report
from mjx_vehicle.io import atomic_write_text

DATA, PAGE = "bench.json", "README.md"


def report_text(result: dict) -> str:
    """The tables ``bench`` prints for ``result``, as text."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        print_report(result)
    return out.getvalue().strip("\n")


def page(result: dict) -> str:
    """The published page of a bench ``result`` that holds its ``published`` record."""
    meta = result["published"]
    machine = result.get("machine", {})
    return "\n".join(
        [
            f"# {meta['name']}: a published bench run",
            "",
            f"Written by `{meta['command']}` at commit {meta['commit']} ({machine.get('cpu', '?')}, torch "
            f"{machine.get('torch', '?')}). Every number below is printed from [bench.json](bench.json) "
            "beside it (a test checks it): medians and 95th percentiles over the timed steps of one run. "
            "Compare rows of this run with each other, not with another machine's or another day's.",
            "",
            "```",
            report_text(result),
            "```",
            "",
        ]
    )


def publish(result: dict, folder: FilePath, command: str) -> list[str]:
    """Write ``result`` (with its ``published`` record: the folder's name, ``command``, the commit)
    and its page into ``folder``; returns the files written."""
    from experiments.study.publish import git_commit

    folder = FilePath(folder)
    folder.mkdir(parents=True, exist_ok=True)
    result = {**result, "published": {"name": folder.name, "command": command, "commit": git_commit()}}
    atomic_write_text(folder / DATA, json.dumps(result, indent=2) + "\n")
    atomic_write_text(folder / PAGE, page(result))
    return [DATA, PAGE]


def regenerate(folder: FilePath) -> dict[str, str]:
    """The page that ``folder``'s ``bench.json`` gives (what :func:`publish` wrote there)."""
    return {PAGE: page(json.loads((FilePath(folder) / DATA).read_text()))}
