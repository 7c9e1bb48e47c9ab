"""The observer's tuning command: its rule, its files, resume, and its refusal of evaluation seeds."""

import dataclasses
import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from controllers.observers import ObserverConfig
from experiments.analysis.observer_tuning import candidates, choose
from experiments.cli import main as cli_main
from experiments.configuration.conditions import evaluation_seeds
from experiments.configuration.config import load_config
from mjx_vehicle.plants import PLANTS

ROOT = Path(__file__).parent.parent


def test_the_rule_prefers_no_failure_then_the_lowest_mean_then_the_simpler():
    grid = candidates([0.3, 0.6], [0.05], ["xyθ"])
    held3, held6, extra3 = grid[0], grid[1], grid[2]
    assert not held3["extrapolate"] and held3["alpha"] == 0.3 and extra3["extrapolate"] and extra3["beta"] == 0.05

    def rows(c, values, failed=()):
        return [{"candidate": c, "path": p, "seed": 0, "rmse_position": v, "failed": p in failed}
                for p, v in zip(["a", "b"], values, strict=True)]  # fmt: skip

    data = rows(held3, [0.2, 0.2]) + rows(held6, [0.05, 0.05], failed=("b",)) + rows(extra3, [0.1, 0.3])
    assert choose(data, grid, ["a", "b"]) == held3  # the failing one is out; 0.2 = 0.2: the simpler wins
    data = rows(held3, [0.2, 0.2]) + rows(held6, [0.3, 0.3]) + rows(extra3, [0.1, 0.2])
    assert choose(data, grid, ["a", "b"]) == extra3  # the mean over the paths decides


def test_the_rule_per_path_reads_that_path_alone():
    """Per path: α among the held candidates with the chosen channels, loss-free on that path first,
    then the lowest mean there; β among the extrapolated ones at that α."""
    from experiments.analysis.observer_tuning import per_path

    grid = candidates([0.3, 0.6], [0.05, 0.2], ["xyθ"])
    held3, held6 = grid[0], grid[1]
    ab = {(c["alpha"], c["beta"]): c for c in grid if c["extrapolate"]}

    def row(c, path, v, lost=False):
        return {"candidate": c, "path": path, "seed": 0, "rmse_position": v, "failed": lost, "lost": lost}

    data = [row(held3, "a", 0.2), row(held6, "a", 0.1), row(held3, "b", 0.2), row(held6, "b", 0.05, lost=True)]
    data += [row(ab[(0.6, 0.05)], "a", 0.3), row(ab[(0.6, 0.2)], "a", 0.25), row(ab[(0.3, 0.05)], "b", 0.1)]
    data += [row(ab[(0.3, 0.2)], "b", 0.4, lost=True)]
    assert per_path(data, grid, ["a", "b"], held3, 0.05) == {
        "a": {"alpha": 0.6, "beta": 0.2},  # a: α 0.6 is better there, and β 0.2 at it
        "b": {"alpha": 0.3, "beta": 0.05},  # b: α 0.6 was lost there (though lower), β 0.2 lost
    }
    assert choose(data, [held3, held6], ["a", "b"]) == held3  # over both paths: 0.6 lost once


def test_a_per_path_observer_is_what_each_path_s_filters_get():
    """``observer.paths``: the path's own α and β for dob-mppi, dob-ab-mppi and the observer under
    ICODE; another path (a CSV path) takes ``alpha``/``beta``; the online head's memory stays the
    scenario's; a tuning candidate is not overridden by a scenario's table."""
    from controllers.task import Settings
    from experiments.analysis.observer_tuning import tuning_config
    from experiments.runner import build_parts
    from mjx_vehicle.errors import UsageError

    table = ["observer.alpha=0.3", "observer.beta=0.05", 'observer.paths=["sine", "ellipse"]',
             "observer.path_alpha=[0.6, 0.15]", "observer.path_beta=[0.2, 0.1]"]  # fmt: skip
    for path, alpha, beta in (("sine", 0.6, 0.2), ("ellipse", 0.15, 0.1), ("figure8", 0.3, 0.05)):
        for controller in ("dob-mppi", "dob-ab-mppi"):
            cfg = load_config("quick", overrides=[*table, f"path.name={path!r}", f"controller.name={controller!r}"])
            f = build_parts(cfg).controller.filter
            assert (f.alpha, f.beta, f.extrapolate) == (alpha, beta, controller == "dob-ab-mppi")
    observer = ObserverConfig(alpha=0.3, paths=("sine",), path_alpha=(0.6,), path_beta=(0.2,))
    settings = Settings(observer=observer, path="sine")
    assert settings.path_observer.alpha == 0.6 and settings.path_observer.paths == () and settings.observer.alpha == 0.3
    assert observer.on("lane_change") == ObserverConfig(alpha=0.3)
    for bad in (dict(paths=("sine",)), dict(paths=("a", "a"), path_alpha=(0.1, 0.1), path_beta=(0.1, 0.1)),
                dict(paths=("a",), path_alpha=(1.5,), path_beta=(0.1,))):  # fmt: skip
        with pytest.raises(UsageError, match="observer.path"):
            ObserverConfig(**bad)
    car = tuning_config("mujoco-car", "car", "ellipse", 10, candidates([0.6], [0.05], ["all"])[0])
    assert car.observer.paths == () and car.observer.on("ellipse").alpha == 0.6


def main(argv: list[str]) -> int:
    """``mjx-vehicle tune-observer ARGV``."""
    return cli_main(["tune-observer", *argv])


