"""The Magic Formula car's left/right symmetry, its rest at reset and its traction control, with
MuJoCo's physics: a car steered straight runs straight, steering either way gives mirrored motion,
a reset car starts on its static wheel loads, and on ice full throttle keeps the driven tyres near
their peak slip while the car accelerates at the driven axle's share of μ·g."""

from pathlib import Path

import numpy as np
import pytest

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant
from mjx_vehicle.tyres import TyreParams, longitudinal_pure

P = VehicleParams()
CALM = Disturbance(enabled=False)
G = 9.81
OTHER_CAR = Path(__file__).parent / "data" / "other_car.xml"
CARS = ["", str(OTHER_CAR)]


def car(**options):
    return MujocoCarPlant(P, CALM, MujocoCarOptions(tyres="magic-formula", **options))


def drive(plant, u, seconds):
    return np.array([plant.step(np.asarray(u, dtype=float)) for _ in range(round(seconds / P.dt))])


@pytest.mark.parametrize("xml", CARS)
@pytest.mark.parametrize("v, a", [(8.0, 0.0), (4.0, 1.0)])
def test_a_car_steered_straight_runs_straight(xml, v, a):
    """Zero steering for 8 s, coasting at 8 m/s or speeding up from 4 m/s: the car stays on its line.
    Before the left tyres were mirrored the tyre's S_v (a side force under longitudinal slip) pushed
    every wheel the same way, and the default car drifted 18 mm coasting and 176 mm speeding up
    (the AWD car 0.08 and 8.9 mm); now both drift < 1e-9 m."""
    plant = car(xml=xml)
    plant.reset(0, np.array([0.0, 0.0, 0.0, v, 0.0]))
    states = drive(plant, [a, 0.0], 8.0)
    assert states[-1, 0] > 7.0 * v  # it went somewhere
    assert np.abs(states[:, 1]).max() < 1e-5 and np.abs(states[:, 2]).max() < 1e-6


@pytest.mark.parametrize("xml", CARS)
def test_steering_left_and_right_gives_mirrored_motion(xml):
    """Steer in at ±0.1 rad/s while speeding up: the two runs are each other's mirror image in y
    and yaw (measured to 1e-14; before the fix 15 mm and 3.3e-3 rad apart after 3 s)."""
    runs = []
    for sign in (1.0, -1.0):
        plant = car(xml=xml)
        plant.reset(0, np.array([0.0, 0.0, 0.0, 6.0, 0.0]))
        runs.append(drive(plant, [0.5, sign * 0.1], 3.0))
    left, right = runs
    assert left[-1, 1] > 5.0  # a real turn
    np.testing.assert_allclose(left[:, :5] * [1, -1, -1, 1, -1], right[:, :5], rtol=0, atol=1e-7)


def loads_after_reset(plant, state, seconds):
    """Every wheel's normal load ``[N, W]`` (N) at reset and after each physics substep."""
    physics, loads = plant.physics, []
    tyre_step = physics._tyre_wrench

    def observed(t):  # the plant reads the loads of the last substep here
        loads.append(physics.load[0].copy())
        return tyre_step(t)

    physics._tyre_wrench = observed
    plant.reset(0, np.asarray(state, dtype=float))
    drive(plant, [0.0, 0.0], seconds)
    return np.array(loads)


def static_loads(plant):
    """Each wheel's share of m·g at rest: the axles by the lever rule about the centre of mass,
    shared equally by each axle's wheels."""
    physics = plant.physics
    heading = physics.bound("site_xmat")[0, plant.geometry.rear_axle].reshape(3, 3)[:, 0]
    x = physics.bound("geom_xpos")[0, plant.geometry.wheels.geoms] @ heading
    com = physics.bound("subtree_com")[0, physics.root] @ heading
    front = x > x.mean()
    share = np.where(front, com - x[~front].mean(), x[front].mean() - com) / (x[front].mean() - x[~front].mean())
    return plant.mass * G * share / np.where(front, front.sum(), (~front).sum())


@pytest.mark.parametrize(
    "options, v",
    [({}, 0.0), ({}, 6.0), ({"suspension": 1.5}, 0.0), ({"xml": str(OTHER_CAR)}, 0.0)],
    ids=["parked", "rolling", "suspension", "other-car"],
)
def test_a_reset_car_starts_on_its_static_wheel_loads(options, v):
    """The car is placed at rest on MuJoCo's soft contacts (Newton on its height, roll, pitch and
    suspension), not just touching them: over the first 0.5 s no wheel's load leaves its static
    share of m·g by more than 1.5% (measured ≤ 0.3%). Placed just touching, every wheel had no load
    for the first two substeps and then landed at 1.54× it (1.17× on the suspension, 1.23× the AWD car)."""
    plant = car(**options)
    loads = loads_after_reset(plant, [0.0, 0.0, 0.0, v, 0.0], 0.5)
    static = static_loads(plant)
    assert static.sum() == pytest.approx(plant.mass * G, rel=1e-9)
    assert np.abs(loads / static - 1.0).max() < 0.015


def peak_slip(load, friction, braking):
    """The slip s of the pure-slip F_x peak (CommonRoad's curve, checked against the library in
    test_tyres.py, at λ_μ = ``friction``), found on a fine grid: driving s < 0, braking s > 0."""
    s = np.linspace(-0.5, 0.5, 200_001)
    fx = longitudinal_pure(s, 0.0, load, TyreParams.from_commonroad(2), friction)
    return s[fx.argmin()] if braking else s[fx.argmax()]


@pytest.mark.parametrize("a, v0", [(2.0, 1.0), (-2.0, 8.0)], ids=["throttle", "brake"])
def test_on_ice_the_traction_control_holds_the_driven_tyres_near_their_peak_slip(a, v0):
    """Full throttle from 1 m/s, or full brake from 8 m/s, on ice (μ scale 0.1) for 1.5 s. With the
    car's traction control and ABS (the default) the rear tyres stay within 1.5× the tyre's peak
    slip (measured 0.79× driving, 1.04× braking) and the car gets the rear axle's peak force: 0.97×
    and 1.05× its static share of μ_x·g (the front wheels' bearing drag adds to braking). Without it
    the servos spin the wheels to 93× the peak slip or lock them to 19× it, and the car gets 0.58×
    and 0.73× from the sliding tyres."""
    measured = {}
    for traction in (True, False):
        plant = car(friction=0.1, traction=traction)
        plant.reset(0, np.array([0.0, 0.0, 0.0, v0, 0.0]))
        wheels = plant.geometry.wheels
        rear = np.isin(wheels.joints, plant.geometry.drive_joints)
        share = plant.physics.load[0, rear].sum() * TyreParams.from_commonroad(2).p_dx1 * 0.1 / plant.mass
        peak = peak_slip(plant.physics.load[0, rear].mean(), 0.1, braking=a < 0)
        slips, states = [], []
        for _ in range(round(1.5 / P.dt)):
            states.append(plant.step(np.array([a, 0.0])))
            slips.append(plant.physics.tyre_slip[0, rear, 0].copy())
        achieved = (states[-1][3] - states[5][3]) / (len(states) - 6) / P.dt
        assert achieved * a > 0.0  # it speeds up or slows down
        measured[traction] = (np.abs(slips[5:]).max() / abs(peak), achieved / (share * np.sign(a)))
    (slip_on, grip_on), (slip_off, grip_off) = measured[True], measured[False]
    assert slip_on <= 1.5 and 0.9 <= grip_on <= 1.1
    assert slip_off > 10.0 and grip_off < 0.8  # the test tells the two apart
