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
    """One instant, at the plant's own slip: the evaluation of the curve. The slip itself, recomputed
    from MuJoCo's body velocities over a manoeuvre, is checked in test_tyre_kinematics.py."""
    plant = car()
    plant.reset(0, np.array([0.0, 0.0, 0.0, 6.0, 0.15]))
    drive(plant, [0.3, 0.0], 1.5)  # turning and accelerating: combined slip at every wheel
    physics, sigma = plant.physics, plant.tyres.relaxation
    kin = physics.slip_kinematics(physics.time)
    load = physics.load[0].copy()
    wrench = physics._tyre_wrench(physics.time)[0]  # advances the deflections by one substep
    kappa, alpha = physics.deflection[0, :, 0] / sigma, np.arctan(physics.deflection[0, :, 1] / sigma)
    assert np.abs(alpha).max() > 1e-3 and np.abs(kappa).max() > 1e-4 and (load > 1000).all()
    data = plant.physics.batch.get_data(0)
    axes = data.xmat[plant.geometry.chassis].reshape(3, 3)
    for w in range(len(load)):
        # a tyre left of the chassis is the library's mirrored: α and F_y change sign
        body = plant.geometry.wheels.bodies[w]
        m = -1.0 if (data.xpos[body] - data.xpos[plant.geometry.chassis]) @ axes[:, 1] > 0 else 1.0
        fx0 = tm.formula_longitudinal(kappa[w], 0.0, load[w], plant.tyres.params)
        fy0, mu_y = tm.formula_lateral(m * alpha[w], 0.0, load[w], plant.tyres.params)
        fx = tm.formula_longitudinal_comb(kappa[w], m * alpha[w], fx0, plant.tyres.params)
        fy = m * tm.formula_lateral_comb(kappa[w], m * alpha[w], 0.0, mu_y, load[w], fy0, plant.tyres.params)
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
    acceleration. The car with a differential must be too, and its body slip angle at 0.2 g must be
    the model's; a locked rear axle scrubs and understeers, and must fail the same checks.

    Measured (differential | locked): the steer the radius needs is 0.05–0.19% | 5.3–12% off the
    model's at 0.04–0.49 g; the understeer gradient 8.1e-5 | 1.6e-3 rad/(m/s²) (the model's is 0);
    the body slip at 0.2 g 0.2% | 1.7% off. The bounds below are ≈ 5× the differential's error and
    below the locked axle's."""
    plant = car()
    p = single_track(plant)
    speeds = np.array([3.0, 6.0, 9.0, 11.0])
    # the car is steered by 0.1: the steer its radius would need without slip vs what it got
    st_radius = np.array([single_track_steady(p, 0.1, v)[0] for v in speeds])
    st_needed = np.arctan(plant.geometry.wheelbase / st_radius)
    st_gradient = np.polyfit(speeds**2 / st_radius, 0.1 - st_needed, 1)[0]
    gradients, errors = {}, {}
    for drive_mode in ("differential", "locked"):
        plant = car(drive=drive_mode)
        points = []
        for v in speeds:
            plant.reset(0, np.array([0.0, 0.0, 0.0, v, 0.1]))
            states = drive(plant, [0.0, 0.0], 12.0)
            radius = fit_circle(states[-80:, :2])
            points.append((v * v / radius, math.atan(plant.geometry.wheelbase / radius)))  # (a_y, steer for R)
        a_y, steer_needed = np.array(points).T
        assert a_y.max() > 0.38 * G
        errors[drive_mode] = np.abs(steer_needed / st_needed - 1).max()
        gradients[drive_mode] = np.polyfit(a_y, 0.1 - steer_needed, 1)[0]  # rad per m/s²: understeer gradient
    assert errors["differential"] < 0.01  # measured 0.0019; the locked axle 0.12
    assert abs(gradients["differential"] - st_gradient) < 4e-4  # measured 8.1e-5; the locked axle 1.6e-3
    assert errors["locked"] > 0.04 and gradients["locked"] > gradients["differential"] + 1e-3  # it understeers

    plant = car()
    plant.reset(0, np.array([0.0, 0.0, 0.0, 7.0, 0.1]))  # ≈ 0.2 g
    drive(plant, [0.0, 0.0], 12.0)
    velocity, _ = com_motion(plant)
    beta = math.atan2(velocity[1], velocity[0])
    _, beta_st = single_track_steady(p, 0.1, 7.0)
    assert beta == pytest.approx(beta_st, rel=0.01)  # measured −0.2% (0.0412 rad); the locked axle +1.7%


