"""Shared helpers: run the CLI in-process and read what it printed."""

from __future__ import annotations

import pytest

from experiments.cli import main


@pytest.fixture
def cli(capsys):
    """``cli(*args) -> (exit_code, stdout, stderr)`` for ``mjx-vehicle ARGS`` run in this process."""

    def run(*args: str):
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run
