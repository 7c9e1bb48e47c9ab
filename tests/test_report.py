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
    assert len(rows) == 2 * 3 * 2  # paths × controllers × (unseen conditions, paper's realisation)
    for row in rows:
        paper = row["Evaluation"] == "paper's realisation"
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


BASELINES = ("mppi", "dob-mppi", "dob-ab-mppi", "oracle-mppi")


def _row(controller, x, y, *, failed=0, fallback=None, steer=1.0, evaluation="phases", trained_on="", path="sine"):
    learned = controller not in BASELINES
    return {
        "plant": "kinematic", "path": path, "controller": controller, "evaluation": evaluation,
        "trained_on": trained_on if trained_on or not learned else path,
        "model": "transfer" if learned else "", "training_seeds": [0, 1, 2] if learned else [],
        "seeds": 4, "runs": 12 if learned else 4, "failed": failed, "lost": failed, "errors": 0, "episodes": [],
        "rmse_x": _stat(x), "rmse_y": _stat(y), "rmse_yaw": _stat(0.1), "rmse_position": _stat(math.hypot(x, y)),
        "cross_track_rmse": _stat(0.1), "cross_track_max": _stat(0.2), "steer_rate_std": _stat(steer),
        "accel_rate_std": _stat(1.0), "fallback_fraction": _stat(fallback),
    }  # fmt: skip


def _compared(
    controller, baseline, ratio, ci, *, path="sine", evaluation="unseen", trained_on=None, lost=0, baseline_lost=0
):
    return {
        "plant": "kinematic", "scenario": "paper", "path": path, "evaluation": evaluation, "controller": controller,
        "baseline": baseline, "trained_on": trained_on or path, "model": "transfer", "n": 12 - lost, "pairs": 12,
        "conditions": 4, "lost": lost, "baseline_lost": baseline_lost, "ratio": ratio, "ci": ci,
        "training_seeds": [0, 1, 2],
    }  # fmt: skip


def test_where_icode_loses_on_constructed_cases():
    """Better or worse only where the paired interval excludes 1; every other reason with its number."""
    cfg = load_config("quick")
    baselines = [_row("mppi", 1.0, 1.0), _row("dob-mppi", 0.5, 0.5)]
    icode = _row("icode-mppi", 0.4, 0.45)
    # better than both (both intervals below 1): no loss row, counted as better against both
    both = [_compared("icode-mppi", "mppi", 0.42, [0.38, 0.47]), _compared("icode-mppi", "dob-mppi", 0.8, [0.7, 0.9])]
    lines, losses = where_icode_loses(cfg, [*baselines, icode], both)
    assert losses == []
    assert lines == ["kinematic, (b) unseen conditions, icode-mppi: better than nominal MPPI in 1 of 1, worse in 0; "
                     "better than dob-mppi in 1 of 1, worse in 0 (the paired position ratio's 95% interval below or "
                     "above 1; the rest undecided)."]  # fmt: skip
    # a lower mean than the observer's, but its interval contains 1: not better, and said so
    open_ = [both[0], _compared("icode-mppi", "dob-mppi", 0.97, [0.85, 1.1])]
    lines, losses = where_icode_loses(cfg, [*baselines, icode], open_)
    assert losses[0][4] == (
        "not distinguishable from dob-mppi (the observer learns nothing): position 0.97× [0.85, 1.10], "
        "the interval contains 1"
    )
    assert "better than dob-mppi in 0 of 1, worse in 0" in lines[0]
    # every other reason at once, each with its number
    rough = _row("icode-mppi", 1.2, 0.9, failed=2, fallback=0.75, steer=1.5)
    worse = [_compared("icode-mppi", "mppi", 1.2, [1.1, 1.3], lost=2),
             _compared("icode-mppi", "dob-mppi", 2.4, [2.0, 2.9], lost=2)]  # fmt: skip
    lines, losses = where_icode_loses(cfg, [*baselines, rough], worse)
    assert losses[0][4].split("; ") == [
        "worse than nominal MPPI: position 1.20× [1.10, 1.30]",
        "worse than dob-mppi (the observer learns nothing): position 2.40× [2.00, 2.90]",
        "2 of 12 runs lost",
        "the guard used the nominal model on 75% of steps",
        "steering-rate std 1.50 × nominal MPPI's",
    ]
    assert "better than nominal MPPI in 0 of 1, worse in 1" in lines[0]
    # lost in more than half its runs: no verdict, whatever the ratio of the runs that survived
    most = [_compared("icode-mppi", "mppi", 0.3, [0.2, 0.4], lost=7), both[1]]
    lines, losses = where_icode_loses(cfg, [*baselines, _row("icode-mppi", 0.4, 0.45, failed=7)], most)
    assert losses[0][4].split("; ") == ["no verdict against nominal MPPI: lost in 7 of 12 runs", "7 of 12 runs lost"]
    assert "better than nominal MPPI in 0 of 1, worse in 0" in lines[0]
    # the observer lost most conditions: no ratio, and no reason against it
    gone = [both[0], _compared("icode-mppi", "dob-mppi", None, None, baseline_lost=3)]
    assert where_icode_loses(cfg, [*baselines, icode], gone)[1] == []
    # no observer beside it: said so, not "better than the observer in 0 of 1"
    lines, _ = where_icode_loses(cfg, [baselines[0], icode], both[:1])
    assert "no observer ran beside it" in lines[0] and "dob-mppi" not in lines[0]
    # every observer that ran is a baseline of its own, counted over the cells it ran in
    two = [*both, _compared("icode-mppi", "dob-ab-mppi", 1.3, [1.1, 1.5])]
    lines, losses = where_icode_loses(cfg, [*baselines, _row("dob-ab-mppi", 0.3, 0.3), icode], two)
    assert "better than dob-mppi in 1 of 1, worse in 0; better than dob-ab-mppi in 0 of 1, worse in 1" in lines[0]
    assert losses[0][4] == "worse than dob-ab-mppi (the observer learns nothing): position 1.30× [1.10, 1.50]"
    # at the limits nothing is reported: a fallback of one half, a steering rate of exactly the limit
    edge = _row("icode-mppi", 0.4, 0.4, fallback=0.5, steer=SMOOTHNESS_LIMIT)
    assert where_icode_loses(cfg, [*baselines, edge], both)[1] == []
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


