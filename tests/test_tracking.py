"""Regression thresholds on full episodes (quick preset, 30 s) — the issue's 'done when' numbers.

Without disturbance MPPI tracks every built-in path to < 0.1 m; with the default δ(t) nominal
MPPI lands in the paper's Table II range (0.3–0.7 m per axis) and the oracle is ≥ 3× better.
"""

import dataclasses

import pytest

from experiments.config import ControllerConfig, PathConfig, load_config
from experiments.runner import run_config
from mjx_vehicle.paths import PATHS

BASE = load_config("quick")


def run(path: str, controller: str, **changes):
    cfg = dataclasses.replace(BASE, path=PathConfig(name=path), controller=ControllerConfig(name=controller), **changes)
    log, metrics = run_config(cfg)
    assert not log.failed, log.failure_reason
    return metrics


@pytest.mark.parametrize("path", PATHS.names())
def test_undisturbed_mppi_tracks_to_a_decimetre(path):
    m = run(path, "mppi", disturbance=dataclasses.replace(BASE.disturbance, enabled=False))
    assert m["rmse_position"] < 0.1


@pytest.mark.parametrize("path", PATHS.names())
def test_default_disturbance_puts_nominal_mppi_in_the_papers_range_and_the_oracle_far_below(path):
    nominal, oracle = run(path, "mppi"), run(path, "oracle-mppi")
    for axis in ("rmse_x", "rmse_y"):
        assert 0.3 <= nominal[axis] <= 0.7, (axis, nominal[axis])
        assert oracle[axis] * 3.0 <= nominal[axis], (axis, oracle[axis], nominal[axis])


@pytest.mark.parametrize("path", PATHS.names())
def test_mppi_tracks_every_path_on_the_mujoco_car_and_the_oracle_runs(path):
    car = BASE.plant.switch("mujoco-car")
    calm = dataclasses.replace(BASE.disturbance, enabled=False)
    m = run(path, "mppi", plant=car, disturbance=calm)
    assert m["rmse_x"] < 0.3 and m["rmse_y"] < 0.3
    run(path, "oracle-mppi", plant=car)  # completes without leaving the path
