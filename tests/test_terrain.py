"""The MuJoCo car on a height field, tested with physics: the terrain's surface against MuJoCo's
own rays and contacts, the car placed on it, gravity on a grade and a bank, a braked car parked on
a grade, the suspension's ride frequency, a user's map, and someone else's car."""

import dataclasses
import itertools
import math

import matplotlib.image
import mujoco
import numpy as np
import pytest

from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants.terrain import FIXED, Hills, Terrain, TerrainSpec
from mjx_vehicle.render import above_ground
from tests.test_mujoco_car import OTHER_CAR, P, drive, plant

GRAVITY = 9.81


def ray_height(car, x, y):
    """The ground's height under (x, y) as MuJoCo's ray cast sees it (tyres and body excluded)."""
    data = car.physics.batch.get_data(0)
    floor = np.flatnonzero(car.model.geom_type == mujoco.mjtGeom.mjGEOM_HFIELD)[0]
    group = np.zeros(6, np.uint8)
    group[car.model.geom_group[floor]] = 1
    geom = np.zeros(1, np.int32)
    distance = mujoco.mj_ray(car.model, data, np.array([x, y, 50.0]), np.array([0.0, 0.0, -1.0]), group, 1, -1, geom)
    assert geom[0] == floor
    return 50.0 - distance


def test_the_terrain_is_the_surface_mujoco_collides_with():
    car = plant(terrain="hills", suspension=1.5)
    car.reset(0, np.zeros(5))
    rng = np.random.default_rng(0)
    xy = rng.uniform(-60.0, 60.0, (40, 2))
    mine = car.terrain.height(xy[:, 0], xy[:, 1])
    theirs = np.array([ray_height(car, x, y) for x, y in xy])
    assert np.abs(mine - theirs).max() < 1e-5
    spec = TerrainSpec("hills")
    built, hills = Terrain.build(spec), Hills.draw(spec)  # the analytic hills, before MuJoCo's float32 copy
    assert np.allclose(built.height(xy[:, 0], xy[:, 1]), hills.height(xy[:, 0], xy[:, 1]), atol=0.01)
    # the smooth normal against the analytic one
    n = car.terrain.normal(xy[:, 0], xy[:, 1])
    g = hills.gradient(xy[:, 0], xy[:, 1])
    exact = np.column_stack((-g, np.ones(len(g)))) / np.sqrt(1 + (g**2).sum(1))[:, None]
    assert np.degrees(np.arccos(np.clip((n * exact).sum(1), -1, 1))).max() < 0.2


@pytest.mark.parametrize("grade", [0.0, 0.105, 0.03])
def test_drawn_hills_keep_their_height_and_steepest_grade_and_a_seed_is_one_realisation(grade):
    """Physics-free: a drawn field's peak is at most terrain_height, its steepest grade (the built
    grid's own gradient) at most terrain_grade, one of the two attained; one seed is one field, two
    seeds two fields, and the fixed realisation is none of theirs."""
    spec = TerrainSpec("hills", height=1.0, wavelength=42.4, grade=grade, size=100.0)
    fields = {}
    for seed in (FIXED, 0, 1, 2):
        built = Terrain.build(dataclasses.replace(spec, seed=seed))
        peak = np.abs(built.heights).max()
        steepest = np.linalg.norm(built.gradient(*np.meshgrid(*[np.linspace(-99, 99, 199)] * 2)), axis=-1).max()
        assert peak <= 1.0 + 1e-9 and (grade == 0 or steepest <= grade * (1 + 1e-6))
        assert max(peak, steepest / grade if grade else 0.0) > 1.0 - 0.01  # one bound attained (the grid's)
        assert grade != 0.03 or steepest > 0.99 * grade  # a low grade bound is the one that binds
        fields[seed] = built.heights
        again = Terrain.build(dataclasses.replace(spec, seed=seed)).heights
        assert np.array_equal(again, built.heights)
    for a, b in itertools.combinations(fields.values(), 2):
        assert np.abs(a - b).max() > 0.3
    hills = Hills.draw(dataclasses.replace(spec, seed=0))
    wavelengths = 2 * math.pi / hills.k
    assert wavelengths == pytest.approx(42.4) and np.allclose(np.linalg.norm(hills.directions, axis=1), 1.0)


