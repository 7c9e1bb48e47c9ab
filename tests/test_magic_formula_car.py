"""The Magic Formula car against analytic vehicle dynamics and CommonRoad's models: the tyre curve
in the simulation, steady cornering against the single-track model, the friction limits, rest,
determinism, the moving road against the kinematic plant, and rollouts of the plant's own physics."""

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import vehiclemodels.utils.tire_model as tm
from scipy.integrate import solve_ivp
from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants.kinematic import KinematicPlant
from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant
from tests.problems import com_velocity

P = VehicleParams()
G = 9.81
CALM = Disturbance(enabled=False)
OTHER_CAR = Path(__file__).parent / "data" / "other_car.xml"


def car(disturbance=CALM, params=P, **options):
    return MujocoCarPlant(params, disturbance, MujocoCarOptions(tyres="magic-formula", **options))


def drive(plant, u, seconds):
    return np.array([plant.step(np.asarray(u, dtype=float)) for _ in range(round(seconds / plant.params.dt))])


def fit_circle(xy):
    """Algebraic least-squares circle (Kåsa): x² + y² + D x + E y + F = 0."""
    A = np.column_stack((xy[:, 0], xy[:, 1], np.ones(len(xy))))
    D, E, F = np.linalg.lstsq(A, -(xy[:, 0] ** 2 + xy[:, 1] ** 2), rcond=None)[0]
    return math.sqrt(D * D / 4 + E * E / 4 - F)


def com_motion(plant):
    """(CoM velocity in the chassis frame [3], yaw rate) of the car now."""
    velocity, yaw_rate = com_velocity(plant)
    R = plant.physics.batch.get_data(0).xmat[plant.geometry.chassis].reshape(3, 3)
    return R.T @ velocity, yaw_rate


def single_track(plant):
    """CommonRoad's vehicle-2 single-track model with this car's mass, yaw inertia, axle distances
    and CoM height (and the same tyre: cornering stiffness p_ky1·F_z, friction p_dy1)."""
    plant.reset(0, np.zeros(5))
    model, data = plant.physics.batch.get_model(0), plant.physics.batch.get_data(0)
    mujoco.mj_forward(model, data)
    g = plant.geometry
    com, rear = data.subtree_com[g.chassis], data.site_xpos[g.rear_axle]
    p = parameters_vehicle2()
    p.b = float(com[0] - rear[0])
    p.a = g.wheelbase - p.b
    p.m, p.I_z, p.h_s = plant.mass, plant.physics.yaw_inertia, float(com[2])
    p.steering.max, p.steering.min, p.steering.v_max, p.steering.v_min = 1.0, -1.0, 10.0, -10.0
    return p


def single_track_steady(p, delta, v):
    """Steady state of vehicle_dynamics_st at steer δ and speed v: (rear-axle radius, CoM slip angle)."""
    x0 = [0.0, 0.0, delta, v, 0.0, v * math.tan(delta) / (p.a + p.b), 0.0]
    sol = solve_ivp(lambda t, x: vehicle_dynamics_st(x, [0.0, 0.0], p), (0.0, 20.0), x0, max_step=0.01, rtol=1e-8)
    yaw_rate, beta = sol.y[5, -1], sol.y[6, -1]
    return math.sqrt((v / yaw_rate) ** 2 - p.b**2), beta