def test_a_tiny_tuning_writes_its_sweep_and_tuned_section_and_resumes(tmp_path, capsys):
    out = tmp_path / "tune"
    argv = ["--plant", "kinematic", "--paths", "sine", "--seeds", "10", "--alpha", "0.3", "0.6",
            "--beta", "0.05", "--channels", "xyθ", "--duration", "2", "--workers", "1", "--widen", "0",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    rows = [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all(r["seed"] == 10 and r["path"] == "sine" for r in rows)
    assert "(chosen)" in (out / "sweep.md").read_text()
    cfg = load_config("quick", files=[str(out / "tuned.toml")])
    chosen = json.loads((out / "chosen.json").read_text())
    held = min((0.3, 0.6), key=lambda a: np.mean([r["rmse_position"] for r in rows if r["candidate"]["alpha"] == a
                                                   and not r["candidate"]["extrapolate"]]))  # fmt: skip
    assert cfg.observer.alpha == chosen["chosen"]["alpha"] == held and not cfg.observer.extrapolate
    assert list(cfg.observer.channels) == ["x", "y", "yaw"] and cfg.observer.beta == 0.05  # β of dob-ab-mppi
    assert (out / "sweep.md").read_text().count("(chosen)") == 2
    assert main(argv) == 0  # a rerun resumes: nothing left to run
    assert len((out / "sweep.jsonl").read_text().splitlines()) == 4
    assert "0 episodes to run (4 done)" in capsys.readouterr().err


def test_a_choice_at_the_edge_of_the_grid_widens_it():
    from experiments.analysis.observer_tuning import ALPHA_FLOOR, widened

    assert widened([0.15, 0.3, 0.6], 0.15) == [0.075, 0.15, 0.3, 0.6]  # the low edge: half of it
    assert widened([0.15, 0.3, 0.6], 0.6) == [0.15, 0.3, 0.6, 1.0]  # the high edge: twice, at most 1
    assert widened([0.15, 0.3, 0.6], 0.3) is None  # inside: a choice
    assert widened([0.3, 1.0], 1.0) is None and widened([ALPHA_FLOOR, 0.3], ALPHA_FLOOR) is None  # the bounds
    assert widened([0.3], 0.3) is None  # one value is no grid to widen


def test_the_tuning_widens_its_grid_where_it_chose_an_edge(tmp_path, capsys):
    """A real tuning on two α values always chooses an edge; with ``--widen 1`` it sweeps one more α
    beyond that edge and chooses among the three."""
    out = tmp_path / "tune"
    argv = ["--plant", "kinematic", "--paths", "sine", "--seeds", "10", "--alpha", "0.3", "0.6", "--beta", "0.05",
            "--channels", "xyθ", "--duration", "2", "--workers", "1", "--widen", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    rows = [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]
    alphas = sorted({r["candidate"]["alpha"] for r in rows})
    assert len(rows) == 6 and len(alphas) == 3 and {0.3, 0.6} <= set(alphas)
    assert "is at the edge of the grid; widening it to" in capsys.readouterr().err
    chosen = json.loads((out / "chosen.json").read_text())["chosen"]["alpha"]
    held = [r for r in rows if not r["candidate"]["extrapolate"]]
    means = {a: np.mean([r["rmse_position"] for r in held if r["candidate"]["alpha"] == a]) for a in alphas}
    assert chosen == min(alphas, key=lambda a: (round(means[a], 3), alphas.index(a)))


def test_evaluation_seeds_and_bad_input_are_refused_with_exit_2(tmp_path, capsys):
    assert {0, 1, 2} <= evaluation_seeds() and 10 not in evaluation_seeds()
    for argv, message in (
        (["--plant", "kinematic", "--seeds", "0"], "evaluation seeds"),
        (["--plant", "kinematic", "--scenario", "wet"], "no scenario 'wet'"),
        (["--plant", "boat"], "unknown plant"),
        (["--plant", "kinematic", "--alpha", "1.5"], "observer.alpha"),
    ):
        assert main([*argv, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("tuned", sorted((ROOT / "docs" / "tuning").glob("*.toml")), ids=lambda p: p.stem)
def test_every_tuned_observer_is_its_scenarios_default(tuned):
    """The scenario files carry the observer that the tuning command wrote (docs/tuning/)."""
    text = tuned.read_text()
    plant = re.search(r"--plant (\S+)", text).group(1)
    scenario = re.search(r"--scenario (\S+)", text)
    entry = PLANTS.entry(plant)
    name = scenario.group(1) if scenario else entry.default_scenario
    observer = tomllib.loads(text)["observer"]
    carried = tomllib.loads((entry.scenario_dir / f"{name}.toml").read_text())["observer"]
    defaults = dataclasses.asdict(ObserverConfig())
    assert {k: v for k, v in observer.items() if k not in carried} == {  # what the file leaves out is the default
        k: list(v) if isinstance(v, tuple) else v for k, v in defaults.items() if k in observer and k not in carried
    }
    assert carried == {k: v for k, v in observer.items() if k in carried}
    cfg = load_config("quick", plant=plant, flags={"scenario": scenario.group(1)} if scenario else {})
    resolved = dataclasses.asdict(
        cfg.observer
    )  # the tuned keys; the harmonic observer's, not tuned here, at their defaults
    as_tuples = {k: tuple(v) if isinstance(v, list) else v for k, v in observer.items()}
    assert {k: v for k, v in resolved.items() if k in observer} == as_tuples
    assert {k: v for k, v in resolved.items() if k not in observer} == {
        k: v for k, v in defaults.items() if k not in observer
    }