def test_the_episode_seed_draws_the_hills_only_where_the_condition_is_drawn():
    from mjx_vehicle.plants.mujoco_car import MujocoCarOptions

    hills = MujocoCarOptions(terrain="hills")
    assert hills.realize(7).terrain_seed == 7 and hills.realize(7).condition() == {"terrain": 7}
    assert hills.condition() == {"terrain": "fixed"}  # not realised: the fixed hills
    pinned = MujocoCarOptions(terrain="hills", terrain_seed=3)
    assert pinned.realize(7) is pinned and pinned.condition() == {"terrain": 3}
    assert MujocoCarOptions().realize(7).condition() == {}  # the file's floor: nothing random
    with pytest.raises(UsageError, match="terrain_seed must be ≥ −1"):
        MujocoCarOptions(terrain="hills", terrain_seed=-2)


def test_the_tyres_frames_follow_mujocos_contact_normals():
    """MuJoCo's own contact (the contact tyres keep it on a terrain) and the tyres' frames agree."""
    car = plant(terrain="hills", suspension=1.5, tyres="contact")
    car.reset(0, np.array([7.0, 3.0, 0.7, 5.0, 0.0]))
    wheels = car.geometry.wheels
    checked = 0
    for _ in range(4):
        drive(car, [0.0, 0.05], 1.0)
        data = car.physics.batch.get_data(0)
        ours = car.physics._ground_normal[0]
        for i in range(data.ncon):
            contact = data.contact[i]
            wheel = [k for k, g in enumerate(wheels.geoms) if g in (contact.geom1, contact.geom2)]
            if wheel:  # MuJoCo's normal is its facet's; ours is the smooth surface's: within 1.5°
                normal = contact.frame[:3] * (1 if contact.geom1 != wheels.geoms[wheel[0]] else -1)
                angle = math.degrees(math.acos(min(1.0, abs(float(normal @ ours[wheel[0]])))))
                assert angle < 1.5, (angle, normal, ours[wheel[0]])
                checked += 1
    assert checked >= 16
    forward, left, _ = car.physics.wheel_frames()
    n = car.physics._ground_normal
    assert np.abs((forward * n).sum(-1)).max() < 1e-12 and np.abs((left * n).sum(-1)).max() < 1e-12


@pytest.mark.parametrize("xml", ["", str(OTHER_CAR)])
def test_the_car_starts_on_the_ground_and_drives_over_hills(xml):
    car = plant(xml=xml, terrain="hills", suspension=1.5)
    state = np.array([7.0, 3.0, 0.7, 5.0, 0.0])
    assert np.allclose(car.reset(0, state)[:4], state[:4], atol=1e-9)
    physics = car.physics
    chassis_vz = physics.bound("qvel")[0, car.geometry.dof_adr + 2]
    kin = physics.slip_kinematics(0.0)
    # rolling without slip along the ground at t = 0: no launch, no dig-in (the wheels' own normals
    # differ from the plane under the car by ≈ 1e-4 rad: slip below 1e-4 of the speed)
    assert abs(chassis_vz - 5.0 * physics.bound("site_xmat")[0, car.geometry.rear_axle][6]) < 1e-9
    assert np.abs(kin["vsx"]).max() < 1e-9 and np.abs(kin["vsy"]).max() < 5e-4
    states = drive(car, [0.0, 0.0], 8.0)  # 40 m straight, over 0.5 m hills
    assert np.abs(states[:, 3] - 5.0).max() < 0.15  # the speed servos hold it, up- and downhill
    assert (physics.load[0] > 0).all()  # four wheels on the ground (the suspension takes the twist)
    rear = physics.bound("site_xpos")[0, car.geometry.rear_axle]
    assert abs(rear[2] - car.terrain.height(rear[0], rear[1]) - physics._clearance) < 0.05


def test_the_suspension_spreads_the_load_a_rigid_car_puts_on_a_diagonal():
    """Why the suspension exists: cos·cos hills twist under the car (5 cm over its footprint), and
    a rigid car rides on a diagonal pair of wheels."""
    spread = {}
    for suspension in (0.0, 1.5):
        car = plant(terrain="hills", suspension=suspension)
        car.reset(0, np.array([3.0, 2.0, 0.3, 5.0, 0.0]))
        loads = []
        for _ in range(200):
            car.step(np.zeros(2))
            loads.append(car.physics.load[0].copy())
        loads = np.array(loads)
        spread[suspension] = np.mean(loads.max(1) - loads.min(1)) / np.mean(loads)
    assert spread[0.0] > 2 * spread[1.5], spread
    # the weight is carried all the same (the hills' normal component, the pitch and heave aside)
    assert abs(np.mean(loads.sum(1)) - car.mass * GRAVITY) < 0.03 * car.mass * GRAVITY


