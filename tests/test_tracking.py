"""Regression thresholds on full episodes (quick preset, 30 s) — the issues' 'done when' numbers.

Kinematic plant: without disturbance MPPI tracks every built-in path to < 0.1 m; with the default
δ(t) nominal MPPI lands in the paper's Table II range (0.3–0.7 m per axis) and the oracle is ≥ 3×
better. MuJoCo car, default scenario: the same range, and the planner on its own physics ≥ 3× better
(the figure-8 aside).
"""

import dataclasses

import pytest

from experiments.configuration.config import ControllerConfig, PathConfig, load_config
from experiments.runner import run_config
from mjx_vehicle.paths import PATHS

BASE = load_config("quick")


def first_in_default_suite(names: list[str]) -> list:
    """The first path in the default suite, the others ``slow`` (the suite's time on CI)."""
    return [names[0], *(pytest.param(n, marks=pytest.mark.slow) for n in names[1:])]


def run(path: str, controller: str, **changes):
    cfg = dataclasses.replace(BASE, path=PathConfig(name=path), controller=ControllerConfig(name=controller), **changes)
    log, metrics = run_config(cfg)
    assert not log.failed, log.failure_reason
    return metrics


@pytest.mark.parametrize("path", PATHS.names())
def test_undisturbed_mppi_tracks_to_a_decimetre(path):
    m = run(path, "mppi", disturbance=dataclasses.replace(BASE.disturbance, enabled=False))
    assert m["rmse_position"] < 0.1


@pytest.mark.parametrize("path", first_in_default_suite(PATHS.names()))
def test_default_disturbance_puts_nominal_mppi_in_the_papers_range_and_the_oracle_far_below(path):
    nominal, oracle = run(path, "mppi"), run(path, "oracle-mppi")
    for axis in ("rmse_x", "rmse_y"):
        assert 0.3 <= nominal[axis] <= 0.7, (axis, nominal[axis])
        assert oracle[axis] * 3.0 <= nominal[axis], (axis, oracle[axis], nominal[axis])


CAR = load_config("quick", plant="mujoco-car")  # the MuJoCo car's default scenario


def run_car(path: str, controller: str, seed: int = 0, **changes):
    cfg = dataclasses.replace(
        CAR,
        seed=seed,
        path=dataclasses.replace(CAR.path, name=path),
        controller=CAR.controller.switch(controller),
        **changes,
    )
    log, metrics = run_config(cfg)
    assert not log.failed, log.failure_reason
    return metrics


@pytest.mark.parametrize("path", first_in_default_suite(PATHS.names()))
def test_the_mujoco_cars_default_scenario_puts_nominal_mppi_in_the_papers_range(path):
    """The scenario's reason to exist: without δ the car is tracked to centimetres (its own mismatch
    is small but present), with the road moving nominal MPPI lands in 0.3–0.7 m per axis."""
    calm = run_car(path, "mppi", disturbance=dataclasses.replace(CAR.disturbance, enabled=False))
    assert 0.01 < calm["rmse_position"] < 0.2
    nominal = run_car(path, "mppi")
    for axis in ("rmse_x", "rmse_y"):
        assert 0.3 <= nominal[axis] <= 0.7, (axis, nominal[axis])


@pytest.mark.slow
@pytest.mark.parametrize("path", PATHS.names())
def test_on_the_mujoco_car_five_seeds_stay_in_range_and_physics_rollouts_are_three_times_better(path):
    """Issue 'done when': over 5 seeds none fails and nominal MPPI stays in 0.3–0.7 m per axis;
    mujoco-mppi (the planner on the plant's own physics at its defaults, one seed: it is slow) is
    ≥ 3× lower on the ellipse and the sine (4.2–5.4× measured). On the figure-8 it is not
    (``git show 318c700:docs/scenario.md``, "A fair physics ceiling":
    1.44× in X, 2.37× in Y over seeds 0–2, on an earlier car), so there
    it is held to what was measured with a margin: ≥ 1.25× in X and ≥ 2× in Y."""
    runs = [run_car(path, "mppi", seed=s) for s in range(5)]
    ceiling = run_car(path, "mujoco-mppi")
    factors = {"rmse_x": 1.25, "rmse_y": 2.0} if path == "figure8" else {"rmse_x": 3.0, "rmse_y": 3.0}
    for axis, factor in factors.items():
        mean = sum(r[axis] for r in runs) / len(runs)
        assert all(0.3 <= r[axis] <= 0.7 for r in runs), (axis, [r[axis] for r in runs])
        assert factor * ceiling[axis] <= mean, (axis, ceiling[axis], mean)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["car", "both"])
@pytest.mark.parametrize("path", PATHS.names())
def test_the_car_and_both_scenarios_are_tracked_without_failure(scenario, path):
    """The named scenarios' rule, the parts the sweep found met (``git show 318c700:docs/scenario.md``, "The car's own
    mismatch"), on seeds the sweep did not use: nominal MPPI does not fail, and in `car` stays below
    the band's 0.7 m per axis. In `both` the figure-8 is above the band (0.80 m in X over the
    sweep's seeds): there it is only held below 1.2 m, a guard against a regression."""
    base = load_config("quick", plant="mujoco-car", flags={"scenario": scenario, "path": {"name": path}})
    ceiling = 1.2 if (scenario, path) == ("both", "figure8") else 0.7
    for seed in (5, 6):
        log, metrics = run_config(dataclasses.replace(base, seed=seed))
        assert not log.failed, (seed, log.failure_reason)
        assert max(metrics["rmse_x"], metrics["rmse_y"]) < ceiling, (seed, metrics["rmse_x"], metrics["rmse_y"])