def test_the_tyre_forces_in_the_simulation_follow_the_librarys_tyre_curve():
    plant = car()
    plant.reset(0, np.array([0.0, 0.0, 0.0, 6.0, 0.15]))
    drive(plant, [0.3, 0.0], 1.5)  # turning and accelerating: combined slip at every wheel
    physics, sigma = plant.physics, plant.tyres.relaxation
    kin = physics.slip_kinematics(physics.time)
    load = physics.load[0].copy()
    wrench = physics._tyre_wrench(physics.time)[0]  # advances the deflections by one substep
    kappa, alpha = physics.deflection[0, :, 0] / sigma, np.arctan(physics.deflection[0, :, 1] / sigma)
    assert np.abs(alpha).max() > 1e-3 and np.abs(kappa).max() > 1e-4 and (load > 1000).all()
    for w in range(len(load)):
        fx0 = tm.formula_longitudinal(kappa[w], 0.0, load[w], plant.tyres.params)
        fy0, mu_y = tm.formula_lateral(alpha[w], 0.0, load[w], plant.tyres.params)
        fx = tm.formula_longitudinal_comb(kappa[w], alpha[w], fx0, plant.tyres.params)
        fy = tm.formula_lateral_comb(kappa[w], alpha[w], 0.0, mu_y, load[w], fy0, plant.tyres.params)
        force = wrench[w, :3]
        assert force @ kin["forward"][0, w] == pytest.approx(fx, rel=1e-9, abs=1e-6)
        assert force @ kin["left"][0, w] == pytest.approx(fy, rel=1e-9, abs=1e-6)


def test_the_wheel_loads_are_mujocos_contact_forces_at_the_computed_contact_points():
    plant = car()
    plant.reset(0, np.array([0.0, 0.0, 0.0, 4.0, 0.1]))
    drive(plant, [0.5, 0.05], 1.0)
    model, data = plant.physics.batch.get_model(0), plant.physics.batch.get_data(0)
    mujoco.mj_forward(model, data)
    wheels = plant.geometry.wheels
    contact = plant.physics.slip_kinematics(plant.time)["contact"][0]
    for w, geom in enumerate(wheels.geoms):
        mine = [i for i in range(data.ncon) if geom in data.contact.geom[i]]
        normal = sum(mujoco.mj_contactForce(model, data, i, f := np.zeros(6)) or f[0] for i in mine)
        assert data.sensordata[wheels.loads[w]] == pytest.approx(normal, rel=1e-9)
        centre = np.mean([data.contact.pos[i] for i in mine], axis=0)
        assert np.linalg.norm(centre[:2] - contact[w, :2]) < 0.02  # MuJoCo's contacts sit under our point
    assert sum(data.sensordata[wheels.loads]) == pytest.approx(plant.mass * G, rel=0.05)  # at 0.5 m/s² forward


def test_steady_cornering_follows_commonroads_single_track_model_below_04g():
    """CommonRoad's single-track model with load-proportional cornering stiffness (the same tyre on
    both axles) is exactly neutral: its steer angle for a given radius does not grow with lateral
    acceleration. The car with a differential must be too (its steer within 15% of the model's up
    to 0.4 g), and its body slip angle at 0.2 g must have the model's sign and size; a locked rear
    axle scrubs and understeers."""
    plant = car()
    p = single_track(plant)
    gradients = {}
    for drive_mode in ("differential", "locked"):
        plant = car(drive=drive_mode)
        points = []
        for v in (3.0, 6.0, 9.0, 11.0):
            plant.reset(0, np.array([0.0, 0.0, 0.0, v, 0.1]))
            states = drive(plant, [0.0, 0.0], 12.0)
            radius = fit_circle(states[-80:, :2])
            points.append((v * v / radius, math.atan(plant.geometry.wheelbase / radius)))  # (a_y, steer for R)
        a_y, steer_needed = np.array(points).T
        assert a_y.max() > 0.38 * G
        # the car was steered by 0.1: the steer its radius would need without slip vs what it got
        st_radius = np.array([single_track_steady(p, 0.1, v)[0] for v in (3.0, 6.0, 9.0, 11.0)])
        st_needed = np.arctan(plant.geometry.wheelbase / st_radius)
        if drive_mode == "differential":
            np.testing.assert_allclose(steer_needed, st_needed, rtol=0.15)
        gradients[drive_mode] = np.polyfit(a_y, 0.1 - steer_needed, 1)[0]  # rad per m/s²: understeer gradient
    st_gradient = np.polyfit(np.array([3.0, 6.0, 9.0, 11.0]) ** 2 / st_radius, 0.1 - st_needed, 1)[0]
    # within 15% of the steer at 0.4 g, spread over 0.4 g (the model's own gradient is ≈ 0)
    assert abs(gradients["differential"] - st_gradient) < 0.15 * 0.1 / (0.4 * G)
    assert gradients["locked"] > gradients["differential"] + 5e-4  # the locked axle understeers

    plant = car()
    plant.reset(0, np.array([0.0, 0.0, 0.0, 7.0, 0.1]))  # ≈ 0.2 g
    drive(plant, [0.0, 0.0], 12.0)
    velocity, _ = com_motion(plant)
    beta = math.atan2(velocity[1], velocity[0])
    _, beta_st = single_track_steady(p, 0.1, 7.0)
    assert np.sign(beta) == np.sign(beta_st) and beta == pytest.approx(beta_st, rel=0.2)


