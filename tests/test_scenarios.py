"""Scenarios as files: every plant's own load, a user's file runs and is listed, a bad one exits 2."""

import pytest

from experiments.configuration.config import load_config, loads
from experiments.configuration.study import StudyConfig
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS
from mjx_vehicle.plants.base import SCENARIO_DIR
from mjx_vehicle.scenario import read_scenario

BUILT_IN = sorted(SCENARIO_DIR.glob("*/*.toml"))
SHORT = ("--path", "sine", "--duration", "0.5", "--set", "mppi.num_samples=64")
MY_CAR = """doc = "a dry road, δ(t) off"

[plant]
name = "mujoco-car"
friction = 0.9

[disturbance]
enabled = false

[path]
speed_scale = 1.2
"""


@pytest.mark.parametrize("file", BUILT_IN, ids=lambda f: f"{f.parent.name}/{f.stem}")
def test_every_built_in_scenario_file_loads_for_its_plant(file):
    plant = file.parent.name
    scenario = PLANTS.entry(plant).scenarios[file.stem]
    assert scenario.plant == plant and scenario.doc and scenario == read_scenario(file, file.stem)
    cfg = load_config("quick", plant=plant, flags={"scenario": file.stem})
    assert cfg.scenario == file.stem and cfg.plant.name == plant


def test_every_plant_has_its_default_scenario_first():
    assert [PLANTS.entry(p).default_scenario for p in ("kinematic", "mujoco-car")] == ["paper", "clock"]
    for plant in ("kinematic", "mujoco-car"):
        entry = PLANTS.entry(plant)
        assert next(iter(entry.scenarios)) == entry.default_scenario == load_config("quick", plant=plant).scenario
        assert {f.stem for f in (SCENARIO_DIR / plant).glob("*.toml")} == set(entry.scenarios)


def test_a_users_scenario_file_runs_changes_what_it_says_and_is_recorded(cli, tmp_path, monkeypatch):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "car.toml").write_text(MY_CAR)
    monkeypatch.chdir(tmp_path)  # the path is relative to the working directory
    code, _, err = cli("run", "--plant", "mujoco-car", "--scenario", "mine/car.toml", *SHORT, "--out", "run")
    assert code == 0, err
    cfg = loads((tmp_path / "run" / "config.toml").read_text())
    assert cfg.scenario == "mine/car.toml"  # as given
    assert (cfg.plant.options.friction, cfg.path.speed_scale, cfg.disturbance.enabled) == (0.9, 1.2, False)
    default = load_config("quick", plant="mujoco-car")
    assert default.plant.options.friction == 0.5
    assert cfg.observer.alpha != default.observer.alpha  # nothing of clock's beneath the user's file
    absolute = load_config("quick", plant="mujoco-car", flags={"scenario": str(tmp_path / "mine" / "car.toml")})
    assert absolute.scenario == str(tmp_path / "mine" / "car.toml") and absolute.plant == cfg.plant


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "scenario file FILE not found"),
        ("[plant\nname = 1", "cannot parse scenario file FILE"),
        ('[plant]\nname = "kinematic"\n', "scenario file FILE is for plant kinematic, not mujoco-car"),
        ("doc = 3\n", "scenario file FILE: doc must be a string"),
        ('scenario = "car"\n', "a scenario cannot name a scenario"),
        ("[plant]\nwings = 2\n", "unknown config key plant.wings"),
    ],
    ids=["missing", "malformed", "other-plant", "doc", "nested", "unknown-key"],
)
def test_a_bad_scenario_file_exits_2_with_one_line_and_writes_nothing(cli, tmp_path, text, message):
    file = tmp_path / "bad.toml"
    if text is not None:
        file.write_text(text)
    out = tmp_path / "run"
    code, stdout, err = cli("run", "--plant", "mujoco-car", "--scenario", file, *SHORT, "--out", out)
    assert code == 2 and message.replace("FILE", str(file)) in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and not out.exists()
    if "for plant" not in message and "unknown" not in message:  # list reads it and refuses it the same way
        code, stdout, err = cli("list", "--scenario", file)
        assert code == 2 and message.replace("FILE", str(file)) in err and not stdout


