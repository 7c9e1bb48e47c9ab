"""The ground a ``car``-input residual sees (issue 32 item 1): the car's IMU grade and bank, the
known map's, the residual that learns a slope instead of a place, and how the predictive model
reads the ground in training (logged rows) and in control (held, or the map along the prediction)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from controllers.ground import HeldGround, LoggedGround, MapGround, control_ground, logged
from controllers.models import PredictiveModel, inference_model, learned_model
from controllers.residuals import RESIDUALS, make_residual
from controllers.residuals.inputs import resolve_inputs
from controllers.trainer import Trainer, TrainingConfig
from controllers.transitions import RANDOM, Transitions
from controllers.validation import horizon_errors, one_step_errors
from mjx_vehicle.bicycle import bicycle_rk4
from mjx_vehicle.errors import UsageError
from mjx_vehicle.facts import PlantFacts
from tests.test_mujoco_car import P, plant

G = 9.81


def settle(car, state, seconds=1.0):
    car.reset(0, state)
    for _ in range(round(seconds / P.dt)):
        car.step(np.zeros(2))
    return car.measure()


@pytest.mark.parametrize("heading", [0.0, math.pi / 2])
def test_the_cars_imu_reads_the_planes_grade_and_bank_and_the_map_agrees(heading):
    """A car parked on a plane of slope (0.06, −0.04), facing +x then +y: its body's pitch and roll
    are the plane's slope along and across it, and the map at its pose says the same."""
    slope = (0.06, -0.04)
    car = plant(terrain="plane", terrain_slope=slope)
    read = settle(car, np.array([0.0, 0.0, heading, 0.0, 0.0]))
    c, s = math.cos(heading), math.sin(heading)
    along, across = slope[0] * c + slope[1] * s, -slope[0] * s + slope[1] * c
    expected = np.array([along, across]) / np.sqrt(1 + np.array([along, across]) ** 2)
    assert np.allclose([read["grade"], read["bank"]], expected, atol=4e-3), (read, expected)
    state = car.physics.observe()[0]
    mapped = car.facts().ground_map(*state[:3, None])[0]
    assert np.allclose(mapped, expected, atol=1e-4)  # at the pose it settled at
    assert abs(read["yaw_rate"]) < 1e-2 and abs(read["lateral_velocity"]) < 1e-2  # parked
    logged_row = car.record()["ground"]
    assert logged_row.shape == (4,) and np.allclose(logged_row[2:], mapped)


def test_a_flat_car_measures_no_slope_and_its_map_is_level():
    car = plant()
    read = settle(car, np.array([0.0, 0.0, 0.3, 0.0, 0.0]), 0.5)
    assert abs(read["grade"]) < 2e-3 and abs(read["bank"]) < 2e-3
    assert np.array_equal(car.facts().ground_map(np.zeros(3), np.ones(3), np.zeros(3)), np.zeros((3, 2)))


def test_the_input_rule_gives_the_ground_to_a_car_on_drawn_terrain():
    opts = RESIDUALS.get("icode").Options()
    assert resolve_inputs(opts, True, pose_invariant=False, measures_ground=True).inputs == "car"
    assert resolve_inputs(opts, True, pose_invariant=True, measures_ground=True).inputs == "body"
    assert resolve_inputs(opts, True, pose_invariant=False, measures_ground=False).inputs == "pose"
    assert resolve_inputs(opts, False, pose_invariant=False, measures_ground=True).inputs == "pose"  # the paper's
    with pytest.raises(UsageError, match="residual.terrain"):
        dataclasses.replace(opts, terrain="guess")
    with pytest.raises(UsageError, match="inputs = 'car'"):
        make_residual("icode-time", RESIDUALS.get("icode-time").Options(inputs="car"))


