"""The MuJoCo car against analytic answers, with either tyre model: speed tracking, turn radius,
rest, free-body drift (gust modes); the naming contract; plant variants (MjSpec, cross-checked with
dm_control.mjcf). The Magic Formula car's vehicle dynamics are in test_magic_formula_car.py."""

import math
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from experiments.configuration.config import load_config
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS
from mjx_vehicle.plants.mjcf import DEFAULT_XML
from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant
from tests.problems import com_velocity

P = VehicleParams()
CALM = Disturbance(enabled=False)
OTHER_CAR = Path(__file__).parent / "data" / "other_car.xml"


def plant(disturbance=CALM, **config):
    return MujocoCarPlant(P, disturbance, MujocoCarOptions(**config))


def drive(car, u, seconds):
    return np.array([car.step(np.asarray(u, dtype=float)) for _ in range(round(seconds / P.dt))])


TYRES = ("magic-formula", "contact")


@pytest.mark.parametrize("tyres", TYRES)
@pytest.mark.parametrize("xml", ["", str(OTHER_CAR)])
def test_straight_line_speed_tracking(xml, tyres):
    car = plant(xml=xml, tyres=tyres)
    car.reset(0, np.zeros(5))
    drive(car, [1.0, 0.0], 3.0)  # commanded speed ramps to 3 m/s
    states = drive(car, [0.0, 0.0], 8.0)
    steady = states[-40:, 3]
    assert abs(steady.mean() - 3.0) / 3.0 < 0.005  # measured ≤ 0.14% (both cars, both tyres)
    # straight: measured ≤ 0.012 m and 5.4e-4 rad (the Magic Formula's κ-induced F_y, r_vy1), 1e-13 on contact tyres
    assert np.abs(states[-40:, 1]).max() < 0.03 and np.abs(states[-40:, 2]).max() < 0.002


def fit_circle(xy):
    """Algebraic least-squares circle (Kåsa): x² + y² + D x + E y + F = 0."""
    A = np.column_stack((xy[:, 0], xy[:, 1], np.ones(len(xy))))
    b = -(xy[:, 0] ** 2 + xy[:, 1] ** 2)
    D, E, F = np.linalg.lstsq(A, b, rcond=None)[0]
    return math.sqrt(D * D / 4 + E * E / 4 - F)


@pytest.mark.parametrize("tyres", TYRES)
@pytest.mark.parametrize("steer", [0.15, -0.25])
def test_low_speed_steady_turn_radius_matches_the_bicycle(steer, tyres):
    """At 2 m/s the car turns on the bicycle's radius L / tan δ. Measured (differential drive): the
    radius 0.03–0.07% off with Magic Formula tyres; 3.5–5.5% with contact tyres, whose cylinder
    contact scrubs about the kingpin and costs 3.0–5.1% of the steering angle — for the angle the
    wheels actually have, 0.07–0.28% off. A locked rear axle scrubs: 4.3–4.4% off with the Magic
    Formula, 1.7–2.8% off the wheels' own angle with contact tyres; it fails the 1% bounds."""
    car = plant(tyres=tyres)
    car.reset(0, np.array([0.0, 0.0, 0.0, 2.0, steer]))
    states = drive(car, [0.0, 0.0], 20.0)
    radius = fit_circle(states[-200:, :2])
    expected = car.geometry.wheelbase / math.tan(abs(steer))
    assert abs(radius - expected) / expected < (0.01 if tyres == "magic-formula" else 0.08)
    # the servo holds the commanded angle: exactly (1e-8 measured) on the frictionless-contact Magic
    # Formula wheels, 3.0–5.1% short on contact tyres (scrub)
    assert states[-1, 4] == pytest.approx(steer, rel=1e-4 if tyres == "magic-formula" else 0.06)
    # the geometry is exact for the angle the wheels actually have
    measured = car.geometry.wheelbase / math.tan(abs(states[-1, 4]))
    assert abs(radius - measured) / measured < 0.01


@pytest.mark.parametrize("tyres", TYRES)
def test_a_car_at_rest_stays_put_for_a_minute(tyres):
    car = plant(tyres=tyres)
    x0 = car.reset(0, np.array([3.0, -2.0, 0.7, 0.0, 0.0]))
    states = drive(car, [0.0, 0.0], 60.0)
    assert np.abs(states[:, :2] - x0[:2]).max() < 0.01
    assert np.abs(states[:, 2] - x0[2]).max() < 1e-3 and np.abs(states[:, 3]).max() < 0.01