@pytest.mark.parametrize("friction", [1.0, 0.5])
def test_the_highest_steady_lateral_acceleration_is_mu_g(friction):
    plant = car(params=VehicleParams(a_max=20.0), friction=friction)
    mu = parameters_vehicle2().tire.p_dy1 * friction  # the library's tyre × λ_μ, not the plant's own number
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
    # measured 1.063 μg (dry) and 1.052 μg (wet): the tyre's peak μ_y·F_z, a little over as the car
    # lets go (|v|·ψ̇ overstates a_y once the slip angle grows); a tyre 10% off in friction fails
    assert 1.0 <= holding.max() / (mu * G) <= 1.10


def test_braking_and_acceleration_are_limited_by_mu():
    """Rear-wheel drive, braking on the driven wheels too. On a dry road the commanded ±2 m/s² is
    reached (measured −2.009 and +1.965 m/s²). On ice (μ scale 0.1) it is not: the car's traction
    control and ABS hold the rear tyres near their peak slip, so the car gets the rear axle's peak
    force only, measured −0.599 m/s² braking and +0.556 m/s² driving (0.52 and 0.48 μ_x·g: the rear
    axle's half of the car's weight at the tyre's peak F_x/F_z = μ_x, the front wheels' bearing drag
    added to braking; test_car_physics.py has the slip). Bounds: the measured value ± 7% (a tyre 10%
    off in friction fails), and never above the rear axle's share (0.55) of μ_x·g."""
    ice = {-2.0: -0.599, 2.0: 0.556}  # measured (m/s²)
    for friction in (0.1, 1.0):
        plant = car(friction=friction)
        mu_x = parameters_vehicle2().tire.p_dx1 * friction  # the library's tyre × λ_μ
        for a, v0 in ((-2.0, 8.0), (2.0, 1.0)):
            plant.reset(0, np.array([0.0, 0.0, 0.0, v0, 0.0]))
            states = drive(plant, [a, 0.0], 1.5)
            achieved = (states[-1, 3] - states[5, 3]) / (len(states) - 6) / P.dt
            if friction < 1.0:
                assert achieved == pytest.approx(ice[a], rel=0.07)
                assert abs(achieved) <= 0.55 * mu_x * G
            else:
                assert achieved == pytest.approx(a, rel=0.03)  # measured 0.4% and 1.7% off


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
    d = Disturbance(mode="velocity", phase=(0.3, -0.4, 0.2))
    plant = MujocoCarPlant(P, d, MujocoCarOptions(tyres="contact"))
    plant.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
    for _ in range(3):
        plant.step(np.zeros(2))
        # the last substep's chassis force is the one that gives a free body the drift: M·dδ_xy/dt
        t = plant.time - plant.physics.h
        expected = plant.mass * d.components_rate(t)[:2]
        np.testing.assert_allclose(plant.record()["gust"][:2], expected, rtol=1e-9)
        assert np.abs(expected).min() > 100.0  # hundreds of newtons: a real push


def _other_car_runs(mode, tyres, amplitude):
    """The other car's (disturbed, undisturbed) runs: 4 s from 3 m/s, speeding up and steering in."""
    runs = []
    for on in (True, False):
        d = Disturbance(enabled=on, mode=mode, amplitude=amplitude)
        plant = MujocoCarPlant(P, d, MujocoCarOptions(xml=str(OTHER_CAR), tyres=tyres))
        assert len(plant.geometry.wheels.bodies) == 4
        plant.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
        runs.append(drive(plant, [0.2, 0.05], 4.0))
    return runs