def test_the_map_reports_every_learned_method_and_every_observer_with_its_paired_ratios():
    """No best-of per cell: each learned controller and each observer has its line, its lost runs,
    and its paired ratios against nominal MPPI and each observer (or "baseline lost k/n")."""
    from experiments.study.report.map import map_rows, map_table

    cfg = load_config("quick", overrides=["study.paths=['sine']", "study.plants=['kinematic']"])
    rows = [
        _row("mppi", 1.0, 1.0), _row("dob-mppi", 0.5, 0.5),
        _row("dob-ab-mppi", 0.3, 0.4, failed=3),  # lost 3 of 4
        _row("oracle-mppi", 0.01, 0.01),  # the ceiling: beside, never compared
        _row("icode-mppi", 0.6, 0.8), _row("icode-dob-mppi", 0.2, 0.2),
        _row("icode-mppi", 0.01, 0.01, trained_on="ellipse"),  # another path's model: not this cell's
        _row("icode-mppi", 0.01, 0.01, evaluation="paper"),  # the paper's phase: not the map's
    ]  # fmt: skip
    compared = [
        _compared("icode-mppi", "mppi", 0.71, [0.6, 0.8]), _compared("icode-mppi", "dob-mppi", 1.41, [1.2, 1.6]),
        _compared("icode-mppi", "dob-ab-mppi", None, None, baseline_lost=3),
        _compared("icode-dob-mppi", "mppi", 0.2, [0.18, 0.22], lost=1),
        _compared("icode-dob-mppi", "dob-mppi", 0.4, [0.35, 0.45]),
    ]  # fmt: skip
    observers = [{**_compared("dob-mppi", "mppi", 0.5, [0.45, 0.55]), "trained_on": "", "model": ""}]
    shares = {("kinematic", "sine"): {"state_share": 0.25, "clock_share": 0.7}}
    lines = map_rows(cfg, rows, compared, observers, shares)
    assert [m["method"]["controller"] for m in lines] == ["icode-mppi", "icode-dob-mppi", "dob-mppi", "dob-ab-mppi"]
    _, body = map_table(cfg, rows, compared, observers, shares)
    assert body[0] == [
        "kinematic", "sine", "icode-mppi", "1.000 ± 0.000", "3 training seeds × 4 seeds", "0/12",
        "0.71 [0.60, 0.80]", "dob-mppi 1.41 [1.20, 1.60]; dob-ab-mppi baseline lost 3/4",
        "1.414 ± 0.000", "oracle-mppi 0.014 ± 0.000", "0.25 / 0.70",
    ]  # fmt: skip
    assert body[1][6] == "0.20 [0.18, 0.22], lost 1/12"
    assert body[2][2:7] == ["dob-mppi", "0.707 ± 0.000", "4 seeds", "0/4", "0.50 [0.45, 0.55]"]
    assert body[3][5] == "3/4" and body[3][6] == "—"  # no comparison of it given: none shown


