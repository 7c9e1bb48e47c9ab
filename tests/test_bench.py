"""The bench command: both controllers and the learned models timed, and (slow) the speed targets."""

import json

import pytest

from experiments.bench.run import run_bench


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
    targets = {t["target"] for t in written["targets"]}
    assert {"quick MPPI / pytorch-mppi", "quick icode-mppi step (ms)", "mujoco-mppi step (ms)"} <= targets


@pytest.mark.slow
def test_the_physics_planner_does_several_times_the_old_planners_rollouts():
    """The coarse planning copies' point, timed in one run: the default planner does ≥ 2× the
    rollouts per second of the old one (copies at the plant's 5 ms: 5× fewer physics steps; 4.6×
    measured on a quiet machine, 2.8× on CI's shared one, where the variants, timed one after the
    other, see different loads). Its ≤ 300 ms per control step is the bench's target
    (docs/speed.md, "Speed"), not a wall-clock assertion here."""
    from experiments.bench.planner import planner_rows

    rows = {r["variant"]: r for r in planner_rows(steps=20)}
    assert rows["default"]["rollouts_per_s"] >= 2.0 * rows["fine"]["rollouts_per_s"], rows


@pytest.mark.slow
def test_our_mppi_step_is_not_slower_than_pytorch_mppis_timed_in_the_same_run():
    """Issue target: paper preset (K=3000, H=20) ≤ 20 ms per control step on a 2-core CPU, and no
    slower than pytorch-mppi at equal K, H and dynamics. Both are `bench --check`'s targets; here,
    the two timed alternately in one run, with a wide margin for a noisy machine (0.84 measured)."""
    row = run_bench(["paper"], steps=60, learned_steps=0, plant_seconds=0, planner_steps=0)["rows"][0]
    assert row["ratio_ours_over_pytorch_mppi"] <= 1.5, row


@pytest.mark.slow
def test_the_learned_rollout_uses_the_matmul_rate_and_holding_the_residual_pays():
    """Issue targets (`bench --check`): quick icode-mppi ≤ 50 ms per step, the paper-size ICODE
    rollout at ≥ 50% of the matmul rate measured in the same run (65% on a quiet machine, 43% on
    CI's shared one). Here, with wide margins against the same run's own measurements: ≥ 20% of
    the matmul rate (a Python loop over samples would reach ≪ 1%), and holding the residual over
    the step is ≥ 2× faster than evaluating it at every RK4 stage (3× measured: a quarter of the
    FLOPs)."""
    from experiments.bench.learned import learned_rows

    rows = {(r["preset"], r["variant"]): r for r in learned_rows(["quick", "paper"], steps=10)}
    paper = rows[("paper", "icode (two networks, per RK4 stage)")]
    assert paper["bound_fraction"] >= 0.2, paper
    for preset in ("quick", "paper"):
        held, full = rows[(preset, "icode, hold = step")], rows[(preset, "icode (two networks, per RK4 stage)")]
        assert 2.0 * held["median_ms"] <= full["median_ms"], (held, full)


def test_bench_check_reads_every_target_from_its_row():
    """The targets table reads the rows it names; a missed bound is reported as missed."""
    from experiments.bench.run import TARGETS, check_targets

    result = {
        "rows": [{"preset": "paper", "ours": {"median_ms": 25.0}, "ratio_ours_over_pytorch_mppi": 0.8}],
        "learned": [{"preset": "paper", "variant": "icode (two networks, per RK4 stage)", "bound_fraction": 0.6}],
        "plant": [{"scenario": "clock", "median_x_real_time": 19.0}],
        "learned_vs_nominal": [
            {"preset": "quick", "model": "icode", "hold": "plan", "default": True, "ratio_to_nominal": 1.8},
            {"preset": "quick", "model": "icode", "hold": "step", "default": False, "ratio_to_nominal": 4.0},
        ],
    }
    checked = {t["target"]: t for t in check_targets(result)}
    assert set(checked) == {
        "paper MPPI step (ms)", "paper MPPI / pytorch-mppi", "paper icode rollout, of the matmul bound",
        "car, clock (× real time)", "quick icode-mppi / nominal MPPI (default hold)",
    }  # fmt: skip
    assert checked["quick icode-mppi / nominal MPPI (default hold)"]["value"] == 1.8
    assert not checked["paper MPPI step (ms)"]["met"] and checked["paper MPPI / pytorch-mppi"]["met"]
    assert checked["paper icode rollout, of the matmul bound"]["met"] and not checked["car, clock (× real time)"]["met"]
    assert len(TARGETS) == 10