@pytest.mark.slow
@pytest.mark.parametrize(("tyres", "factor"), [("magic-formula", 5.0), ("contact", 12.5)])
def test_the_plant_steps_faster_than_real_time(tyres, factor):
    """Issue target: ≥ 20× real time with the Magic Formula tyres (≥ 50× with contact tyres) here;
    the target is `bench --check`'s plant rows. A wall-clock test on a shared machine gets a wide
    margin: a quarter of the target, the best of five runs (other load only ever slows a run down;
    single runs of the same code on this 2-core machine ranged over 14–27×, the best of five 25–27×)."""
    car = plant(disturbance=Disturbance(mode="road" if tyres == "magic-formula" else "velocity"), tyres=tyres)
    best = float("inf")
    for _ in range(5):
        car.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
        start = time.perf_counter()
        drive(car, [0.1, 0.05], 20.0)
        best = min(best, time.perf_counter() - start)
    assert 20.0 / best >= factor


def free_floating(disturbance):
    car = plant(disturbance=disturbance)
    flags = car.physics.batch.expand("opt.disableflags")
    flags[:] |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_GRAVITY
    car.reset(0, np.zeros(5))
    return car


def test_velocity_mode_wrench_gives_a_free_body_exactly_the_drift():
    d = Disturbance(amplitude=(1.0, 0.6, 0.3), omega=(0.5, 0.8, 0.6), phase=(0.3, -0.4, 0.2))
    car = free_floating(d)
    start = d.components(0.0)
    for _ in range(4):
        drive(car, [0.0, 0.0], 1.5)
        lin, yaw_rate = com_velocity(car)
        expected = d.components(car.time) - start
        # measured ≤ 0.22% and ≤ 0.29% of the amplitudes
        assert np.abs(lin[:2] - expected[:2]).max() <= 0.01 * max(d.amplitude[:2])
        assert abs(yaw_rate - expected[2]) <= 0.01 * d.amplitude[2]


def test_force_mode_reads_amplitudes_as_newtons():
    d = Disturbance(mode="force", amplitude=(500.0, 300.0, 0.0), omega=(0.5, 0.5, 0.5))
    car = free_floating(d)
    drive(car, [0.0, 0.0], 4.0)
    lin, _ = com_velocity(car)
    T, M = car.time, car.mass
    expected = np.array([500.0 * (1 - math.cos(0.5 * T)) / 0.5, 300.0 * math.sin(0.5 * T) / 0.5]) / M
    np.testing.assert_allclose(lin[:2], expected, rtol=0.005, atol=2e-3)  # measured 0.08% and 0.19%


# ---------------------------------------------------------------------------------- the contract


def broken(tmp_path, old, new):
    text = DEFAULT_XML.read_text()
    assert old in text
    f = tmp_path / "broken.xml"
    f.write_text(text.replace(old, new))  # every occurrence
    return str(f)


@pytest.mark.parametrize(
    ("old", "new", "missing"),
    [
        ('<site name="rear_axle"', '<site name="axle"', "site 'rear_axle'"),
        ('<body name="chassis"', '<body name="car"', "body 'chassis'"),
        ('<freejoint name="root"/>', "", "a free joint on body 'chassis'"),
        ('<numeric name="wheelbase" data="2.5"/>', "", "numeric name='wheelbase'"),
        ('name="drive_rear', 'name="motor_rear', "velocity actuators named drive*"),
        ('<position name="steer_left"', '<position name="servo_left"', "actuator on steering joint(s) steer_left"),
        ('timestep="0.005"', 'timestep="0.007"', "timestep that divides"),
    ],
)
def test_a_file_that_breaks_the_contract_is_refused_naming_what_is_missing(tmp_path, old, new, missing):
    with pytest.raises(UsageError, match="breaks the naming contract") as info:
        plant(xml=broken(tmp_path, old, new))
    assert missing in str(info.value) and len(str(info.value).splitlines()) == 1


