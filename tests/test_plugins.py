"""Plugins from other packages: the worked example of README "Extending" (docs/plugin-example: a
path, a plant, a controller and a residual kind) is built, installed into a temporary location and
run — listed, driven by ``run``, trained, and run in a ``study``; a broken plugin is named in one
line and the rest still works. Each command runs in a fresh process, as a user's would."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "plugin-example"
BROKEN = {
    "pyproject.toml": """
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"
[project]
name = "mjxv-broken-plugin"
version = "0.1.0"
[project.entry-points."mjx_vehicle.paths"]
broken = "mjxv_broken.paths"
[tool.setuptools]
packages = ["mjxv_broken"]
""",
    "mjxv_broken/__init__.py": "",
    "mjxv_broken/paths.py": "import a_module_that_is_not_installed  # noqa: F401\n",
}


def install(source: Path, site: Path, tmp: Path) -> None:
    """Build ``source`` (copied first: a build leaves files beside its sources) and install it into ``site``."""
    copy = tmp / "build" / source.name
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index"]
    proc = subprocess.run([*cmd, "--target", str(site), str(copy)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A directory holding the installed example plugin (and, in ``site / "broken"``, a broken one too)."""
    tmp = tmp_path_factory.mktemp("plugins")
    good = tmp / "site"
    install(EXAMPLE, good, tmp)
    broken = tmp / "broken"
    source = tmp / "mjxv-broken"
    for name, text in BROKEN.items():
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        (source / name).write_text(text)
    install(source, broken, tmp)
    return good


def mjx(site_dirs: list[Path], *args, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(s) for s in site_dirs))
    cmd = [sys.executable, "-m", "experiments.cli", *map(str, args)]
    # experiments.cli from this checkout (its tests run from it); the plugin from the site only
    env["PYTHONPATH"] += os.pathsep + str(REPO)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_an_installed_plugin_is_listed_with_everything_it_registers(site, tmp_path):
    proc = mjx([site], "list", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.startswith("  ")}
    assert {"circle", "lagged-kinematic", "pure-pursuit", "linear", "linear-mppi", "linear-dob-mppi"} <= listed
    assert {"ellipse", "mujoco-car", "icode-mppi", "icode"} <= listed  # the built-ins beside them
    assert proc.stderr == ""
    without = mjx([], "list", cwd=tmp_path)
    assert without.returncode == 0 and "circle" not in without.stdout and "pure-pursuit" not in without.stdout


