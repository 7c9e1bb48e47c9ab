"""The report's numbers and pictures, checked against their sources: every cell of the full table
recomputed from the episode logs (not from the metrics files the report reads), "where ICODE-MPPI
loses" on constructed cases with known answers, and a figure's plotted lines equal to the logs."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from experiments.configuration.config import load_config
from experiments.runner import build_path, run_config
from experiments.study.report.findings import SMOOTHNESS_LIMIT, where_icode_loses
from mjx_vehicle.episode import EpisodeLog
from mjx_vehicle.plotting import error_figure, trajectory_figure

REPO = Path(__file__).resolve().parents[1]


def test_every_cell_of_the_full_table_is_the_mean_and_std_of_its_episode_logs(cli, tmp_path):
    """A small study; then from each episode's .npz alone: RMSE of x, y and the wrapped yaw error
    against the logged reference, mean ± population std over the seeds, to three decimals."""
    out = tmp_path / "study"
    code, _, err = cli(
        "study", "--duration", "1.5", "--set", "mppi.num_samples=32", "--set", "mppi.horizon=8",
        "--set", "study.plants=['kinematic']", "--set", "study.paths=['ellipse','sine']",
        "--set", "study.controllers=['mppi','dob-mppi','oracle-mppi']", "--set", "study.residuals=[]",
        "--set", "study.seeds=[0,1,2]", "--set", "study.paper_seeds=[0,1]", "--set", "study.csv_paths=[]",
        "--set", "study.variants=[]", "--set", "study.videos=false", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    with open(out / "tables" / "full.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 3 * 2  # paths × controllers × (unseen phases, paper's phase)
    for row in rows:
        paper = row["Evaluation"] == "paper's phase"
        seeds = (0, 1) if paper else (0, 1, 2)
        names = [f"kinematic_{row['Trajectory']}_{row['Method']}_{'paper_' if paper else ''}s{s}" for s in seeds]
        per_seed = []
        for name in names:
            log = np.load(out / "episodes" / f"{name}.npz")
            err_xy = log["state"][:, :2] - log["reference"][:, :2]
            yaw = np.angle(np.exp(1j * (log["state"][:, 2] - log["reference"][:, 2])))
            per_seed.append([math.sqrt(np.mean(err_xy[:, 0] ** 2)), math.sqrt(np.mean(err_xy[:, 1] ** 2))])
            per_seed[-1].append(math.sqrt(np.mean(yaw**2)))
        per_seed = np.array(per_seed)
        for column, i in (("X error (m)", 0), ("Y error (m)", 1), ("Yaw error (rad)", 2)):
            mean, std = per_seed[:, i].mean(), per_seed[:, i].std()
            assert row[column] == f"{mean:.3f} ± {std:.3f}", (row["Method"], row["Trajectory"], column)
        assert row["Failed"] == f"0/{len(seeds)}" and row["Errors"] == "0"


def _stat(mean):
    return {"mean": mean, "std": 0.0}


def _row(controller, x, y, *, failed=0, fallback=None, steer=1.0, evaluation="phases", trained_on="", path="sine"):
    return {
        "plant": "kinematic", "path": path, "controller": controller, "evaluation": evaluation,
        "trained_on": trained_on if trained_on or controller in ("mppi", "dob-mppi") else path,
        "model": "" if controller in ("mppi", "dob-mppi") else "transfer",
        "seeds": 4, "failed": failed, "errors": 0, "episodes": [],
        "rmse_x": _stat(x), "rmse_y": _stat(y), "rmse_yaw": _stat(0.1), "rmse_position": _stat(math.hypot(x, y)),
        "cross_track_rmse": _stat(0.1), "cross_track_max": _stat(0.2), "steer_rate_std": _stat(steer),
        "accel_rate_std": _stat(1.0), "fallback_fraction": _stat(fallback),
    }  # fmt: skip


def test_where_icode_loses_on_constructed_cases():
    cfg = load_config("quick")
    baselines = [_row("mppi", 1.0, 1.0), _row("dob-mppi", 0.5, 0.5)]
    # better than both in X and Y: no loss row, counted as a win against both
    lines, losses = where_icode_loses(cfg, [*baselines, _row("icode-mppi", 0.4, 0.45)])
    assert losses == []
    assert lines == ["(b) unseen δ(t), icode-mppi: better than nominal MPPI (X and Y) in 1 of 1, "
                     "better than the observer in 1 of 1."]  # fmt: skip
    # better than nominal, worse than the observer in Y only: one reason, against the observer
    lines, losses = where_icode_loses(cfg, [*baselines, _row("icode-mppi", 0.4, 0.6)])
    assert len(losses) == 1 and losses[0][4] == "X / Y 0.80 / 1.20 × dob-mppi (the observer learns nothing)"
    assert "in 1 of 1, better than the observer in 0 of 1" in lines[0]
    # every other reason at once, each with its number
    rough = _row("icode-mppi", 1.2, 0.9, failed=2, fallback=0.75, steer=1.5)
    _, losses = where_icode_loses(cfg, [*baselines, rough])
    reasons = losses[0][4].split("; ")
    assert reasons == [
        "X / Y 1.20 / 0.90 × nominal MPPI",
        "X / Y 2.40 / 1.80 × dob-mppi (the observer learns nothing)",
        "2 of 4 episodes failed",
        "the guard used the nominal model on 75% of steps",
        "steering-rate std 1.50 × nominal MPPI's",
    ]
    # at the limits nothing is reported: a fallback of one half, a steering rate of exactly the limit
    edge = _row("icode-mppi", 0.4, 0.4, fallback=0.5, steer=SMOOTHNESS_LIMIT)
    assert where_icode_loses(cfg, [*baselines, edge])[1] == []
    # another residual kind's controller is not ICODE's to report
    lines, losses = where_icode_loses(cfg, [*baselines, _row("node-mppi", 2.0, 2.0)])
    assert lines == ["No ICODE controller ran in this study."] and losses == []


@pytest.fixture(scope="module")
def two_logs() -> tuple[dict[str, EpisodeLog], object]:
    logs, path = {}, None
    for controller in ("mppi", "dob-mppi"):
        cfg = load_config("quick", overrides=[f"controller.name={controller!r}", "path.name='sine'",
                                              "duration=2.0", "mppi.num_samples=32", "mppi.horizon=8"])  # fmt: skip
        logs[controller], _ = run_config(cfg)
        path = build_path(cfg)
    return logs, path


def test_the_trajectory_figure_plots_exactly_the_logged_positions(two_logs):
    import matplotlib.pyplot as plt

    logs, path = two_logs
    fig = trajectory_figure(logs, path, title="t")
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    for label, log in logs.items():
        np.testing.assert_array_equal(lines[label].get_xdata(), log.state[:, 0])
        np.testing.assert_array_equal(lines[label].get_ydata(), log.state[:, 1])
    reference = path.polyline(0.0, float(logs["mppi"].t[-1]))
    np.testing.assert_allclose(np.c_[lines["reference"].get_xdata(), lines["reference"].get_ydata()], reference)
    plt.close(fig)


def test_the_error_figure_plots_the_distance_to_the_time_indexed_reference(two_logs):
    import matplotlib.pyplot as plt

    logs, _ = two_logs
    fig = error_figure(logs)
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    for label, log in logs.items():
        distance = np.sqrt(((log.state[:, :2] - log.reference[:, :2]) ** 2).sum(1))
        np.testing.assert_array_equal(lines[label].get_xdata(), log.t)
        np.testing.assert_allclose(lines[label].get_ydata(), distance, rtol=1e-12)
    plt.close(fig)


def test_the_map_picks_the_winner_without_the_ceilings_and_the_best_learned_against_the_best_observer():
    """Fewest failures first, then the lowest mean position RMSE (the observer tuning's rule)."""
    from experiments.study.report.tables import map_rows, map_table

    cfg = load_config("quick", overrides=["study.paths=['sine']", "study.plants=['kinematic']"])
    rows = [
        _row("mppi", 1.0, 1.0), _row("dob-mppi", 0.5, 0.5),
        _row("dob-ab-mppi", 0.3, 0.4, failed=1),  # a lower RMSE, but it left the road once
        _row("oracle-mppi", 0.01, 0.01),  # the ceiling: never the winner
        _row("icode-mppi", 0.6, 0.8), _row("icode-dob-mppi", 0.2, 0.2),
        _row("icode-adapt-mppi", 0.1, 0.1, failed=2),
        _row("icode-mppi", 0.01, 0.01, trained_on="ellipse"),  # another path's model: not this cell's
        _row("icode-mppi", 0.01, 0.01, evaluation="paper"),  # the paper's phase: not the map's
    ]  # fmt: skip
    (m,) = map_rows(cfg, rows, {("kinematic", "sine"): {"state_share": 0.25, "clock_share": 0.7}})
    assert m["winner"]["controller"] == "icode-dob-mppi" and m["ceiling"]["controller"] == "oracle-mppi"
    assert m["learned"]["controller"] == "icode-dob-mppi" and m["observer"]["controller"] == "dob-mppi"
    assert m["ratio"] == pytest.approx(0.4)
    _, body = map_table(cfg, rows, {("kinematic", "sine"): {"state_share": 0.25, "clock_share": 0.7}})
    assert body == [[
        "kinematic", "sine", "icode-dob-mppi 0.283", "icode-dob-mppi 0.283",
        "dob-mppi 0.707", "0.40", "mppi 1.414", "oracle-mppi 0.014", "0.25 / 0.70",
    ]]  # fmt: skip
    failing = [r for r in rows if r["controller"] != "dob-mppi"]  # the only observer left fails once
    (m,) = map_rows(cfg, failing)
    assert m["observer"]["controller"] == "dob-ab-mppi" and "1/4 failed" in map_table(cfg, failing)[1][0][4]


def test_the_map_has_a_line_for_a_held_out_csv_path_driven_by_other_paths_models():
    from experiments.study.report.tables import map_rows, map_table

    settings = ["study.paths=['sine']", "study.plants=['kinematic']", "study.csv_paths=['paths/lane_change.csv']"]
    cfg = load_config("quick", overrides=settings)
    held = dict(path="lane_change")
    rows = [
        _row("mppi", 1.0, 1.0, **held), _row("dob-mppi", 0.5, 0.5, **held),
        _row("icode-mppi", 0.3, 0.3, trained_on="sine", **held),
        _row("icode-mppi", 0.1, 0.1, evaluation="paper", **held),
    ]  # fmt: skip
    (m,) = map_rows(cfg, rows)
    assert m["path"] == "lane_change (held out)" and m["learned"]["trained_on"] == "sine"
    assert m["ratio"] == pytest.approx(0.6)
    (line,) = map_table(cfg, rows)[1]
    assert line[3] == "icode-mppi (from sine) 0.424"
    assert map_rows(load_config("quick", overrides=[*settings, "study.transfer=false"]), rows) == []


def test_an_episode_that_falls_behind_by_more_than_the_band_is_lost_and_the_map_counts_it():
    from experiments.study.report.aggregate import lost
    from experiments.study.report.tables import map_rows, map_table

    assert lost({"failed": True, "rmse_position": 0.1}, 5.0) and lost({"failed": False, "rmse_position": 6.0}, 5.0)
    assert not lost({"failed": False, "rmse_position": 4.9}, 5.0)
    cfg = load_config("quick", overrides=["study.paths=['sine']", "study.plants=['kinematic']"])
    runaway = {**_row("dob-ab-mppi", 9.0, 9.0), "lost": 4}  # never left the path's band, 12.7 m behind
    rows = [_row("mppi", 1.0, 1.0), _row("dob-mppi", 2.0, 2.0, failed=3), runaway]
    for r in rows[:2]:
        r["lost"] = r["failed"]
    (m,) = map_rows(cfg, rows)
    assert m["observer"]["controller"] == "dob-mppi"  # 3 lost before 4 lost, whatever the RMSE
    assert "dob-ab-mppi 12.728, 4/4 lost" == map_table(cfg, [rows[0], runaway])[1][0][4]