def grade_world(episodes: int, steps: int, seed: int) -> Transitions:
    """The bicycle on ground whose grade changes along each episode (a different ramp each): the
    true residual is v̇ = −g·grade, logged as the measured and the map's grade alike."""
    rng = np.random.default_rng(seed)
    parts = []
    for e in range(episodes):
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3), rng.uniform(2, 6), 0.0])
        a, b = rng.uniform(-0.08, 0.08, 2)
        states, controls, grounds = [x], [], []
        for k in range(steps):
            grade = a + (b - a) * k / steps
            grounds.append([grade, 0.0, grade, 0.0])
            u = rng.uniform([-1.0, -0.5], [1.0, 0.5])
            drift = np.array([0.0, 0.0, 0.0, -G * grade, 0.0])
            nxt = bicycle_rk4(
                torch.as_tensor(x[None]), torch.as_tensor(u[None]), P.wheelbase, P.dt, torch.as_tensor(drift)
            )
            x = nxt[0].numpy()
            states.append(x)
            controls.append(u)
        grounds.append(grounds[-1])
        t = np.arange(steps + 1) * P.dt
        parts.append(Transitions.from_trajectory(np.array(states), np.array(controls), t, RANDOM, e, np.array(grounds)))
    return Transitions.concat(parts)


def test_a_car_input_residual_learns_the_grade_that_a_pose_input_one_cannot():
    """Ramps at random places and headings: the slack in speed is a function of the grade, not of
    where the car is; ICODE with car inputs cuts the bicycle's one-step speed error to a small
    fraction on unseen ramps, ICODE with pose inputs does not."""
    train, test = grade_world(24, 40, 0), grade_world(8, 40, 1)
    config = TrainingConfig(epochs=60, patience=60, batch_size=128, lr=3e-3, gate=False)
    nominal = PredictiveModel(P)
    errors = {}
    for inputs in ("car", "pose"):
        residual = make_residual("icode", RESIDUALS.get("icode").Options(hidden=(32, 32), inputs=inputs))
        Trainer(P, config, seed=0, progress=False).fit(residual, train)
        model = learned_model(P, residual, "step")
        errors[inputs] = np.sqrt((one_step_errors(model, test, P.dt)[:, 3] ** 2).mean())
    bicycle = np.sqrt((one_step_errors(nominal, test, P.dt)[:, 3] ** 2).mean())
    assert errors["car"] < 0.2 * bicycle, (errors, bicycle)
    assert errors["pose"] > 0.5 * bicycle, (errors, bicycle)


def test_the_logged_ground_is_held_from_the_window_start_or_read_along_it():
    values = torch.arange(40, dtype=torch.float32).view(10, 4)
    held, along = LoggedGround(values, "hold"), LoggedGround(values, "map")
    starts = torch.tensor([1, 5])
    held.at(starts, 3)
    along.at(starts, 3)
    x = torch.zeros(2, 5)
    assert held(x).tolist() == [[4.0, 5.0], [20.0, 21.0]]  # rows 1 and 5, measured columns
    assert along(x).tolist() == [[18.0, 19.0], [34.0, 35.0]]  # rows 4 and 8, the map's columns
    with pytest.raises(RuntimeError, match="at\\(\\)"):
        held(torch.zeros(3, 5))


def trained_car_residual(terrain: str = "hold"):
    torch.manual_seed(0)
    r = make_residual("icode", RESIDUALS.get("icode").Options(hidden=(16, 16), inputs="car", terrain=terrain)).double()
    for p in r.parameters():
        torch.nn.init.normal_(p, std=0.3)
    return r


def test_in_control_the_ground_is_the_sensors_now_or_the_map_at_each_predicted_pose():
    r = trained_car_residual()
    reading = {"grade": 0.03, "bank": -0.02}
    model = inference_model(P, r, "step")
    model.ground = control_ground(r, PlantFacts(sensors=lambda: dict(reading)))
    assert isinstance(model.ground, HeldGround)
    x = torch.tensor([[0.0, 0.0, 0.0, 4.0, 0.0], [9.0, 2.0, 1.0, 4.0, 0.0]], dtype=torch.float64)
    u = torch.zeros(2, 2, dtype=torch.float64)
    a = model.residual_term(x, u, 0.0)
    same = x.clone()
    same[1, :3] = same[0, :3]
    b = model.residual_term(same, u, 0.0)
    torch.testing.assert_close(a[:, 3:], b[:, 3:])  # held: the pose does not matter (body frame aside)
    reading["grade"] = -0.05
    assert not torch.allclose(model.residual_term(x, u, 0.0)[:, 3], a[:, 3])  # read at the call
    seen = []

    def ground_map(px, py, yaw):
        seen.append(np.column_stack([px, py, yaw]))
        return np.column_stack([0.01 * px, 0.0 * py])

    r_map = trained_car_residual("map")
    planner = inference_model(P, r_map, "plan")
    planner.ground = control_ground(r_map, PlantFacts(ground_map=ground_map))
    assert isinstance(planner.ground, MapGround)
    v = torch.zeros(5, 8, 2, dtype=torch.float64)
    planner.trajectory(x[:1], v, 0.0)
    poses = np.concatenate(seen)
    assert len(np.unique(poses[:, 0].round(6))) > 5  # the map was read at the predicted poses along the horizon
    with pytest.raises(UsageError, match="known map"):
        control_ground(r_map, PlantFacts())
    assert isinstance(control_ground(r, PlantFacts()), HeldGround)  # a plant that measures nothing: flat
    assert control_ground(make_residual("icode", RESIDUALS.get("icode").Options(hidden=(8,))), PlantFacts()) is None