def _mean_acceleration(car, heading, speed, seconds=1.5):
    car.reset(0, np.array([0.0, 0.0, heading, speed, 0.0]))
    drive(car, [0.0, 0.0], 0.5)
    states = drive(car, [0.0, 0.0], seconds)
    return np.polyfit(np.arange(len(states)) * P.dt, states[:, 3], 1)[0]


def test_a_free_rolling_car_on_a_grade_gains_g_sin_phi_less_its_rolling_losses():
    grade = 0.06
    car = plant(drivetrain="torque", terrain="plane", terrain_slope=(grade, 0.0), rolling_resistance=0.012)
    flat = plant(drivetrain="torque", rolling_resistance=0.012)
    phi = math.atan(grade)
    wheels = car.geometry.wheels
    spin_inertia = car.physics._brake[0] / 60.0**2  # the wheels' own spin inertia (mass matrix)
    m_eff = car.mass + float(np.sum(spin_inertia / wheels.radius**2))
    for heading, sign in ((0.0, -1.0), (math.pi, 1.0)):  # uphill, downhill
        a = _mean_acceleration(car, heading, 8.0)
        a_flat = _mean_acceleration(flat, heading, 8.0)  # the car's own losses: joint damping, C_rr
        expected = sign * car.mass * GRAVITY * math.sin(phi) / m_eff
        assert abs((a - a_flat) - expected) < 0.05 * abs(expected), (heading, a, a_flat, expected)
    # and absolutely: g·sin φ less C_rr·g·cos φ, within 5% of g·sin φ, the joints' damping aside
    a_down = _mean_acceleration(car, math.pi, 8.0)
    rolling = _mean_acceleration(flat, 0.0, 8.0)
    assert abs(a_down - (car.mass * GRAVITY * math.sin(phi) / m_eff + rolling)) < 0.05 * GRAVITY * math.sin(phi)


def test_on_a_bank_the_steady_slip_angles_match_the_single_track_model():
    bank = 0.06
    car = plant(terrain="plane", terrain_slope=(0.0, bank), suspension=1.5)
    physics, geometry = car.physics, car.geometry
    state = car.reset(0, np.array([0.0, 0.0, 0.0, 6.0, 0.0]))
    alphas, forces, loads = [], [], []
    previous = state[2]
    for k in range(round(12.0 / P.dt)):  # hold the heading with the steering (a PD on yaw)
        yaw_rate = (state[2] - previous) / P.dt
        previous = state[2]
        target = -0.8 * state[2] - 0.4 * yaw_rate
        state = car.step(np.array([0.0, 8.0 * (target - state[4])]))
        if k * P.dt > 8.0:
            left = physics.wheel_frames()[1][0]
            alphas.append(physics.tyre_slip[0, :, 1].copy())
            forces.append((physics.tyre_force[0] * left).sum(-1))
            loads.append(physics.load[0].copy())
    alpha, force, load = np.mean(alphas, 0), np.mean(forces, 0), np.mean(loads, 0)
    x = physics.bound("geom_xpos")[0, geometry.wheels.geoms] - physics.bound("site_xpos")[0, geometry.rear_axle]
    heading = physics.bound("site_xmat")[0, geometry.rear_axle].reshape(3, 3)[:, 0]
    front = x @ heading > 1.0
    com = (physics.bound("subtree_com")[0, physics.root] - physics.bound("site_xpos")[0, geometry.rear_axle]) @ heading
    L = geometry.wheelbase
    weight = car.mass * GRAVITY * math.sin(math.atan(bank))  # gravity's component across the car
    # the single-track model: the axles share it by the lever rule, each at its cornering stiffness
    share = {True: weight * com / L, False: weight * (L - com) / L}
    formula = physics._formula
    for axle in (True, False):
        stiffness = formula(np.zeros(len(load)), np.full(len(load), 1e-4), load)[1][front == axle] / 1e-4
        assert abs(force[front == axle].sum() - share[axle]) < 0.05 * share[axle], (axle, force, share)
        predicted = share[axle] / stiffness.sum()
        measured = alpha[front == axle].mean()
        assert abs(measured - predicted) < 0.1 * abs(predicted), (axle, measured, predicted)