def test_unreadable_xml_is_refused(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        plant(xml=str(tmp_path / "none.xml"))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(UsageError, match="cannot parse plant xml"):
        plant(xml=str(bad))


def test_someone_elses_car_reads_its_own_geometry():
    car = plant(xml=str(OTHER_CAR))
    g = car.geometry
    assert (g.wheelbase, g.wheel_radius, g.substeps) == (2.7, 0.3, 20)
    assert sorted(g.steer_offsets) == pytest.approx([-0.75, 0.75])
    assert len(g.drive_actuators) == 4
    x = car.reset(0, np.array([1.0, 2.0, 0.5, 0.0, 0.0]))
    np.testing.assert_allclose(x[:3], [1.0, 2.0, 0.5], atol=1e-9)  # the site, not the chassis origin


def test_ackermann_maps_round_trip_and_the_inner_wheel_turns_more():
    g = plant().geometry
    for delta in (-0.4, -0.1, 0.0, 0.2, 0.45):
        angles = g.wheel_angles(delta)
        assert g.bicycle_angle(angles) == pytest.approx(delta, abs=1e-12)
        if delta > 0:  # turning left: the left wheel (y > 0) is the inner one
            left = int(np.argmax(g.steer_offsets))
            assert abs(angles[left]) > abs(angles[1 - left])
    assert g.steer_limit(P.delta_max) < 0.65  # the inner wheel's lock binds first


# ---------------------------------------------------------------------------------- variants


def test_variants_change_mass_friction_wheelbase_and_steering_stiffness():
    base, var = plant(), plant(mass_scale=2.0, friction=0.5, wheelbase=3.0, steer_kp=8000.0)
    c = base.geometry.chassis
    assert var.model.body_subtreemass[c] == pytest.approx(2 * base.model.body_subtreemass[c])
    np.testing.assert_allclose(var.model.body_inertia, 2 * base.model.body_inertia)
    tyre = mujoco.mj_name2id(var.model, mujoco.mjtObj.mjOBJ_GEOM, "rear_left_tyre")
    assert var.model.geom_friction[tyre, 0] == 0.5
    assert var.geometry.wheelbase == 3.0
    for j in var.geometry.steer_joints:
        assert var.model.body_pos[var.model.jnt_bodyid[j], 0] == 3.0
    a = var.geometry.steer_actuators[0]
    assert var.model.actuator_gainprm[a, 0] == 8000.0 and var.model.actuator_biasprm[a, 1] == -8000.0
    # a longer wheelbase turns wider at the same bicycle angle
    var_radius = fit_circle(_turn(plant(wheelbase=3.0), 0.2))
    base_radius = fit_circle(_turn(base, 0.2))
    # measured 5e-5 off; a locked rear axle (which scrubs more on the shorter car) 1.1%
    assert var_radius / base_radius == pytest.approx(3.0 / 2.5, rel=0.005)


def _turn(car, steer):
    car.reset(0, np.array([0.0, 0.0, 0.0, 2.0, steer]))
    return drive(car, [0.0, 0.0], 15.0)[-150:, :2]


def test_wheelbase_variant_agrees_with_dm_control_mjcf():
    from dm_control import mjcf

    root = mjcf.from_path(str(DEFAULT_XML))
    for joint in root.find_all("joint"):
        if joint.name.startswith("steer"):
            body = joint.parent
            body.pos = [3.0, body.pos[1], body.pos[2]]
    theirs = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    ours = plant(wheelbase=3.0).model
    for name in ("front_left_knuckle", "front_right_knuckle", "rear_left_wheel"):
        i = mujoco.mj_name2id(ours, mujoco.mjtObj.mjOBJ_BODY, name)
        j = mujoco.mj_name2id(theirs, mujoco.mjtObj.mjOBJ_BODY, name)
        np.testing.assert_allclose(ours.body_pos[i], theirs.body_pos[j], atol=1e-12)
        assert ours.body_mass[i] == pytest.approx(theirs.body_mass[j])


def test_plant_is_registered_and_kinematic_refuses_variant_keys():
    assert PLANTS.entry("mujoco-car").options is MujocoCarOptions
    with pytest.raises(UsageError, match="unknown config key plant.mass_scale for plant kinematic"):
        load_config("quick", overrides=["plant.mass_scale=2.0"])


@pytest.mark.parametrize("xml", ["", str(OTHER_CAR)])
def test_the_steering_actuator_saturates_the_rate_and_lags_the_command(xml):
    """ω = 1.2 rad/s for 0.4 s at 4 m/s. With ``steer_rate = 0.5`` the measured (bicycle-equivalent)
    steering turns at 0.5 rad/s; with ``steer_lag = 0.1 s`` it trails the lag-free car's by
    ω·τ = 0.12 rad once the ramp is under way (a first-order lag behind a ramp), then catches up."""

    def ramp(**steering):
        car = plant(xml=xml, **steering)
        car.reset(0, np.array([0.0, 0.0, 0.0, 4.0, 0.0]))
        during = drive(car, [0.0, 1.2], 0.4)
        after = drive(car, [0.0, 0.0], 0.6)
        return during[:, 4], after[:, 4]

    free, free_after = ramp()
    limited, _ = ramp(steer_rate=0.5)
    lagging, lagging_after = ramp(steer_lag=0.1)
    rate = np.polyfit(np.arange(4, 8) * P.dt, limited[3:7], 1)[0]
    assert abs(rate - 0.5) < 0.05, rate  # the knuckles follow the slewed set-point
    assert abs(np.polyfit(np.arange(4, 8) * P.dt, free[3:7], 1)[0] - 1.2) < 0.1
    assert 0.8 * 0.12 < free[-1] - lagging[-1] < 1.2 * 0.12  # behind the ramp by ω·τ, to ±20%
    assert abs(lagging_after[-1] - free_after[-1]) < 0.01  # and no offset once the command holds still
    with pytest.raises(UsageError, match="plant.steer_lag must be ≥ 0"):
        plant(steer_lag=-0.1)


def _acceleration(car, v0: float, a: float, seconds: float = 1.0) -> tuple[float, float]:
    """Mean dv/dt and mean speed over ``seconds`` of command ``[a, 0]`` from rolling at ``v0``."""
    car.reset(0, np.array([0.0, 0.0, 0.0, v0, 0.0]))
    states = drive(car, [a, 0.0], seconds)
    speeds = np.concatenate(([v0], states[:, 3]))
    return (speeds[-1] - speeds[1]) / (seconds - P.dt), float(speeds.mean())


@pytest.mark.parametrize("tyres", TYRES)
def test_a_power_limited_torque_drive_gives_p_over_m_v_and_drag_slows_the_car_by_its_force(tyres):
    """Torque drivetrain. Each check compares two runs of the same car, so the car's own rolling
    losses and its wheels' inertia (≈ 5% of its mass) cancel out:
    - with P = 20 kW the command a = 2 m/s² at 15 m/s gives what an unlimited demand of
      F = P / v gives (the power limit binds: a ≤ P / (M v) ≈ 1 m/s² there);
    - coasting from 20 m/s, C_rr = 0.015 and C_d·A = 0.7 m² add (C_rr M g + ½ ρ C_d A v²) / M_eff
      to the deceleration, M_eff the car's mass with its wheels' inertia (from the a = 1 run)."""
    limited = plant(tyres=tyres, drivetrain="torque", power=20_000.0)
    free = plant(tyres=tyres, drivetrain="torque")
    a_limited, v_mean = _acceleration(limited, 15.0, 2.0)
    a_demand, _ = _acceleration(free, 15.0, 20_000.0 / (free.mass * v_mean))
    a_full, _ = _acceleration(free, 15.0, 2.0)
    assert abs(a_limited - a_demand) < 0.05 * a_demand and a_limited < 0.5 * a_full, (a_limited, a_demand, a_full)
    a_one, _ = _acceleration(free, 10.0, 1.0, 2.0)
    a_zero, _ = _acceleration(free, 10.0, 0.0, 2.0)
    inertia = 1.0 / (a_one - a_zero)  # M_eff / M
    resisting = plant(tyres=tyres, drivetrain="torque", rolling_resistance=0.015, drag_area=0.7)
    slow, v_mean = _acceleration(resisting, 20.0, 0.0)
    coast, _ = _acceleration(free, 20.0, 0.0)
    expected = (0.015 * free.mass * 9.81 + 0.5 * 1.2 * 0.7 * v_mean**2) / (free.mass * inertia)
    assert abs((coast - slow) - expected) < 0.05 * expected, (coast - slow, expected, inertia)
    assert 1.0 < inertia < 1.1


def test_the_torque_drive_brakes_to_a_stop_and_stays_stopped():
    car = plant(drivetrain="torque")
    car.reset(0, np.array([0.0, 0.0, 0.0, 10.0, 0.0]))
    states = drive(car, [-2.0, 0.0], 8.0)
    assert abs(states[-1, 3]) < 0.01 and np.ptp(states[-20:, 0]) < 0.01  # no reversing, no creep on the flat
    with pytest.raises(UsageError, match="plant.drivetrain must be one of"):
        plant(drivetrain="electric")