def test_a_fresh_car_input_residual_is_the_bicycle_and_validation_reads_the_logged_rows():
    r = make_residual("icode", RESIDUALS.get("icode").Options(hidden=(16, 16), inputs="car"))
    data = grade_world(3, 30, 2)
    x, u = torch.as_tensor(data.x, dtype=torch.float32), torch.as_tensor(data.u, dtype=torch.float32)
    r.fit_normalisation(x, u, torch.randn(len(data), 5))
    r.fit_ground(torch.as_tensor(data.ground, dtype=torch.float32))
    torch.manual_seed(0)
    r.reset_parameters()
    model, nominal = learned_model(P, r, "step"), PredictiveModel(P)
    assert np.array_equal(one_step_errors(model, data, P.dt), one_step_errors(nominal, data, P.dt))
    starts = np.array([0, 31, 62])
    torch.testing.assert_close(horizon_errors(model, data, starts, 10), horizon_errors(nominal, data, starts, 10))
    with pytest.raises(RuntimeError, match="ground source"):
        model.step(x[:2], u[:2], 0.0)  # outside a dataset and without a controller's source
    with logged(model, data.ground):
        assert isinstance(model.ground, LoggedGround)
    assert model.ground is None


def test_a_dataset_saved_before_the_ground_was_logged_loads_flat(tmp_path):
    data = grade_world(1, 5, 3)
    fields = {k: getattr(data, k) for k in data.__dataclass_fields__ if k != "ground"}
    np.savez(tmp_path / "old.npz", **fields, meta=np.array("{}"))
    old, _ = Transitions.load(tmp_path / "old.npz")
    assert old.ground.shape == (5, 4) and not old.ground.any()
    data.save(tmp_path / "new.npz", {})
    assert np.array_equal(Transitions.load(tmp_path / "new.npz")[0].ground, data.ground)


def test_the_ground_agreement_script_reads_the_logged_columns_of_each_path(tmp_path, capsys):
    """scripts/ground_agreement.py: per path, the correlation and RMS difference of the measured
    and mapped grade (columns 0, 2) and bank (1, 3) over one controller's episodes; a study with
    none of them is a one-line error and exit 2."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("ground_agreement", Path("scripts/ground_agreement.py"))
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    (tmp_path / "episodes").mkdir()
    rng = np.random.default_rng(0)
    measured = rng.normal(size=(200, 2))
    ground = np.concatenate((measured, measured * [1.0, 0.5] + [0.1, 0.0]), 1)  # grade offset, bank halved
    for seed in (0, 1):
        np.savez(tmp_path / "episodes" / f"mujoco-car@car_lane_change_mppi_s{seed}.npz", extra_ground=ground)
    np.savez(tmp_path / "episodes" / "mujoco-car@car_lane_change_dob-mppi_s0.npz", extra_ground=-ground)
    found = script.agreement(tmp_path, "mppi")
    (gr, gd, n), (br, bd, _) = found["lane_change"]["grade"], found["lane_change"]["bank"]
    assert list(found) == ["lane_change"] and n == 400
    assert gr == pytest.approx(1.0) and gd == pytest.approx(0.1)
    assert br == pytest.approx(1.0) and bd == pytest.approx(np.sqrt(np.mean((0.5 * measured[:, 1]) ** 2)))
    assert script.main([str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
