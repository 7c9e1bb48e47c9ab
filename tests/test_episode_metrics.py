"""The episode runner (divergence, logs) and metrics against hand-computable answers."""

import math

import numpy as np
import pytest

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import Controller, EpisodeConfig, EpisodeLog, StepInfo, run_episode
from mjx_vehicle.metrics import density_at_zero, episode_metrics
from mjx_vehicle.paths import PATHS
from mjx_vehicle.plants.kinematic import KinematicPlant

P = VehicleParams()


class ConstantController(Controller):
    """A fixed control: enough to exercise the loop without a planner."""

    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)
        self.last_info = StepInfo()

    def reset(self):
        self.last_info = StepInfo()

    def act(self, state, t, reference):
        self.last_info = StepInfo(time_ms=0.1)
        return self.u


def test_log_round_trips_through_npz(tmp_path):
    path = PATHS.get("ellipse")()
    log = run_episode(KinematicPlant(P, Disturbance()), ConstantController([0.0, 0.0]), path, 1.0, 0, meta={"a": 1})
    log.save(tmp_path / "e.npz")
    back = EpisodeLog.load(tmp_path / "e.npz")
    for key in ("t", "state", "reference", "control", "predicted", "control_ms", "ess"):
        np.testing.assert_array_equal(getattr(back, key), getattr(log, key))
    assert back.meta == log.meta and back.failed == log.failed
    assert log.state.shape == (21, 5) and log.control.shape == (20, 2)
    assert np.isnan(log.predicted).all()  # this controller predicts nothing


def test_leaving_the_path_ends_the_episode_as_failed():
    path = PATHS.get("sine")()
    # steering creeping left: the car curls into ever tighter circles away from the sine
    log = run_episode(
        KinematicPlant(P, Disturbance(enabled=False)),
        ConstantController([0.0, 0.1]),
        path,
        30.0,
        0,
        EpisodeConfig(max_deviation=2.0),
    )
    assert log.failed and "left the path" in log.failure_reason
    assert log.t[-1] < 30.0
    m = episode_metrics(log, path)
    assert m["failed"] and m["cross_track_max"] > 2.0


def test_non_finite_state_ends_the_episode():
    path = PATHS.get("sine")()
    log = run_episode(KinematicPlant(P, Disturbance()), ConstantController([math.nan, 0.0]), path, 5.0, 0)
    assert log.failed and "non-finite" in log.failure_reason and len(log.control) == 1


def synthetic_log(path, offset_xy, yaw_offset=0.0, n=201):
    t = np.arange(n) * P.dt
    ref = path.sample(t)
    state = np.column_stack(
        (ref[:, 0] + offset_xy[0], ref[:, 1] + offset_xy[1], ref[:, 2] + yaw_offset, ref[:, 3], np.zeros(n))
    )
    control = np.zeros((n - 1, 2))
    control[::2, 0] = 1.0  # a alternates 1, 0: |Δa/Δt| = 20 m/s³ every step
    return EpisodeLog(
        t=t,
        state=state,
        reference=ref,
        control=control,
        predicted=np.full((n - 1, 5), np.nan),
        control_ms=np.linspace(1.0, 2.0, n - 1),
        ess=np.full(n - 1, 10.0),
        meta={"dt": P.dt, "duration": t[-1]},
    )


def test_metrics_on_a_known_offset():
    path = PATHS.get("sine")()
    m = episode_metrics(synthetic_log(path, (0.3, -0.4), yaw_offset=2 * math.pi + 0.1), path)
    assert m["rmse_x"] == pytest.approx(0.3) and m["rmse_y"] == pytest.approx(0.4)
    assert m["rmse_position"] == pytest.approx(0.5)
    assert m["rmse_yaw"] == pytest.approx(0.1)  # wrapped
    assert 0.0 < m["cross_track_rmse"] <= 0.5 + 1e-9
    assert m["accel_rate_std"] == pytest.approx(20.0, rel=1e-2)
    assert m["steer_rate_std"] == 0.0 and math.isnan(m["steer_rate_density0"])
    assert m["control_ms_median"] == pytest.approx(1.5)
    assert m["control_ms_p95"] == pytest.approx(1.95)
    assert m["failed"] is False and m["steps"] == 200


def test_cross_track_of_a_pure_time_lag_is_zero():
    # driving exactly on the path but 1 s early: large time-indexed error, zero cross-track error
    path = PATHS.get("ellipse")()
    log = synthetic_log(path, (0.0, 0.0))
    log.state[:, :3] = path.sample(log.t + 1.0)[:, :3]
    m = episode_metrics(log, path)
    assert m["rmse_position"] > 1.5 and m["cross_track_max"] < 1e-3


def test_density_at_zero_of_a_normal_sample():
    samples = np.random.default_rng(0).normal(0.0, 2.0, size=20000)
    assert density_at_zero(samples) == pytest.approx(1 / math.sqrt(2 * math.pi * 4.0), rel=0.05)
