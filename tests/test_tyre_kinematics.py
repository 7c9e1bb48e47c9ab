"""The Magic Formula car's tyre forces over a manoeuvre, checked at every physics substep against
slip recomputed here from MuJoCo's own body velocities, not from the plant's arithmetic.

For each wheel and substep: the wheel centre's velocity (``mj_objectVelocity`` on the tyre geom),
its heading (the spin axis from the wheel body's ``xmat``, forward = axis × ẑ, oriented along the
chassis), its spin (the hinge's ``qvel`` about that axis plus the knuckle's or chassis's angular
velocity), and the contact point below the centre give the rolling velocity V_cx and the slip
velocity (V_sx, V_sy) of the tyre's material point at the contact. The tyre deflections follow the
relaxation ODE of car_physics.py, u̇ = V_s − |V_cx| u / σ, solved exactly over each substep with V
held; κ = u_x / σ, tan α = u_y / σ. The forces must then be CommonRoad's
``vehiclemodels.utils.tire_model`` chain at those (κ, α) and the wheel's touch-sensor load, applied
at the contact point, a left wheel's tyre the library's mirrored (F_y(κ, α) = −F_y^lib(κ, −α),
F_x(κ, α) = F_x^lib(κ, −α), the wheel found left of the chassis here) — so wrong slip kinematics,
a wrong relaxation, a wrong tyre curve or an unmirrored left tyre fail here, not only a wrong
evaluation of the curve."""

import math

import mujoco
import numpy as np
import pytest
import vehiclemodels.utils.tire_model as tm

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.plants.mjcf import LOAD_SENSOR
from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant

P = VehicleParams()
UP = np.array([0.0, 0.0, 1.0])

# (seconds, [a, ω]): steer in while speeding up, hold the turn, then brake hard while steering out —
# driving and braking slip on the rear axle, cornering slip everywhere, load transfer both ways.
MANOEUVRE = ((0.6, [1.0, 0.35]), (1.0, [0.0, 0.0]), (0.8, [-2.0, -0.3]))


class Wheel:
    """One wheel, found in the compiled model by its own ids (the plant's wheel order)."""

    def __init__(self, model: mujoco.MjModel, body: int, chassis: int):
        self.body = body
        self.parent = int(model.body_parentid[body])
        hinges = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body]
        assert len(hinges) == 1 and model.jnt_type[hinges[0]] == mujoco.mjtJoint.mjJNT_HINGE
        self.joint = hinges[0]
        self.dof = int(model.jnt_dofadr[self.joint])
        self.local_axis = np.array(model.jnt_axis[self.joint])
        self.geom = next(
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] == body and model.geom_contype[g] | model.geom_conaffinity[g]
        )
        self.radius = float(model.geom_size[self.geom, 0])
        touch = [
            s
            for s in range(model.nsensor)
            if model.sensor_type[s] == mujoco.mjtSensor.mjSENS_TOUCH
            and model.site_bodyid[model.sensor_objid[s]] == body
            and mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, s).startswith(LOAD_SENSOR)
        ]
        assert len(touch) == 1
        self.sensor_adr = int(model.sensor_adr[touch[0]])
        self.chassis = chassis
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # the reference pose: which side of the chassis the wheel is on
        self.left = (data.xpos[body] - data.xpos[chassis]) @ data.xmat[chassis].reshape(3, 3)[:, 1] > 0

    def kinematics(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict:
        """Contact point, wheel frame and the road-relative velocities, from MuJoCo's API."""
        R = data.xmat[self.body].reshape(3, 3)
        axis = R @ self.local_axis  # the spin axis in the world
        forward = np.cross(axis, UP)
        forward /= np.linalg.norm(forward)
        if forward @ data.xmat[self.chassis].reshape(3, 3)[:, 0] < 0:
            forward = -forward
        left = np.cross(UP, forward)
        down = -(UP - (UP @ axis) * axis)
        down /= np.linalg.norm(down)
        centre = data.geom_xpos[self.geom].copy()
        contact = centre + self.radius * down
        v = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM, self.geom, v, 0)
        centre_velocity = v[3:].copy()
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, self.parent, v, 0)
        omega = v[:3] + data.qvel[self.dof] * axis  # the carrier's rotation plus the spin from qvel
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, self.body, v, 0)
        assert np.allclose(omega, v[:3], rtol=0, atol=1e-9)  # MuJoCo agrees: the wheel's own ω
        material = centre_velocity + np.cross(omega, contact - centre)  # road at rest
        return {
            "contact": contact,
            "forward": forward,
            "left": left,
            "vcx": centre_velocity @ forward,
            "vsx": material @ forward,
            "vsy": material @ left,
            "load": float(data.sensordata[self.sensor_adr]),
            "com": data.xipos[self.body].copy(),
            "on_left": self.left,
        }


def library_forces(kappa, alpha, load, tyre, left=False):
    """CommonRoad's combined-slip chain (vehicle_dynamics_mb's order) at zero camber; on a ``left``
    wheel mirrored (α and F_y negated: the tyre turned round to face the other way)."""
    mirror = -1.0 if left else 1.0
    alpha = mirror * alpha
    fx0 = tm.formula_longitudinal(kappa, 0.0, load, tyre)
    fy0, mu_y = tm.formula_lateral(alpha, 0.0, load, tyre)
    return (
        tm.formula_longitudinal_comb(kappa, alpha, fx0, tyre),
        mirror * tm.formula_lateral_comb(kappa, alpha, 0.0, mu_y, load, fy0, tyre),
    )