def test_list_shows_each_plants_scenarios_and_a_users_file_under_its_plant(cli, tmp_path):
    code, out, _ = cli("list")
    assert code == 0
    for name in ("paper (default)", "steer", "drag-clock", "clock (default)", "car", "both"):
        assert f"scenario {name}:" in out
    assert "plant.steer_gain=0.6; disturbance.enabled=False" in out
    mine, anyone = tmp_path / "car.toml", tmp_path / "any.toml"
    mine.write_text(MY_CAR)
    anyone.write_text("[path]\nspeed_scale = 2.0\n")
    code, out, err = cli("list", "--scenario", mine, "--scenario", anyone)
    assert code == 0, err
    car = out[out.index("  mujoco-car ") : out.index("paths (")]
    assert f"scenario {mine}: a dry road, δ(t) off" in car
    assert "plant.friction=0.9; disturbance.enabled=False; path.speed_scale=1.2" in car
    assert f"scenario {anyone}: no doc" in out[out.index("name no plant") :] and "path.speed_scale=2.0" in out
    code, _, err = cli("list", "--scenario", "car")
    assert code == 2 and "takes a scenario file" in err
    mine.write_text(MY_CAR.replace("friction", "fiction"))  # a file that names its plant is checked against it
    code, out, err = cli("list", "--scenario", mine)
    assert code == 2 and "unknown config key plant.fiction" in err and not out


def test_a_study_names_scenarios_not_files():
    with pytest.raises(UsageError, match="not files"):
        StudyConfig(scenarios=("car", "mine.toml"))


def test_every_controllers_bicycle_is_given_the_cars_steering_rate():
    """The car's power steering turns at most plant.steer_rate: [vehicle], which every controller's
    bicycle and the trainer read, is tightened to it; a config that asks for less keeps its own."""
    from experiments.configuration.config import load_config
    from experiments.runner import build_controller, build_world

    car = load_config("quick", [], [], flags={"scenario": "car"}, plant="mujoco-car")
    assert car.plant.options.steer_rate == 1.2 and car.vehicle.steer_rate_max == 1.2
    slower = load_config("quick", [], ["plant.steer_rate=0.8"], flags={"scenario": "car"}, plant="mujoco-car")
    assert slower.vehicle.steer_rate_max == 0.8
    own = load_config("quick", [], ["vehicle.steer_rate_max=1.0"], flags={"scenario": "car"}, plant="mujoco-car")
    assert own.vehicle.steer_rate_max == 1.0
    unlimited = load_config("quick", [], ["plant.steer_rate=0"], flags={"scenario": "car"}, plant="mujoco-car")
    assert unlimited.vehicle.steer_rate_max == 2.0
    controller = build_controller("dob-mppi", car, build_world(car))
    assert float(controller.mppi.u_max[1]) == pytest.approx(1.2)


def test_every_controllers_bicycle_is_given_the_cars_steering_lock():
    """The car's knuckles turn at most their joint range (±0.65 rad on the default car): [vehicle]
    δ_max is tightened to the bicycle-equivalent lock, the plant's own clip, on any car file."""
    import math

    from experiments.configuration.config import load_config
    from experiments.runner import build_world

    for flags in ({"scenario": "car"}, {}):
        cfg = load_config("quick", [], [], flags=flags, plant="mujoco-car")
        plant = build_world(cfg).plant
        assert cfg.vehicle.delta_max == plant.physics.delta_limit < 0.65  # the inner wheel's 0.65 rad
        assert plant.physics.geometry.steer_limit(math.inf) == cfg.vehicle.delta_max
    longer = load_config("quick", [], ["plant.wheelbase=4.0"], plant="mujoco-car")  # a lock of its own
    assert longer.vehicle.delta_max == build_world(longer).plant.physics.delta_limit != cfg.vehicle.delta_max
    kinematic = load_config("quick", [], [], plant="kinematic")
    assert kinematic.vehicle.delta_max == load_config("quick").vehicle.delta_max  # a bicycle has no knuckles
