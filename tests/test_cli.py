"""`mjx-vehicle run` and `list`: outputs, determinism, and every kind of bad input → exit 2."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from experiments.configuration.config import dumps, load_config, loads
from mjx_vehicle.metrics import TIMING_KEYS

FAST = ("--duration", "1.0", "--set", "mppi.num_samples=64", "--set", "mppi.horizon=10")
REQUIRED_KEYS = {
    "rmse_x",
    "rmse_y",
    "rmse_yaw",
    "cross_track_rmse",
    "cross_track_max",
    "accel_rate_std",
    "steer_rate_std",
    "control_ms_median",
    "control_ms_p95",
    "failed",
    "failure_reason",
}


def test_list_names_every_registry(cli):
    code, out, _ = cli("list")
    assert code == 0
    for name in ("kinematic", "ellipse", "sine", "figure8", "mppi", "oracle-mppi", "icode", "quick", "paper"):
        assert name in out


def test_run_writes_the_documented_files(cli, tmp_path):
    out = tmp_path / "run"
    code, stdout, err = cli("run", "--path", "ellipse", "--controller", "oracle-mppi", *FAST, "--out", out)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "episode.npz", "metrics.json", "trajectory.png"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert REQUIRED_KEYS <= set(metrics)
    cfg = loads((out / "config.toml").read_text())
    assert (cfg.path.name, cfg.controller.name, cfg.mppi.num_samples, cfg.duration) == (
        "ellipse",
        "oracle-mppi",
        64,
        1.0,
    )
    assert "RMSE x" in stdout
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary left behind


def test_same_config_and_seed_give_identical_results(cli, tmp_path):
    runs = []
    for name in ("a", "b"):
        code, _, err = cli(
            "run", "--path", "figure8", "--controller", "mppi", *FAST, "--seed", "7", "--out", tmp_path / name
        )
        assert code == 0, err
        runs.append(json.loads((tmp_path / name / "metrics.json").read_text()))
    a, b = ({k: v for k, v in r.items() if k not in TIMING_KEYS} for r in runs)
    assert a == b
    ea, eb = (np.load(tmp_path / n / "episode.npz") for n in ("a", "b"))
    np.testing.assert_array_equal(ea["state"], eb["state"])
    np.testing.assert_array_equal(ea["control"], eb["control"])
    code, _, _ = cli("run", "--path", "figure8", "--controller", "mppi", *FAST, "--seed", "8", "--out", tmp_path / "c")
    other = np.load(tmp_path / "c" / "episode.npz")
    assert not np.array_equal(other["control"], ea["control"])  # the seed matters


def test_run_from_a_csv_path(cli, tmp_path):
    f = tmp_path / "line.csv"
    f.write_text("t,x,y\n" + "".join(f"{t},{2.0 * t},{0.5 * t}\n" for t in range(0, 11)))
    code, _, err = cli(
        "run",
        "--path-file",
        f,
        "--controller",
        "mppi",
        *FAST,
        "--set",
        "disturbance.enabled=false",
        "--out",
        tmp_path / "run",
    )
    assert code == 0, err
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["cross_track_max"] < 0.2


def bad_toml(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[mppi\nnum_samples = 3\n")
    return ["--config", f]


def bad_csv(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("t,x,y\n0,0,0\n1,1,1\n")
    return ["--path-file", f]


BAD_INPUTS = {
    "unknown plant": (["--plant", "hovercraft"], "unknown plant 'hovercraft'; known: kinematic"),
    "unknown path": (["--path", "circle"], "unknown path 'circle'"),
    "unknown controller": (["--controller", "pid"], "unknown controller 'pid'"),
    "unknown key": (["--set", "mppi.num_sample=5"], "unknown config key mppi.num_sample"),
    "unknown section": (["--set", "mpc.horizon=5"], "unknown config key mpc"),
    "wrong type": (["--set", "mppi.num_samples=abc"], "mppi.num_samples: expected an integer"),
    "float for int": (["--set", "mppi.horizon=2.5"], "mppi.horizon: expected an integer"),
    "K < 1": (["--set", "mppi.num_samples=0"], "mppi.num_samples must be ≥ 1"),
    "H < 1": (["--set", "mppi.horizon=0"], "mppi.horizon must be ≥ 1"),
    "dt <= 0": (["--set", "vehicle.dt=0"], "vehicle.dt must be in (0, 1e6]"),
    "dt tiny": (["--set", "vehicle.dt=1e-300"], "vehicle.dt must be a control period in [0.001, 1] s, got 1e-300"),
    "dt huge": (["--set", "vehicle.dt=5"], "vehicle.dt must be a control period in [0.001, 1] s"),
    "lambda <= 0": (["--set", "mppi.temperature=-1"], "mppi.temperature must be > 0"),
    "negative covariance": (["--set", "mppi.noise_cov=[-0.1,0.5]"], "mppi.noise_cov must be 2 positive"),
    "wrong list length": (["--set", "disturbance.amplitude=[1,2]"], "expected a list of 3 values"),
    "bad --set": (["--set", "mppi"], "--set expects section.key=value"),
    "malformed TOML list": (["--set", "mppi.noise_cov=[0.1,"], "mppi.noise_cov: '[0.1,' is not a TOML value"),
    "malformed TOML string": (["--set", "plant.name='kinematic"], "is not a TOML value"),
    "missing config": (["--config", "/nonexistent.toml"], "config file not found"),
    "unknown preset": (["--preset", "huge"], "unknown preset 'huge'"),
    "model for mppi": (["--model", "m.pt"], "unknown config key controller.model: controller mppi has no options"),
    "bad seed": (["--seed", "x"], "invalid int value"),
    "negative seed": (["--seed", "-1"], "seed must be ≥ 0"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_exit_2_nothing_written(cli, tmp_path, case):
    args, message = BAD_INPUTS[case]
    out = tmp_path / "run"
    code, _, err = cli("run", "--duration", "0.5", *args, "--out", out)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("make_args", [bad_toml, bad_csv])
def test_bad_files_are_one_line_exit_2(cli, tmp_path, make_args):
    args = make_args(tmp_path)
    code, _, err = cli("run", *args, "--out", tmp_path / "run")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_an_out_dir_holding_a_run_is_not_overwritten(cli, tmp_path):
    out = tmp_path / "run"
    assert cli("run", *FAST, "--out", out)[0] == 0
    before = (out / "metrics.json").read_bytes()
    code, _, err = cli("run", *FAST, "--seed", "3", "--out", out)
    assert code == 2 and "already exists and is not empty" in err
    assert (out / "metrics.json").read_bytes() == before


def test_console_script_bad_input_has_no_traceback(tmp_path):
    exe = [sys.executable, "-m", "experiments.cli"]
    proc = subprocess.run(
        [*exe, "run", "--path", "nowhere", "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "mjx-vehicle: error: unknown path 'nowhere'; known: ellipse, figure8, sine"
    proc = subprocess.run([*exe, "run"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--out" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_the_mujoco_car_gets_its_default_scenario_and_the_user_overrides_it(cli, tmp_path):
    code, _, err = cli("run", "--plant", "mujoco-car", *FAST, "--out", tmp_path / "a")
    assert code == 0, err
    cfg = loads((tmp_path / "a" / "config.toml").read_text())
    assert (cfg.disturbance.mode, cfg.path.speed_scale, cfg.plant.options.tyres) == ("road", 1.6, "magic-formula")
    assert cfg.plant.options.friction == 0.5 and round(cfg.vehicle.delta_max, 4) == 0.5488  # the lock, inside 0.55
    code, _, err = cli("run", "--plant", "mujoco-car", *FAST, "--set", "path.speed_scale=1.0", "--out", tmp_path / "b")
    assert code == 0, err
    assert loads((tmp_path / "b" / "config.toml").read_text()).path.speed_scale == 1.0
    assert loads((tmp_path / "a" / "config.toml").read_text()) != loads((tmp_path / "b" / "config.toml").read_text())
    kinematic = cli("run", *FAST, "--out", tmp_path / "c")
    assert kinematic[0] == 0 and loads((tmp_path / "c" / "config.toml").read_text()).disturbance.mode == "velocity"


def test_named_scenarios_are_listed_chosen_by_flag_and_recorded(cli, tmp_path):
    code, out, _ = cli("list")
    assert code == 0
    for name in ("clock (default)", "car", "both"):
        assert f"scenario {name}:" in out
    code, _, err = cli("run", "--plant", "mujoco-car", "--scenario", "car", *FAST, "--out", tmp_path / "car")
    assert code == 0, err
    cfg = loads((tmp_path / "car" / "config.toml").read_text())
    assert cfg.scenario == "car" and not cfg.disturbance.enabled and cfg.plant.options.terrain == "hills"
    assert cfg.plant.options.drivetrain == "torque" and cfg.plant.options.steer_rate > 0
    code, _, err = cli("run", "--plant", "mujoco-car", "--scenario", "both", *FAST, "--set", "plant.power=80000",
                       "--out", tmp_path / "both")  # fmt: skip
    assert code == 0, err
    cfg = loads((tmp_path / "both" / "config.toml").read_text())
    assert cfg.disturbance.enabled and cfg.disturbance.mode == "road" and cfg.plant.options.power == 80000
    default = loads(dumps(load_config("quick", plant="mujoco-car")))
    assert default.scenario == "clock" and default.plant.options.terrain == ""
    code, _, err = cli(
        "run", "--scenario", "steer-clock", *FAST, "--out", tmp_path / "steer"
    )  # the kinematic plant's own knobs
    assert code == 0, err
    cfg = loads((tmp_path / "steer" / "config.toml").read_text())
    assert cfg.plant.options.steer_gain == 0.6 and cfg.disturbance.enabled
    kinematic = load_config("quick")
    assert kinematic.scenario == "paper" and kinematic.plant.options.steer_gain == 1.0 and kinematic.disturbance.enabled
    for args, message in (
        (
            ("--plant", "mujoco-car", "--scenario", "moon"),
            "unknown scenario 'moon' for mujoco-car; its scenarios: clock, both, car (or a FILE.toml)",
        ),
        (
            ("--scenario", "car"),
            "unknown scenario 'car' for kinematic; its scenarios: paper, drag, drag-clock, steer, steer-clock "
            "(or a FILE.toml)",
        ),
    ):
        code, _, err = cli("run", *args, *FAST, "--out", tmp_path / "bad")
        assert code == 2 and err.strip() == f"mjx-vehicle: error: {message}" and not (tmp_path / "bad").exists()


def test_oracle_mppi_on_an_mjcf_plant_points_to_mujoco_mppi(cli, tmp_path):
    code, _, err = cli("run", "--plant", "mujoco-car", "--controller", "oracle-mppi", *FAST, "--out", tmp_path / "o")
    assert code == 2 and "use mujoco-mppi" in err and not (tmp_path / "o").exists()
    code, _, err = cli("run", "--controller", "mujoco-mppi", *FAST, "--out", tmp_path / "k")
    assert code == 2 and "rolls out the plant's own physics" in err


def test_mismatch_writes_its_tables_and_the_known_drift_explains_the_kinematic_plant(cli, tmp_path):
    out = tmp_path / "mm"
    code, _, err = cli("mismatch", "--path", "sine", "--horizon", "5", *FAST, "--out", out)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "config.toml", "mismatch.csv", "mismatch.json", "mismatch.md", "mismatch.png",
    ]  # fmt: skip
    report = json.loads((out / "mismatch.json").read_text())
    on = next(r for r in report["results"] if r["disturbance"])
    off = next(r for r in report["results"] if not r["disturbance"])
    for steps in ("1", "5"):
        assert (
            on["models"]["nominal"][steps]["position_rmse"] > 10 * on["models"]["delta-known"][steps]["position_rmse"]
        )
        assert off["models"]["nominal"][steps]["position_rmse"] < 1e-9  # the kinematic plant is the nominal model
    assert "delta-known" in (out / "mismatch.md").read_text()
    d = report["decomposition"]["sine"]  # the kinematic plant's mismatch is the clock: knowing δ(t) removes it all
    assert d["clock_share"] > 0.999 and d["windows"] == 2 * 4  # 20 steps, a branch every 5th with 5 steps left
    assert math.isclose(d["clock_share"] + d["state_share"] + d["unexplained_share"], 1.0)
    assert "state_share" in (out / "mismatch.md").read_text()
    code, _, err = cli("mismatch", "--path-file", "x.csv", "--out", tmp_path / "bad")
    assert code == 2 and "registered paths" in err


OTHER_BAD_INPUTS = {
    "train: unknown residual": (["train", "--residual", "gru"], "invalid choice: 'gru'"),
    "train: unknown plant": (["train", "--plant", "hovercraft"], "unknown plant 'hovercraft'"),
    "train: epochs < 1": (["train", "--set", "training.epochs=0"], "training.epochs must be ≥ 1"),
    "train: bad excitation": (["train", "--set", "collection.excitation.hold=[5,2]"], "must be ordered ranges"),
    "train: unknown key": (["train", "--set", "training.epoch=3"], "unknown config key training.epoch"),
    "train: a moved key": (["train", "--set", "training.protocol=paper"], "has moved: it is collection.protocol now"),
    "train: a moved table": (["train", "--set", "training.excitation.mode=plan"], "it is collection.excitation now"),
    "train: one tiny D_rand episode": (
        ["train", "--set", "collection.rand_episodes=1", "--set", "collection.rand_duration=0.05"],
        "D_rand is too small to fit: 1 transition(s) from 1 episode(s) of at most 0.05 s; 1 transition(s) and "
        "1 window(s) of 1 step(s) are left for training after the validation split, and the fit needs 2 and 1: "
        "raise collection.rand_duration or collection.rand_episodes",
    ),
    "train: no window of k steps": (
        ["train", "--set", "collection.rand_duration=0.2", "--set", "training.rollout_steps=5"],
        "0 window(s) of 5 step(s)",
    ),
    "mismatch: a path file": (["mismatch", "--path-file", "x.csv"], "not --path-file"),
    "mismatch: horizon < 1": (["mismatch", "--horizon", "0"], "--horizon must be ≥ 1"),
    "mismatch: no test lap": (["mismatch", "--test-laps", "0"], "--test-laps ≥ 1"),
    "mismatch: no decomposition seed": (["mismatch", "--decomposition-seeds", "0"], "--decomposition-seeds must be 1"),
    "mismatch: horizon past the episode": (["mismatch", "--duration", "0.5"], "needs episodes longer than 10 steps"),
    "mismatch: unknown path": (["mismatch", "--path", "loop"], "unknown path 'loop'"),
    "mismatch: unknown controller": (["mismatch", "--controller", "pid"], "unknown controller 'pid'"),
    "bench: steps < 5": (["bench", "--steps", "2"], "--steps must be ≥ 5"),
    "bench: threads < 1": (["bench", "--threads", "0"], "--threads must be ≥ 1"),
    "bench: unknown preset": (["bench", "--preset", "huge", "--steps", "5"], "unknown preset 'huge'"),
    "bench: no CUDA": (["bench", "--device", "cuda", "--steps", "5", "--preset", "quick"], "sees no CUDA device"),
}


@pytest.mark.parametrize("case", sorted(OTHER_BAD_INPUTS))
def test_bad_input_to_train_mismatch_and_bench_is_one_line_exit_2_nothing_written(cli, tmp_path, case, monkeypatch):
    args, message = OTHER_BAD_INPUTS[case]
    monkeypatch.chdir(tmp_path)
    out = ["--out", str(tmp_path / "out")] if args[0] != "bench" else ["--out", str(tmp_path / "out" / "b.json")]
    code, _, err = cli(*args, *out)
    assert code == 2, err
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_a_d_rand_whose_episodes_end_at_once_is_exit_2_before_anything_is_written(cli, tmp_path):
    """Each episode ends after its first step (0 m from the path is too far): 2 transitions, one
    episode held out, 1 left to fit — found once D_rand is collected, before any fit or file."""
    out = tmp_path / "out"
    code, _, err = cli(
        "train", "--duration", "3", "--set", "collection.rand_episodes=2", "--set", "collection.rand_duration=1.0",
        "--set", "collection.excitation.max_distance=0", "--set", "mppi.num_samples=64", "--out", out,
    )  # fmt: skip
    assert code == 2, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("mjx-vehicle: error: D_rand is too small to fit: 2 transition(s)") and "ended early" in last
    assert "Traceback" not in err and not out.exists()


def test_a_moved_training_key_in_a_file_says_where_it_is_now(cli, tmp_path):
    old = tmp_path / "old.toml"
    old.write_text('[training]\nepochs = 3\nrounds = 1\n\n[training.excitation]\nmode = "plan"\n')
    code, _, err = cli("train", "--config", old, "--out", tmp_path / "out")
    assert code == 2
    assert err == "mjx-vehicle: error: config key training.excitation has moved: it is collection.excitation now\n"
    old.write_text("[training]\nepochs = 3\nrounds = 1\n")
    code, _, err = cli("train", "--config", old, "--out", tmp_path / "out")
    assert code == 2 and err.strip().endswith("config key training.rounds has moved: it is collection.rounds now")
    assert not (tmp_path / "out").exists()


def test_threads_above_the_core_count_warn_in_one_line_at_load(capsys):
    from experiments.configuration.devices import check_threads

    cores = os.cpu_count()
    check_threads.cache_clear()
    assert load_config("quick", overrides=[f"threads={cores}"]).threads == cores
    assert capsys.readouterr().err == ""
    for _ in range(2):  # once per process and value: a study loads the config once per plant
        assert load_config("quick", overrides=[f"threads={cores + 1}"]).threads == cores + 1  # not an error
    err = capsys.readouterr().err
    assert err.startswith(f"mjx-vehicle: warning: threads = {cores + 1} is more than this machine's {cores} cores")
    assert len(err.strip().splitlines()) == 1
    check_threads.cache_clear()


def test_render_bad_input_is_one_line_exit_2_and_writes_nothing(cli, tmp_path):
    code, _, err = cli("render", tmp_path / "missing")
    assert code == 2 and "holds no run" in err and len(err.strip().splitlines()) == 1
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text("[nope]\nx = 1\n")
    (run / "episode.npz").write_bytes(b"not an npz")
    code, _, err = cli("render", run)
    assert code == 2 and "unknown config key nope" in err and len(err.strip().splitlines()) == 1
    (run / "config.toml").write_text("duration = 1.0\n")
    code, _, err = cli("render", run)
    assert code == 2 and "cannot read" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in run.iterdir()) == ["config.toml", "episode.npz"]


def test_the_planner_and_observer_keys_run_from_the_command_line(cli, tmp_path):
    """mujoco-mppi with a spline plan, the kept plan, predictive sampling and coarse copies, and
    dob-mppi with the extrapolating observer: each runs, records its keys, and a bad one is a usage
    error that writes nothing."""
    import tomllib

    planner = ("--set", "controller.samples=8", "--set", "controller.knots=4", "--set", "controller.keep_plan=true",
               "--set", "controller.update='predictive'", "--set", "controller.timestep=0.025")  # fmt: skip
    out = tmp_path / "spline"
    code, _, err = cli("run", "--plant", "mujoco-car", "--controller", "mujoco-mppi", *FAST, *planner, "--out", out)
    assert code == 0, err
    saved = tomllib.loads((out / "config.toml").read_text())["controller"]
    assert (saved["knots"], saved["update"], saved["timestep"]) == (4, "predictive", 0.025)
    assert json.loads((out / "metrics.json").read_text())["steps"] == 20
    out = tmp_path / "observer"
    code, _, err = cli("run", "--controller", "dob-mppi", *FAST, "--set", "observer.extrapolate=true", "--out", out)
    assert code == 0, err
    assert tomllib.loads((out / "config.toml").read_text())["observer"]["extrapolate"] is True
    code, _, err = cli("run", "--plant", "mujoco-car", "--controller", "mujoco-mppi", *FAST, "--set",
                       "controller.knots=11", "--out", tmp_path / "bad")  # fmt: skip
    assert code == 2 and "controller.knots" in err and not (tmp_path / "bad").exists()


def test_a_sample_count_beyond_the_machines_memory_is_refused_before_it_is_allocated(tmp_path):
    """K = 10⁹ at H = 20 would allocate K × H × (5 + 2) float32s (560 GB) and swap the machine to
    death; the config is refused at load with one line naming the key and the bytes."""
    out = tmp_path / "r"
    args = ["run", "--plant", "kinematic", "--path", "ellipse", "--set", "mppi.num_samples=1000000000"]
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.cli", *args, "--out", str(out)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and not out.exists()
    line = proc.stderr.strip()
    assert len(line.splitlines()) == 1
    assert line.startswith("mjx-vehicle: error: mppi.num_samples = 1000000000 needs at least 560000000000 bytes")


def test_the_memory_trip_counts_the_dtype_and_names_the_planners_own_key():
    from controllers.mppi import MPPIConfig, rollout_bytes
    from controllers.physics_mppi import PhysicsMPPIOptions
    from mjx_vehicle.errors import UsageError

    assert rollout_bytes(MPPIConfig()) == 3000 * 20 * 7 * 4
    assert rollout_bytes(MPPIConfig(dtype="float64")) == 3000 * 20 * 7 * 8
    with pytest.raises(UsageError, match=r"^controller.samples = 1000000000 needs at least"):
        PhysicsMPPIOptions(samples=10**9).mppi(MPPIConfig())


TOOL_BAD_INPUTS = {
    "summarize": (["/nonexistent-study"], "is not a directory"),
    "tune-observer": (["--plant", "boat", "--out", "OUT"], "unknown plant"),
    "observer-loop": (["OUT"], "no episode log at"),
    "time-split": (["OUT"], "is not a study directory"),
    "floor": (["OUT"], "holds no study"),
    "anatomy": (["OUT"], "holds no study"),
    "compare-studies": (["OUT", "OUT"], "holds no readable summary.json"),
    "learner-sweep": ([":training.lr=1"], "NAME:section.key=value"),
    "scenario-choice": (["--scenario", "car", "--candidate", ":x", "--out", "OUT"], "a candidate is NAME"),
    "scenario-sweep": (["--seeds", "0", "--out", "OUT"], "--seeds and --workers must be ≥ 1"),
}
"""Each tool that once ran only as ``python -m experiments.*``, now a subcommand: one bad input each."""


@pytest.mark.parametrize("tool", sorted(TOOL_BAD_INPUTS))
def test_every_tool_is_a_subcommand_with_help_and_one_line_errors(cli, tmp_path, tool):
    from experiments.cli import TOOLS, build_parser

    assert set(TOOL_BAD_INPUTS) == set(TOOLS)
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args([tool, "--help"])
    assert exit_.value.code == 0
    args, message = TOOL_BAD_INPUTS[tool]
    out = tmp_path / "out"
    code, _, err = cli(tool, *[str(out) if a == "OUT" else a for a in args])
    assert code == 2 and message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
    code, _, err = cli(tool, "--no-such-flag")
    assert code == 2 and len(err.strip().splitlines()) == 1