@pytest.mark.parametrize("friction", [1.0, 0.5])
def test_the_highest_steady_lateral_acceleration_is_mu_g(friction):
    plant = car(params=VehicleParams(a_max=20.0), friction=friction)
    mu = plant.physics._formula.mu_y  # p_dy1 × λ_μ
    plant.reset(0, np.array([0.0, 0.0, 0.0, 4.0, 0.2]))
    lateral, slip = [], []
    previous = None
    for _ in range(round(70.0 / P.dt)):  # the speed ramps slowly at a constant steer
        plant.step(np.array([0.15 * friction, 0.0]))
        velocity, yaw_rate = com_motion(plant)
        lateral.append(np.hypot(*velocity[:2]) * yaw_rate)
        slip.append(math.atan2(velocity[1], velocity[0]))
        if previous is not None and abs(slip[-1]) > 0.2:
            break  # past the limit: the car spins
        previous = velocity
    holding = np.convolve(lateral, np.ones(20) / 20, "valid")
    assert holding.max() == pytest.approx(mu * G, rel=0.15)


def test_braking_and_acceleration_are_limited_by_mu():
    """Rear-wheel drive, braking on the driven wheels too: on ice (μ scale 0.1) the commanded
    ±2 m/s² cannot be reached and stays below μ·g; on a dry road it is."""
    for friction, limited in ((0.1, True), (1.0, False)):
        plant = car(friction=friction)
        mu_x = plant.physics._formula.mu_x
        for a, v0 in ((-2.0, 8.0), (2.0, 1.0)):
            plant.reset(0, np.array([0.0, 0.0, 0.0, v0, 0.0]))
            states = drive(plant, [a, 0.0], 1.5)
            achieved = (states[-1, 3] - states[5, 3]) / (len(states) - 6) / P.dt
            if limited:
                assert abs(achieved) <= mu_x * G and abs(achieved) < 0.7 * abs(a)
            else:
                assert achieved == pytest.approx(a, rel=0.1)


def test_a_parked_car_stays_put_for_a_minute_on_its_tyre_springs():
    plant = car()
    x0 = plant.reset(0, np.array([3.0, -2.0, 0.7, 0.0, 0.0]))
    states = drive(plant, [0.0, 0.0], 60.0)
    assert np.abs(states[:, :2] - x0[:2]).max() < 0.01
    assert np.abs(states[:, 2] - x0[2]).max() < 1e-3 and np.abs(states[:, 3]).max() < 0.01


@pytest.mark.parametrize("mode", ["road", "velocity"])
def test_runs_are_deterministic(mode):
    runs = []
    for _ in range(2):
        plant = car(Disturbance(mode=mode))
        plant.reset(0, np.array([0.0, 0.0, 0.3, 4.0, 0.05]))
        runs.append(drive(plant, [0.4, 0.1], 4.0))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("u", [[0.3, 0.0], [0.0, 0.02]], ids=["straight", "turning"])