def test_the_map_has_a_line_for_a_held_out_csv_path_driven_by_other_paths_models():
    from experiments.study.report.map import map_rows, map_table

    settings = ["study.paths=['sine']", "study.plants=['kinematic']", "study.csv_paths=['paths/lane_change.csv']"]
    cfg = load_config("quick", overrides=settings)
    held = dict(path="lane_change")
    rows = [
        _row("mppi", 1.0, 1.0, **held), _row("dob-mppi", 0.5, 0.5, **held),
        _row("icode-mppi", 0.3, 0.3, trained_on="sine", **held),
        _row("icode-mppi", 0.1, 0.1, evaluation="paper", **held),
    ]  # fmt: skip
    compared = [_compared("icode-mppi", "dob-mppi", 0.6, [0.5, 0.7], evaluation="other-path", trained_on="sine",
                          **held)]  # fmt: skip
    (m, observer) = map_rows(cfg, rows, compared, [])
    assert m["path"] == "lane_change (held out)" and m["method"]["trained_on"] == "sine"
    assert m["vs_observers"]["dob-mppi"]["ratio"] == pytest.approx(0.6)
    assert observer["method"]["controller"] == "dob-mppi"
    line = map_table(cfg, rows, compared, [])[1][0]
    assert line[2] == "icode-mppi (from sine)" and line[7] == "dob-mppi 0.60 [0.50, 0.70]"
    assert map_rows(load_config("quick", overrides=[*settings, "study.transfer=false"]), rows, compared, []) == []


def test_a_lost_run_is_counted_apart_and_never_averaged_into_the_mean(tmp_path):
    """The aggregate's mean is over the runs not lost; the lost ones are counted."""
    from experiments.study.report.aggregate import aggregate
    from experiments.study.vocabulary import Episode, Plan

    cfg = load_config("quick")
    episodes = {e.name: e for e in (Episode("kinematic", "sine", "mppi", s, config=cfg) for s in range(3))}
    metrics = {
        "kinematic_sine_mppi_s0": {"failed": False, "rmse_position": 0.2},
        "kinematic_sine_mppi_s1": {"failed": False, "rmse_position": 0.4},
        "kinematic_sine_mppi_s2": {"failed": False, "rmse_position": 12.7},  # 12.7 m behind: lost
    }

    class Store:
        def metrics(self, name):
            return {"failure_reason": "", "rmse_x": 0.0, "rmse_y": 0.0, **metrics[name]}

    (row,) = aggregate(Plan({}, episodes, {}, {}), Store())
    assert (row["lost"], row["failed"], row["runs"]) == (1, 0, 3)
    assert row["rmse_position"] == {"mean": pytest.approx(0.3), "std": pytest.approx(0.1), "n": 2}


def test_the_physics_planner_is_called_a_ceiling_only_where_it_is_the_best_of_its_cell():
    from experiments.study.report.map import _best_mean, _ceiling

    def row(controller, mean):
        return {"controller": controller, "rmse_position": {"mean": mean, "std": 0.0}, "lost": 0, "runs": 3}

    cells = [row("mppi", 0.30), row("icode-mppi", 0.20), row("mujoco-mppi", 0.25), row("oracle-mppi", 0.10)]
    best = _best_mean(cells)
    assert best == 0.10
    assert _ceiling(cells[2], best).endswith("(the physics planner, not the best here: no ceiling)")
    assert "ceiling" not in _ceiling(cells[3], best)  # the oracle, as it is
    assert _ceiling(cells[2], _best_mean(cells[:3])).endswith("not the best here: no ceiling)")  # ICODE beat it
    assert _ceiling(row("mujoco-mppi", 0.15), _best_mean([*cells[:3], row("mujoco-mppi", 0.15)])).endswith(
        "(the best here: a ceiling)"
    )
