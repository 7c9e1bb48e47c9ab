"""The bench command: both controllers and the learned models timed, and (slow) the speed targets."""

import json

import pytest

from experiments.bench import run_bench


def test_bench_times_both_controllers_and_the_learned_models(tmp_path):
    result = run_bench(
        ["quick"], steps=5, out=tmp_path / "bench.json", learned_steps=2, plant_seconds=0.5, planner_steps=2
    )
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
    plants = {r["scenario"]: r for r in written["plant"]}
    assert set(plants) == {"clock", "car", "both"}
    assert all(0 < r["median_x_real_time"] <= r["best_x_real_time"] for r in plants.values())
    planners = {r["variant"]: r for r in written["planner"]}
    assert set(planners) == {"default", "spline", "fine"}
    assert planners["fine"]["timestep"] == 0.005 and planners["default"]["timestep"] == 0.025
    assert planners["spline"]["knots"] == 10 and planners["default"]["iterations"] == 2
    for r in planners.values():
        assert 0 < r["median_ms"] <= r["p95_ms"] and r["rollouts_per_s"] > 0
        assert r["physics_steps_per_s"] == pytest.approx(r["rollouts_per_s"] * 20 * round(0.05 / r["timestep"]))


@pytest.mark.slow
def test_the_physics_planner_does_several_times_the_old_planners_rollouts():
    """The coarse planning copies' point, timed in one run: the default planner does ≥ 3× the
    rollouts per second of the old one (copies at the plant's 5 ms; 4.6× measured). Its ≤ 300 ms
    per control step is the bench's target (README, "Speed"), not a wall-clock assertion here."""
    from experiments.bench_planner import planner_rows

    rows = {r["variant"]: r for r in planner_rows(steps=20)}
    assert rows["default"]["rollouts_per_s"] >= 3.0 * rows["fine"]["rollouts_per_s"]


@pytest.mark.slow
def test_bench_meets_the_latency_targets():
    """Issue targets: paper preset (K=3000, H=20) ≤ 20 ms per control step on a 2-core CPU, and
    no slower than pytorch-mppi at equal K, H and dynamics."""
    row = run_bench(["paper"], steps=60, learned_steps=0)["rows"][0]
    assert row["ours"]["median_ms"] <= 20.0
    assert row["ratio_ours_over_pytorch_mppi"] <= 1.0


@pytest.mark.slow
def test_the_learned_model_bench_meets_the_speed_targets():
    """Issue targets on this 2-core CPU: quick-preset icode-mppi (hold = step, the default) ≤ 50 ms
    per step; the paper-size ICODE rollout at ≥ 50% of the matmul rate measured in the same run."""
    from experiments.bench_learned import learned_rows

    rows = {(r["preset"], r["variant"]): r for r in learned_rows(["quick", "paper"], steps=10)}
    assert rows[("quick", "icode, hold = step")]["median_ms"] <= 50.0
    assert rows[("paper", "icode (two networks, per RK4 stage)")]["bound_fraction"] >= 0.5