def test_on_a_moving_road_the_car_gains_the_papers_drift(u):
    """Open loop over 10 s: the car's gap to the kinematic plant with the same δ(t) is within 0.2 m
    of its gap without δ (δ_θ turns the heading, so the reference is the kinematic plant, not ∫δ)."""
    gaps = []
    for on in (False, True):
        d = Disturbance(enabled=on, mode="road", phase=(0.3, -0.2, 0.5))
        mj, kin = car(d), KinematicPlant(P, d)
        x0 = np.array([0.0, 0.0, 0.0, 3.0, 0.0])
        mj.reset(0, x0)
        kin.reset(0, x0)
        a, b = drive(mj, u, 10.0), drive(kin, u, 10.0)
        gaps.append(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]).max())
        if on:  # the drift is metres, so a car that ignored the road could not pass
            calm = KinematicPlant(P, CALM)
            calm.reset(0, x0)
            assert np.hypot(*(b[-1, :2] - drive(calm, u, 10.0)[-1, :2])) > 1.0
    assert abs(gaps[1] - gaps[0]) < 0.2


def test_on_a_moving_road_speed_is_relative_to_the_road_and_the_car_starts_at_rest_on_it():
    d = Disturbance(mode="road", amplitude=(1.0, 1.0, 0.3), phase=(math.pi / 2, 0.0, 0.0))
    plant = car(d)
    x = plant.reset(0, np.array([0.0, 0.0, 0.0, 0.0, 0.0]))
    assert x[3] == pytest.approx(0.0, abs=1e-9)
    velocity = plant.physics.bound("qvel")[0, plant.geometry.dof_adr : plant.geometry.dof_adr + 2]
    np.testing.assert_allclose(velocity[:2], d.components(0.0)[:2], atol=1e-9)  # moving with the road


def test_the_road_needs_slipping_tyres_and_the_gusts_still_work_on_contact_tyres():
    with pytest.raises(UsageError, match="needs plant.tyres = 'magic-formula'"):
        MujocoCarPlant(P, Disturbance(mode="road"), MujocoCarOptions(tyres="contact"))
    MujocoCarPlant(P, Disturbance(mode="velocity"), MujocoCarOptions(tyres="contact"))


@pytest.mark.parametrize(
    ("mode", "tyres"),
    [
        ("road", "magic-formula"),
        ("velocity", "magic-formula"),
        ("force", "magic-formula"),
        ("velocity", "contact"),
        ("force", "contact"),
    ],
)  # road mode on contact tyres is refused (above)
def test_someone_elses_car_runs_under_every_disturbance_mode(mode, tyres):
    amplitude = (300.0, 300.0, 100.0) if mode == "force" else (0.5, 0.5, 0.1)
    plant = MujocoCarPlant(
        P, Disturbance(mode=mode, amplitude=amplitude), MujocoCarOptions(xml=str(OTHER_CAR), tyres=tyres)
    )
    plant.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
    states = drive(plant, [0.2, 0.05], 4.0)
    assert np.isfinite(states).all() and 2.5 < states[-1, 3] < 4.5
    assert len(plant.geometry.wheels.bodies) == 4


def test_a_rollout_of_the_plants_own_physics_is_the_plant():
    plant = car(Disturbance(mode="road"))
    plant.reset(0, np.array([0.0, 0.0, 0.2, 4.0, 0.05]))
    drive(plant, [0.2, 0.1], 1.0)  # a state with tyre deflections, set-points and time of its own
    rng = np.random.default_rng(0)
    controls = rng.uniform(P.u_min, P.u_max, size=(15, 4, 2))
    sim = plant.simulator(4, 1)
    predicted = sim.rollout(controls)
    single = sim.rollout(controls[:, 1:2])  # the one-copy path gives the same as copy 1 of many
    np.testing.assert_array_equal(single[:, 0], predicted[:, 1])
    for k in range(15):
        actual = plant.step(controls[k, 2])
        np.testing.assert_allclose(predicted[k, 2], actual, rtol=0, atol=1e-9)