def test_a_braked_car_parked_on_a_grade_it_can_hold_stays_put():
    car = plant(drivetrain="torque", terrain="plane", terrain_slope=(0.08, 0.0))
    start = car.reset(0, np.array([0.0, 0.0, 0.0, 0.0, 0.0]))
    held = drive(car, [-2.0, 0.0], 6.0)  # brakes on: the tyres' springs settle (≈ 1.4 cm), then nothing moves
    assert np.abs(held[:, 0] - start[0]).max() < 0.02 and np.ptp(held[-60:, 0]) < 1e-3 and abs(held[-1, 3]) < 1e-3
    released = drive(car, [0.0, 0.0], 3.0)  # and off: it rolls back down the 8% grade
    assert released[-1, 3] < -0.5 and released[-1, 0] < -0.5


def test_the_suspension_rests_at_the_reference_pose_and_rides_at_its_frequency():
    car = plant(suspension=1.5, suspension_damping=0.1)
    car.reset(0, np.zeros(5))
    height = car.geometry.qpos_adr + 2
    z0 = float(car.physics.bound("qpos")[0, height])
    drive(car, [0.0, 0.0], 3.0)
    assert abs(car.physics.bound("qpos")[0, height] - z0) < 0.005
    car.physics.bound("qvel")[0, car.geometry.dof_adr + 2] = 0.3  # a bump: the body heaves
    z = []
    for _ in range(60):
        car.step(np.zeros(2))
        z.append(float(car.physics.bound("qpos")[0, height]) - z0)
    z = np.array(z)
    crossings = np.flatnonzero(np.diff(np.sign(z - z.mean())) != 0)
    period = 2 * np.mean(np.diff(crossings)) * P.dt
    damped = 1.5 * math.sqrt(1 - 0.1**2)
    assert abs(1 / period - damped) < 0.15 * damped, (1 / period, damped)


def test_a_users_map_png_and_npy(tmp_path):
    image = np.zeros((21, 41))
    image[0] = 1.0  # the picture's top row: the +y edge
    png = tmp_path / "map.png"
    matplotlib.image.imsave(png, image, cmap="gray", vmin=0, vmax=1)
    car = plant(terrain=str(png), terrain_height=2.0, terrain_size=20.0, suspension=1.5)
    assert car.terrain.half == (20.0, 10.0)
    assert abs(car.terrain.height(0.0, 10.0) - 2.0) < 0.02 and abs(car.terrain.height(0.0, -10.0)) < 0.02
    heights = np.add.outer(np.linspace(1.0, 0.0, 11), np.zeros(11))  # first row (+y) highest
    npy = tmp_path / "map.npy"
    np.save(npy, heights)
    car = plant(terrain=str(npy), terrain_size=10.0, suspension=1.5)
    assert abs(car.terrain.height(3.0, 10.0) - 1.0) < 1e-5 and abs(car.terrain.height(3.0, -10.0)) < 1e-5
    assert abs(car.terrain.height(3.0, 0.0) - 0.5) < 1e-5
    car.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
    assert np.isfinite(drive(car, [0.0, 0.0], 1.0)).all()
    (tmp_path / "map.txt").write_text("1 2\n")
    for bad, match in ((tmp_path / "map.txt", "must be .png or .npy"), (tmp_path / "none.png", "no file")):
        with pytest.raises(UsageError, match=match):
            plant(terrain=str(bad))
    with pytest.raises(UsageError, match="terrain_grid"):
        plant(terrain="hills", terrain_grid=0.0)


def test_road_mode_on_a_grade_moves_the_road_along_the_ground():
    car = plant(Disturbance(mode="road", amplitude=(0.5, 0.5, 0.1)), terrain="plane", terrain_slope=(0.05, 0.03))
    car.reset(0, np.array([0.0, 0.0, 0.4, 5.0, 0.0]))
    kin = car.physics.slip_kinematics(0.0)
    assert np.abs(kin["vsx"]).max() < 1e-6 and np.abs(kin["vsy"]).max() < 1e-6  # rolls with the road (a plane)
    assert np.isfinite(drive(car, [0.0, 0.0], 3.0)).all()


def test_overlays_are_drawn_above_the_ground():
    car = plant(terrain="hills")
    points = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 5.0]])
    raised = above_ground(Terrain.from_model(car.model), points, 0.03)
    assert np.allclose(raised[:, 2], car.terrain.height(points[:, 0], points[:, 1]) + 0.03)
    assert np.allclose(above_ground(None, points, 0.03)[:, 2], 0.03)