def test_a_plugin_plant_path_and_controller_run_an_episode(site, tmp_path):
    proc = mjx(
        [site], "run", "--plant", "lagged-kinematic", "--path", "circle", "--controller", "pure-pursuit",
        "--set", "disturbance.enabled=false", "--set", "plant.steer_tau=0.2", "--set", "controller.lookahead=1.2",
        "--duration", "10", "--out", "run", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert not metrics["failed"] and metrics["steps"] == 200
    assert metrics["cross_track_rmse"] < 0.5  # pure pursuit holds the 12 m circle
    config = (tmp_path / "run" / "config.toml").read_text()
    assert 'name = "lagged-kinematic"' in config and "steer_tau = 0.2" in config and "lookahead = 1.2" in config
    bad = mjx([site], "run", "--plant", "lagged-kinematic", "--set", "plant.steer_tau=-1", "--out", "bad", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "steer_tau" in bad.stderr
    assert not (tmp_path / "bad").exists()


def test_a_plugin_residual_trains_runs_and_takes_part_in_a_study(site, tmp_path):
    small = (
        "--duration", "2", "--set", "mppi.num_samples=64", "--set", "mppi.horizon=10",
        "--set", "training.epochs=2", "--set", "collection.rounds=1", "--set", "collection.rand_episodes=2",
        "--set", "collection.rand_duration=2.0",
    )  # fmt: skip
    train = mjx([site], "train", "--plant", "lagged-kinematic", "--path", "circle", "--residual", "linear", *small,
                "--out", "model", cwd=tmp_path)  # fmt: skip
    assert train.returncode == 0, train.stderr
    run = mjx([site], "run", "--plant", "lagged-kinematic", "--path", "circle", "--controller", "linear-mppi",
              "--model", "model/model.pt", *small, "--out", "run", cwd=tmp_path)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["steps"] == 40
    study = mjx(
        [site], "study", *small, "--workers", "2",
        "--set", "study.plants=['lagged-kinematic']", "--set", "study.paths=['circle']",
        "--set", "study.controllers=['mppi','pure-pursuit','linear-mppi']", "--set", "study.residuals=['linear']",
        "--set", "study.seeds=[0]", "--set", "study.paper_seeds=[0]", "--set", "study.csv_paths=[]",
        "--set", "study.training_seeds=[0]",
        "--set", "study.variants=[]", "--set", "study.videos=false", "--out", "study", cwd=tmp_path,
    )  # fmt: skip
    assert study.returncode == 0, study.stderr
    names = {p.stem for p in (tmp_path / "study" / "episodes").glob("*.json")}
    assert {
        "lagged-kinematic_circle_mppi_s0",
        "lagged-kinematic_circle_pure-pursuit_s0",
        "lagged-kinematic_circle_linear-mppi_s0",
        "lagged-kinematic_circle_linear-mppi_paper_s0",
    } <= names
    full = (tmp_path / "study" / "tables" / "full.md").read_text()
    assert "| pure-pursuit |" in full and "| linear-mppi |" in full
    assert not json.loads((tmp_path / "study" / "summary.json").read_text())["errors"]


def test_a_broken_plugin_is_named_in_one_line_and_the_rest_still_works(site, tmp_path):
    broken = site.parent / "broken"
    proc = mjx([site, broken], "list", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "'broken'" in lines[0] and "mjxv_broken.paths" in lines[0] and "a_module_that_is_not_installed" in lines[0]
    assert "circle" in proc.stdout and "ellipse" in proc.stdout and "pure-pursuit" in proc.stdout
    run = mjx([site, broken], "run", "--path", "circle", "--controller", "pure-pursuit", "--duration", "1",
              "--out", "run", cwd=tmp_path)  # fmt: skip
    assert run.returncode == 0, run.stderr


FAULTY = {
    "pyproject.toml": """
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"
[project]
name = "mjxv-faulty-plugin"
version = "0.1.0"
[project.entry-points."mjx_vehicle.controllers"]
faulty = "mjxv_faulty.parts"
[project.entry-points."mjx_vehicle.residuals"]
faulty = "mjxv_faulty.parts"
[tool.setuptools]
packages = ["mjxv_faulty"]
""",
    "mjxv_faulty/__init__.py": "",
    "mjxv_faulty/parts.py": '''
"""A controller that raises after three steps and a residual kind that raises when evaluated."""
import numpy as np
import torch

from controllers.registry import CONTROLLERS
from controllers.residuals import Residual, ResidualOptions, register_residual
from mjx_vehicle.episode import Controller, StepInfo


class Faulty(Controller):
    def __init__(self):
        self.last_info, self.steps = StepInfo(), 0

    def reset(self):
        self.steps = 0

    def act(self, state, t, reference):
        self.steps += 1
        if self.steps > 3:
            raise RuntimeError("the faulty controller gave up")
        return np.zeros(2)


CONTROLLERS.add("faulty", lambda task, settings: Faulty(), "raises after three steps")


@register_residual
class FaultyResidual(Residual):
    kind = "faulty"
    summary = "raises when evaluated"

    def __init__(self, options=None):
        super().__init__(options or ResidualOptions())
        self.net = torch.nn.Linear(1, 1)

    def forward(self, x, u):
        raise RuntimeError("the faulty residual cannot be evaluated")
''',
}


def test_a_study_records_units_that_raise_marks_what_needs_them_and_finishes_the_rest(tmp_path):
    """End to end, through `mjx-vehicle study`: a controller that raises mid-episode and a residual
    whose training raises (from an installed plugin: someone else's code failing, not a fake)."""
    source, site = tmp_path / "mjxv-faulty", tmp_path / "site"
    for name, text in FAULTY.items():
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        (source / name).write_text(text)
    install(source, site, tmp_path)
    proc = mjx(
        [site], "study", "--duration", "1", "--set", "mppi.num_samples=32", "--set", "mppi.horizon=8",
        "--set", "training.epochs=1", "--set", "collection.rounds=0", "--set", "collection.rand_episodes=2",
        "--set", "collection.rand_duration=1.0",
        "--set", "study.plants=['kinematic']", "--set", "study.paths=['sine']",
        "--set", "study.controllers=['mppi','faulty','faulty-mppi']", "--set", "study.residuals=['faulty']",
        "--set", "study.seeds=[0,1]", "--set", "study.paper_seeds=[0]", "--set", "study.csv_paths=[]",
        "--set", "study.training_seeds=[0]",
        "--set", "study.variants=[]", "--set", "study.videos=false", "--set", "study.paper_protocol=[]",
        "--workers", "2", "--out", "study",
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "study"
    summary = json.loads((out / "summary.json").read_text())
    errors = summary["errors"]
    training = next(k for k in errors if k.startswith("train kinematic_sine_faulty-"))
    assert "the faulty residual cannot be evaluated" in errors[training]
    for name in ("s0", "s1", "paper_s0"):
        name = f"kinematic_sine_faulty-mppi_{name}"
        assert errors[f"episode {name}"] == f"needs {training}, which failed"  # marked, never run
    for name in ("kinematic_sine_faulty_s0", "kinematic_sine_faulty_s1", "kinematic_sine_faulty_paper_s0"):
        assert "the faulty controller gave up" in errors[f"episode {name}"]
    assert len(errors) == 7
    for name in ("kinematic_sine_mppi_s0", "kinematic_sine_mppi_s1", "kinematic_sine_mppi_paper_s0"):
        assert summary["episodes"][name]["steps"] == 20  # the rest finished
    rows = {(r["controller"], r["evaluation"]): r for r in summary["table"]}
    assert rows[("faulty", "phases")]["errors"] == 2 and rows[("faulty-mppi", "phases")]["errors"] == 2
    assert rows[("mppi", "phases")]["errors"] == 0 and rows[("mppi", "phases")]["rmse_x"]["mean"] is not None
    full = (out / "tables" / "full.md").read_text()
    assert "| kinematic | sine | 2 unseen conditions | faulty | — |" in full and full.count("| 0/2 | 2 |") == 2
    assert "ERROR RuntimeError: the faulty residual cannot be evaluated" in (out / "tables" / "training.md").read_text()