# the largest distance (m) between the other car's gusted and calm rear axles over the 4 s, measured:
# the tyres take up most of the gust (a free body would drift 0.8 m in velocity mode, 2 m in force
# mode). Bounds: measured ± 30%; with the gust off the gap is 0.
GUST_GAP = {
    ("velocity", "magic-formula"): 0.0237,
    ("force", "magic-formula"): 0.0473,
    ("velocity", "contact"): 0.1127,
    ("force", "contact"): 0.1200,
}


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
    """Each mode moves the car against the same run without δ. On a moving road the car rolls with
    it: its displacement is the kinematic plant's under the same δ (2.4 m and 0.28 rad at the end),
    measured within 0.051 m and 0.0015 rad over the run; bounds 0.15 m and 0.005 rad. A gust moves it by a few cm
    (GUST_GAP). The commanded speed, 3.8 m/s at the end, is held within 0.1 m/s (measured 0.023)."""
    amplitude = (300.0, 300.0, 100.0) if mode == "force" else (0.5, 0.5, 0.1)
    disturbed, calm = _other_car_runs(mode, tyres, amplitude)
    assert np.isfinite(disturbed).all()
    assert abs(disturbed[-1, 3] - 3.8) < 0.1 and abs(calm[-1, 3] - 3.8) < 0.1
    effect = disturbed[:, :3] - calm[:, :3]
    if mode == "road":
        kinematic = []
        for on in (True, False):
            k = KinematicPlant(P, Disturbance(enabled=on, mode=mode, amplitude=amplitude))
            k.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.0]))
            kinematic.append(drive(k, [0.2, 0.05], 4.0)[:, :3])
        expected = kinematic[0] - kinematic[1]
        assert np.hypot(*expected[-1, :2]) > 2.0  # metres of drift: a car that ignored the road fails
        assert np.hypot(*(effect[:, :2] - expected[:, :2]).T).max() < 0.15
        assert np.abs(effect[:, 2] - expected[:, 2]).max() < 0.005
    else:
        gap = np.hypot(effect[:, 0], effect[:, 1]).max()
        assert gap == pytest.approx(GUST_GAP[mode, tyres], rel=0.3)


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


@pytest.mark.parametrize(("timestep", "bound"), [(0.01, 0.03), (0.025, 0.08)])
def test_coarse_planning_copies_stay_near_the_plant_over_the_horizon(timestep, bound):
    """mujoco-mppi's planning copies at a coarser physics step (the plant steps at 5 ms): over a
    1 s horizon (20 periods) of cornering on the wet road with the road moving, their rear axle
    stays within ``bound`` of the plant's, and they stay stable (the tyre relaxation included)."""
    plant = car(Disturbance(mode="road"), friction=0.5)
    plant.reset(0, np.array([0.0, 0.0, 0.0, 7.0, 0.0]))
    rng = np.random.default_rng(1)
    fine, coarse = plant.simulator(1, 1), plant.simulator(1, 1, timestep)
    gaps = []
    for _ in range(4):
        drive(plant, [0.0, rng.uniform(-0.3, 0.3)], 0.5)
        controls = np.column_stack((rng.uniform(-1, 1, 20), 0.3 * np.sin(np.arange(20) / 3 + rng.uniform(0, 6))))
        truth, copy = fine.rollout(controls[:, None]), coarse.rollout(controls[:, None])
        assert np.isfinite(copy).all()
        gaps.append(np.hypot(*(copy[:, 0, :2] - truth[:, 0, :2]).T).max())
    assert 0 < max(gaps) < bound, gaps
    with pytest.raises(UsageError, match="does not divide"):
        plant.simulator(1, 1, 0.03)