@pytest.mark.parametrize("scenario", ["clock", "car", "both"])
def test_someone_elses_car_runs_under_every_scenario(scenario):
    from experiments.configuration.config import load_config
    from experiments.runner import run_config

    overrides = [f"plant.xml='{OTHER_CAR}'", "duration=3.0", "mppi.num_samples=64", "path.name='sine'"]
    cfg = load_config("quick", overrides=overrides, flags={"scenario": scenario}, plant="mujoco-car")
    assert cfg.scenario == scenario and (cfg.plant.options.terrain == "hills") == (scenario != "clock")
    log, metrics = run_config(cfg)
    assert not metrics["failed"] and np.isfinite(log.state).all() and metrics["cross_track_rmse"] < 1.0


@pytest.mark.slow
def test_the_terrain_costs_the_car_little_speed():
    """The issue's target (≥ 20× real time on the terrain) is `bench`'s plant rows (docs/speed.md, "Speed":
    25, 23, 20× median here for clock, car, both). A wall-clock threshold flakes on a shared
    machine, so this compares two things timed in the same run: a step in `both` (terrain,
    suspension, torque drive, steering actuator, moving road) costs at most 2× a step in `clock`
    (measured 1.11–1.13× since the tyre kernel, 1.21–1.29× before), best of five each. The five runs
    are interleaved across scenarios: run one after another, CI once timed clock's five at 75× and
    both's at 34× (2.19×) in a spell of load, where this machine gives 43× and 39× back to back."""
    from experiments.bench.plant import plant_rows

    rows = {r["scenario"]: r for r in plant_rows(seconds=5.0, repeats=5)}
    assert set(rows) == {"clock", "car", "both"}
    ratio = rows["clock"]["best_x_real_time"] / rows["both"]["best_x_real_time"]
    assert ratio <= 2.0, {k: round(v["best_x_real_time"], 2) for k, v in rows.items()}


def test_a_uniform_grip_map_is_the_road_friction_and_patches_cut_the_peak_force(tmp_path):
    """A map of 0.5 everywhere is the same road as plant.friction scaled by 0.5 (both are Pacejka's
    λ_μ); the built-in patches cut the braking force of a locked-up wheel to grip_low× inside them."""
    ref = plant(friction=0.5)
    base = plant()  # the file's tyre friction (1.0)
    np.save(tmp_path / "half.npy", np.full((11, 11), 0.5))
    half = plant(grip=str(tmp_path / "half.npy"), terrain_size=400.0)
    runs = []
    for car in (ref, half):
        car.reset(0, np.array([0.0, 0.0, 0.1, 8.0, 0.0]))
        runs.append(np.concatenate([drive(car, [0.5, 0.2], 2.0), drive(car, [-2.0, -0.3], 2.0)]))
    assert np.abs(runs[0] - runs[1]).max() < 1e-9
    assert base.grip is None and np.isfinite(runs[0]).all()
    # the peak force of a saturated tyre on a wet square is grip_low × the dry one's, per unit load
    car = plant(grip="patches", grip_low=0.4)
    car.reset(0, np.array([0.0, 5.0, 0.0, 12.0, 0.0]))  # y = 5: along a row of squares
    ratio_of = {True: [], False: []}
    for _ in range(round(2.0 / P.dt)):
        car.step(np.array([0.0, 2.0]))  # steer to the lock at 12 m/s: the tyres saturate
        p = car.physics.tyre_contact[0]
        factor = car.grip.height(p[:, 0], p[:, 1])
        force = np.hypot(*car.physics.tyre_force[0, :, :2].T) / np.maximum(car.physics.load[0], 1.0)
        for w in range(len(factor)):
            if abs(car.physics.tyre_slip[0, w, 1]) > 0.2 and factor[w] in (0.4, 1.0):  # sliding sideways
                ratio_of[bool(factor[w] < 0.7)].append(force[w])
    assert len(ratio_of[True]) > 5 and len(ratio_of[False]) > 5, {k: len(v) for k, v in ratio_of.items()}
    ratio = np.median(ratio_of[True]) / np.median(ratio_of[False])
    assert abs(ratio - 0.4) < 0.08, ratio
    with pytest.raises(UsageError, match="plant.grip varies the road.s friction"):
        plant(grip="patches", tyres="contact")
    with pytest.raises(UsageError, match="grip_low must be in"):
        plant(grip="patches", grip_low=1.5)