def record_manoeuvre(plant):
    """Drive MANOEUVRE, recording at every substep what MuJoCo says (before the plant's tyre step)
    and what the plant computed and applied."""
    physics = plant.physics
    model = physics.batch.get_model(0)
    wheels = [Wheel(model, int(b), plant.geometry.chassis) for b in plant.geometry.wheels.bodies]
    rows = []
    tyre_step = physics._tyre_wrench

    def observed(t):
        data = physics.batch.get_data(0)  # a copy, its derived fields those of the last step (stage VEL)
        mine = [w.kinematics(model, data) for w in wheels]
        theirs = physics.slip_kinematics(t)
        wrench = tyre_step(t)
        rows.append(
            {
                "mine": mine,
                "theirs": {k: np.array(v[0]) for k, v in theirs.items()},
                "wrench": np.array(wrench[0]),
                "slip": np.array(physics.tyre_slip[0]),
                "load": np.array(physics.load[0]),
            }
        )
        return wrench

    physics._tyre_wrench = observed
    applied = []
    for seconds, u in MANOEUVRE:
        for _ in range(round(seconds / P.dt)):
            plant.step(np.asarray(u, dtype=float))
            # what MuJoCo was handed on the last substep is what the plant computed
            applied.append(
                (np.array(physics.bound("xfrc_applied")[0, plant.geometry.wheels.bodies]), rows[-1]["wrench"])
            )
    return rows, applied


@pytest.fixture(scope="module")
def manoeuvre():
    plant = MujocoCarPlant(P, Disturbance(enabled=False), MujocoCarOptions(tyres="magic-formula"))
    plant.reset(0, np.array([0.0, 0.0, 0.0, 6.0, 0.0]))
    rows, applied = record_manoeuvre(plant)
    return plant, rows, applied


def test_the_plants_slip_velocities_are_mujocos_body_velocities(manoeuvre):
    _, rows, _ = manoeuvre
    for key in ("vcx", "vsx", "vsy"):
        mine = np.array([[w[key] for w in r["mine"]] for r in rows])
        theirs = np.array([r["theirs"][key] for r in rows])
        np.testing.assert_allclose(theirs, mine, rtol=0, atol=1e-9, err_msg=key)
    contact = np.array([[w["contact"] for w in r["mine"]] for r in rows])
    np.testing.assert_allclose(np.array([r["theirs"]["contact"] for r in rows]), contact, rtol=0, atol=1e-9)


def relaxed_slip(rows, sigma, h):
    """(κ, α) ``[N, W]`` of the relaxation ODE driven by the recomputed slip velocities, from zero
    deflection at reset, each substep solved exactly with the velocities held."""
    u = np.zeros((len(rows[0]["mine"]), 2))
    out = np.empty((len(rows), *u.shape))
    for n, r in enumerate(rows):
        for w, k in enumerate(r["mine"]):
            speed = abs(k["vcx"])
            assert speed > 1.0  # no low-speed damping anywhere in this manoeuvre
            decay = math.exp(-speed * h / sigma)
            u[w] = u[w] * decay + np.array([k["vsx"], k["vsy"]]) * sigma / speed * (1.0 - decay)
        out[n, :, 0], out[n, :, 1] = u[:, 0] / sigma, np.arctan(u[:, 1] / sigma)
    return out


def test_the_tyre_forces_over_a_manoeuvre_are_commonroads_at_the_recomputed_slip(manoeuvre):
    plant, rows, applied = manoeuvre
    sigma, h = plant.tyres.relaxation, plant.physics.h
    slip = relaxed_slip(rows, sigma, h)
    # the slip the plant used is the one recomputed here
    np.testing.assert_allclose(np.array([r["slip"] for r in rows]), slip, rtol=0, atol=1e-9)
    # the manoeuvre reaches combined slip: driving and braking, cornering, load transfer
    kappa, alpha = slip[..., 0], slip[..., 1]
    loads = np.array([[w["load"] for w in r["mine"]] for r in rows])
    np.testing.assert_array_equal(np.array([r["load"] for r in rows]), loads)  # the touch sensors
    assert kappa.min() < -0.005 and kappa.max() > 0.005 and np.abs(alpha).max() > 0.02
    # the car is placed at rest on its wheels: every wheel is loaded from the first substep
    loaded = loads > 0
    assert loaded.all() and loads.min() > 1500
    assert loads.max() / loads.min() > 1.5
    # the relaxed slip follows the instantaneous one (time constant σ/V ≈ 0.07 s): in the held turn
    instant = np.array(
        [[[w["vsx"] / abs(w["vcx"]), math.atan(w["vsy"] / abs(w["vcx"]))] for w in r["mine"]] for r in rows]
    )
    held = slice(round(1.2 / h), round(1.6 / h))
    assert np.abs(slip[held] - instant[held]).max() < 0.02 * np.abs(instant[held, :, 1]).max()  # measured 0.003×
    tyre = plant.tyres.params
    assert plant.tyres.mu == 1.0  # dry road: the library's own coefficients, no scaling
    for n, r in enumerate(rows):
        force = r["wrench"][:, :3]
        for w, k in enumerate(r["mine"]):
            if k["load"] <= 0:  # an airborne wheel pushes nothing (the library would divide by 0)
                np.testing.assert_array_equal(r["wrench"][w], 0.0)
                continue
            fx, fy = library_forces(kappa[n, w], alpha[n, w], k["load"], tyre, left=k["on_left"])
            assert force[w] @ k["forward"] == pytest.approx(fx, rel=1e-9, abs=1e-6)
            assert force[w] @ k["left"] == pytest.approx(fy, rel=1e-9, abs=1e-6)
            assert force[w, 2] == pytest.approx(0.0, abs=1e-9)
            # applied at the contact point: the wrench's moment about the wheel's CoM
            np.testing.assert_allclose(r["wrench"][w, 3:], np.cross(k["contact"] - k["com"], force[w]), atol=1e-6)
    for given, computed in applied:
        np.testing.assert_array_equal(given, computed)
