"""The study runner (tables, resume, refusal of a mismatched directory) and the bench command."""

import json

import pytest

from experiments.bench import run_bench

SMALL = (
    "--duration",
    "1.0",
    "--set",
    "mppi.num_samples=64",
    "--set",
    "mppi.horizon=10",
    "--set",
    "study.paths=['ellipse','sine']",
    "--set",
    "study.seeds=[0,1]",
    "--set",
    "study.plants=['kinematic']",
    "--set",
    "study.controllers=['mppi','oracle-mppi']",
)


def test_study_writes_tables_and_resumes(cli, tmp_path):
    out = tmp_path / "study"
    code, _, err = cli("study", *SMALL, "--out", out)
    assert code == 0, err
    assert (out / "config.toml").exists() and (out / "summary.json").exists()
    assert len(list((out / "episodes").glob("*.npz"))) == 2 * 2 * 2
    table = (out / "tables" / "table2.md").read_text()
    assert "oracle-mppi" in table and "±" in table
    assert (out / "tables" / "table2.csv").read_text().startswith("plant,path,controller,seeds,failed")
    assert len(list((out / "figures").glob("trajectories_*.png"))) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["episodes"]) == 8 and len(summary["table"]) == 4

    done = out / "episodes" / "kinematic_ellipse_mppi_s0.npz"
    stamp = done.stat().st_mtime_ns
    (out / "episodes" / "kinematic_sine_mppi_s1.json").unlink()  # as if interrupted before this one finished
    code, _, err = cli("study", *SMALL, "--out", out)
    assert code == 0 and "resuming: 7/8" in err
    assert done.stat().st_mtime_ns == stamp  # finished episodes were not rerun


def test_study_refuses_a_directory_with_another_config(cli, tmp_path):
    out = tmp_path / "study"
    assert cli("study", *SMALL, "--out", out)[0] == 0
    code, _, err = cli("study", *SMALL, "--seed", "5", "--out", out)
    assert code == 2 and "different config" in err


def test_study_validates_before_writing(cli, tmp_path):
    code, _, err = cli("study", "--set", "study.controllers=['mppi','nope']", "--out", tmp_path / "s")
    assert code == 2 and "unknown controller 'nope'" in err
    assert not (tmp_path / "s").exists()


def test_bench_times_both_controllers_and_the_learned_models(tmp_path):
    result = run_bench(["quick"], steps=5, out=tmp_path / "bench.json", learned_steps=2)
    row = result["rows"][0]
    assert row["K"] == 1000 and row["ours"]["median_ms"] > 0
    assert row["pytorch_mppi"]["available"] and row["pytorch_mppi"]["median_ms"] > 0
    written = json.loads((tmp_path / "bench.json").read_text())
    assert written["rows"][0]["preset"] == "quick"
    learned = {r["variant"]: r for r in written["learned"]}
    assert {"icode (two networks, per RK4 stage)", "icode, hold = step", "node, hold = step"} <= set(learned)
    full, held = learned["icode (two networks, per RK4 stage)"], learned["icode, hold = step"]
    assert full["gflop_per_step"] == pytest.approx(4 * held["gflop_per_step"])  # 4 RK4 stages vs 1
    assert 0 < full["bound_fraction"] < 1.5 and full["matmul_gflops"] > 0


@pytest.mark.slow
def test_bench_meets_the_latency_targets():
    """Issue targets: paper preset (K=3000, H=20) ≤ 20 ms per control step on a 2-core CPU, and
    no slower than pytorch-mppi at equal K, H and dynamics."""
    row = run_bench(["paper"], steps=60, learned_steps=0)["rows"][0]
    assert row["ours"]["median_ms"] <= 20.0
    assert row["ratio_ours_over_pytorch_mppi"] <= 1.0


def test_a_study_runs_each_controller_where_it_applies_and_each_plant_in_its_scenario(cli, tmp_path):
    out = tmp_path / "study"
    code, _, err = cli(
        "study", "--duration", "0.5", "--set", "mppi.num_samples=32", "--set", "mppi.horizon=8",
        "--set", "study.plants=['kinematic','mujoco-car']", "--set", "study.paths=['sine']",
        "--set", "study.controllers=['mppi','oracle-mppi','mujoco-mppi']", "--set", "study.seeds=[0,1]",
        "--set", "controller.name='mujoco-mppi'", "--set", "controller.samples=8", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    names = sorted(p.stem for p in (out / "episodes").glob("*.json"))
    assert names == [
        "kinematic_sine_mppi_s0",
        "kinematic_sine_mppi_s1",
        "kinematic_sine_oracle-mppi_s0",
        "kinematic_sine_oracle-mppi_s1",
        "mujoco-car_sine_mppi_s0",
        "mujoco-car_sine_mppi_s1",
        "mujoco-car_sine_mujoco-mppi_s0",
    ]  # fmt: skip  (oracle on the bicycle only, mujoco-mppi on the car only and on the reduced seeds)
    from experiments.config import loads

    car = loads((out / "configs" / "mujoco-car.toml").read_text())
    assert car.disturbance.mode == "road" and car.path.speed_scale == 1.6  # the car's default scenario
    assert loads((out / "configs" / "kinematic.toml").read_text()).disturbance.mode == "velocity"
    rows = json.loads((out / "summary.json").read_text())["table"]
    assert {(r["plant"], r["controller"], r["seeds"]) for r in rows} == {
        ("kinematic", "mppi", 2),
        ("kinematic", "oracle-mppi", 2),
        ("mujoco-car", "mppi", 2),
        ("mujoco-car", "mujoco-mppi", 1),
    }


@pytest.mark.slow
def test_the_learned_model_bench_meets_the_speed_targets():
    """Issue targets on this 2-core CPU: quick-preset icode-mppi (hold = step, the default) ≤ 50 ms
    per step; the paper-size ICODE rollout at ≥ 50% of the matmul rate measured in the same run."""
    from experiments.bench_learned import learned_rows

    rows = {(r["preset"], r["variant"]): r for r in learned_rows(["quick", "paper"], steps=10)}
    assert rows[("quick", "icode, hold = step")]["median_ms"] <= 50.0
    assert rows[("paper", "icode (two networks, per RK4 stage)")]["bound_fraction"] >= 0.5
