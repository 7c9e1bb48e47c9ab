"""Conditions that seeds draw, in every scenario (δ(t)'s phases, the terrain, the start offset), one
seed one condition and the same numbers; the roles of a study's units, and the refusal of a study
or a tuning command that would evaluate on a choice condition."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from experiments.cli import main
from experiments.configuration.conditions import check_roles, condition_of, evaluation_seeds
from experiments.configuration.config import load_config, plant_of
from experiments.runner import build_parts, build_world, run_config
from experiments.study.plan import plan
from experiments.study.roles import study_conditions
from experiments.study.vocabulary import with_condition
from mjx_vehicle.conditions import ConditionConfig, offset_start
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS

STUDIES = sorted((Path(__file__).parents[1] / "experiments" / "configs" / "study").glob("*.toml"))
SCENARIOS = [(p, s) for p in PLANTS.names() for s in (PLANTS.entry(p).scenarios or {})]


def config(plant: str, scenario: str, seed: int, *overrides: str):
    return load_config("quick", overrides=[f"seed={seed}", *overrides], flags={"scenario": scenario}, plant=plant)


@pytest.mark.parametrize(("plant", "scenario"), SCENARIOS, ids=[f"{p}@{s}" for p, s in SCENARIOS])
def test_every_scenario_draws_its_condition_from_the_seed_but_the_paper_s_realisation(plant, scenario):
    drawn = [condition_of(with_condition(config(plant, scenario, s), True)) for s in (0, 1, 0)]
    assert drawn[0].id != drawn[1].id and drawn[0] == drawn[2]  # two seeds, two conditions; one seed, one
    assert drawn[0].elements.get("start") and drawn[0].id.startswith(f"{plant}@{scenario}:")
    cfg = config(plant, scenario, 0)  # as `run` gets it: the start offset (and hills) drawn, the phase fixed
    assert condition_of(cfg).id != condition_of(dataclasses.replace(cfg, seed=1)).id
    paper = [condition_of(with_condition(config(plant, scenario, s), False)) for s in (0, 1)]
    assert paper[0] == paper[1] and "start" not in paper[0].elements  # the paper's: one realisation
    assert paper[0].elements.get("terrain", "fixed") == "fixed"


def test_the_start_offset_moves_the_first_state_within_its_bounds_in_the_path_s_frame():
    cfg = load_config("quick", overrides=["seed=4", "duration=0.2", "mppi.num_samples=32", "path.name='sine'"])
    parts = build_parts(cfg)
    bounds = cfg.condition.bounds
    assert np.all(np.abs(parts.start) <= bounds) and np.all(np.abs(parts.start) > 0)
    log, _ = run_config(cfg, parts=parts)
    initial = parts.path.initial_state(cfg.vehicle.wheelbase)
    moved = log.state[0] - initial
    lateral, longitudinal, heading, speed = parts.start
    c, s = np.cos(initial[2]), np.sin(initial[2])
    assert np.allclose(moved[:4], [longitudinal * c - lateral * s, longitudinal * s + lateral * c, heading, speed])
    assert np.array_equal(offset_start(initial, np.zeros(4)), initial)
    assert offset_start(initial, [0.0, 0.0, 0.0, -99.0])[3] == 0.0  # the speed stays ≥ 0
    off = dataclasses.replace(cfg, condition=ConditionConfig(lateral=0, longitudinal=0, heading=0, speed=0))
    assert not build_world(off).start.any() and "start" not in condition_of(off).elements
    with pytest.raises(UsageError, match="condition.lateral must be a finite bound ≥ 0"):
        load_config("quick", overrides=["condition.lateral=-1"])
    with pytest.raises(UsageError, match="too large for tracking to start sensibly"):
        load_config("quick", overrides=["condition.heading=1.0"])


def test_the_car_s_hills_are_its_seed_s_and_the_paper_s_realisation_the_fixed_hills():
    cfg = config("mujoco-car", "car", 0)
    heights = {s: build_world(dataclasses.replace(cfg, seed=s)).plant.terrain.heights for s in (0, 1)}
    assert np.abs(heights[0] - heights[1]).max() > 0.3
    assert np.array_equal(build_world(cfg).plant.terrain.heights, heights[0])
    assert condition_of(cfg).elements["terrain"] == 0
    fixed = [build_world(with_condition(dataclasses.replace(cfg, seed=s), False)).plant.terrain.heights for s in (0, 1)]
    assert np.array_equal(*fixed) and not np.array_equal(fixed[0], heights[0])


@pytest.mark.parametrize(("plant", "scenario"), [("kinematic", "steer"), ("mujoco-car", "car")])
def test_the_same_config_and_seed_give_the_same_numbers(plant, scenario):
    cfg = config(plant, scenario, 3, "duration=0.5", "mppi.num_samples=32", "path.name='sine'")
    (a, ma), (b, mb) = run_config(cfg), run_config(cfg)
    assert np.array_equal(a.state, b.state) and ma["rmse_position"] == mb["rmse_position"]
    c, _ = run_config(dataclasses.replace(cfg, seed=4))
    assert not np.array_equal(a.state[0], c.state[0])  # another seed, another condition


def study_plan(*overrides: str, files=()):
    cfg = load_config("quick", files, overrides)
    configs = {}
    for key in cfg.study.keys:
        plant, scenario = plant_of(key)
        flags = {"scenario": scenario} if scenario else {}
        configs[key] = load_config("quick", files, overrides, flags=flags, plant=plant)
    return plan(cfg, configs)


@pytest.mark.parametrize("study", [None, *STUDIES], ids=lambda p: "make-study" if p is None else p.stem)
def test_no_evaluation_condition_of_a_named_study_is_a_choice_condition(study):
    planned = study_plan(files=[str(study)] if study else ())
    rows = study_conditions(planned)
    check_roles(rows)  # raises on an overlap
    assert {r["role"] for r in rows} == {"choice", "evaluation"}
    assert all(set(r) == {"unit", "role", "protocol", "condition"} for r in rows)
    trained = {"train"} if planned.trainings else set()  # a study of observers alone trains nothing
    decomposed = {"decomposition"} if planned.decompositions else set()
    assert {r["unit"].split()[0] for r in rows} >= {*trained, *decomposed, "tune-observer", "episode"}
    parts = {r["unit"].split(" ", 2)[2]: r["role"] for r in rows if r["unit"].startswith("decomposition")}
    fits, tests = {"D_rand", "fit laps", "fit worlds"}, {"test laps", "test worlds"}
    assert not decomposed or {"D_rand", "fit laps", "test laps"} <= set(parts) <= fits | tests
    assert all(role == ("evaluation" if part in tests else "choice") for part, role in parts.items())
    paper = [r for r in rows if r["protocol"] == "paper" and r["role"] == "evaluation"]
    assert all("_paper_" in r["unit"] and r["unit"].startswith("episode kinematic") for r in paper)


@pytest.mark.parametrize(
    ("overrides", "chose"),
    [
        (["study.seeds=[10]"], "tune-observer kinematic@paper"),  # the observer's tuning seeds
        (["study.plants=['kinematic']", "disturbance.enabled=false", "condition.lateral=0", "condition.longitudinal=0",
          "condition.heading=0", "condition.speed=0"], "train kinematic_"),  # nothing random: every condition one
    ],
)  # fmt: skip
def test_a_study_that_would_evaluate_on_a_choice_condition_is_refused(tmp_path, capsys, overrides, chose):
    out = tmp_path / "study"
    argv = ["study", *(a for o in overrides for a in ("--set", o)), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "would evaluate on the condition" in err and f"which {chose}" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["tune-observer", "--plant", "kinematic", "--seeds", "3"],
        ["scenario-choice", "--scenario", "car", "--candidate", "a", "--seeds", "4"],
        ["scenario-sweep", "--first-seed", "2"],
    ],
)
def test_every_tuning_command_refuses_the_evaluation_seeds_of_every_named_study(tmp_path, capsys, argv):
    assert {0, 1, 2, 3, 4} <= evaluation_seeds()
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "are evaluation seeds of a preset or a named study" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_the_plan_hold_check_records_its_choice_conditions_and_refuses_evaluation_seeds(tmp_path, capsys):
    """scripts/plan_hold_check.py drives each seed once per hold and writes the conditions it drove,
    each a choice (one per seed: both holds drive the same condition); seeds a study evaluates, and a
    checkpoint that cannot be read, are one line and exit 2."""
    import importlib.util

    from controllers.checkpoint import save_checkpoint
    from controllers.residuals import RESIDUALS, make_residual
    from mjx_vehicle.conventions import VehicleParams

    spec = importlib.util.spec_from_file_location("plan_hold_check", Path("scripts/plan_hold_check.py"))
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    model = tmp_path / "icode.pt"
    save_checkpoint(model, make_residual("icode", RESIDUALS.get("icode").Options(hidden=(4,))), VehicleParams(),
                    "kinematic", {})  # fmt: skip
    argv = ["--plant", "kinematic", "--model", f"sine={model}", "--seeds", "2", "--set", "duration=1.0",
            "--set", "disturbance.random_phase=true", "--out", str(tmp_path / "out")]  # fmt: skip
    assert script.main(argv) == 0
    rows = json.loads((tmp_path / "out" / "conditions.json").read_text())["conditions"]
    assert [r["unit"] for r in rows] == [f"plan-hold-check sine {h} {s}" for s in (5_000_001, 5_000_002)
                                         for h in ("plan", "step")]  # fmt: skip
    assert {r["role"] for r in rows} == {"choice"}
    assert rows[0]["condition"] == rows[1]["condition"] != rows[2]["condition"] == rows[3]["condition"]
    assert "| sine | 2 |" in (tmp_path / "out" / "plan-hold.md").read_text()
    capsys.readouterr()
    assert script.main([*argv[:4], "--first-seed", "0", "--seeds", "1"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert script.main(["--plant", "kinematic", "--model", f"sine={tmp_path / 'none.pt'}", "--seeds", "1"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
