"""The MuJoCo car plant: an MJCF multibody car driven through its steering and drive servos and
pushed by δ(t) as a chassis wrench.

Control ``u = [a, ω]`` is turned into servo set-points within each physics substep: the commanded
speed integrates a (|a| ≤ a_max) and the commanded bicycle steering angle integrates ω
(|ω| ≤ ω_max) within δ_max and the wheels' steering limits. The steering set-point is split into
left/right wheel angles by Ackermann geometry; the drive set-point is a wheel speed v/r.

The state ``[x, y, θ, v, δ]`` is read after ``mj_forward``: the ``rear_axle`` site's position, the
chassis yaw (continuous, not wrapped), the site's forward speed in the chassis frame, and the
bicycle-equivalent of the measured steering joint angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS
from mjx_vehicle.plants.base import Plant
from mjx_vehicle.plants.mjcf import build_spec, inspect_car, resolve_xml


def yaw_of(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def quat_from_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])


@dataclass(frozen=True)
class MujocoCarOptions:
    """``[plant]`` keys of the MJCF car: its file and variants built with ``mujoco.MjSpec``.

    Attributes:
        xml: an MJCF file that follows models/xml/README.md; "" is the default car (models/xml/car.xml).
        mass_scale: multiplies every mass and inertia.
        friction: tyre–ground sliding friction (0: as in the file).
        wheelbase: moves the steered axle to this distance (m) (0: as in the file).
        steer_kp: stiffness of the steering servos (N·m/rad) (0: as in the file).
    """

    xml: str = ""
    mass_scale: float = 1.0
    friction: float = 0.0
    wheelbase: float = 0.0
    steer_kp: float = 0.0

    def __post_init__(self):
        if not self.mass_scale > 0:
            raise UsageError(f"plant.mass_scale must be > 0, got {self.mass_scale}")
        for key in ("friction", "wheelbase", "steer_kp"):
            if getattr(self, key) < 0:
                raise UsageError(f"plant.{key} must be ≥ 0 (0 keeps the file's value), got {getattr(self, key)}")


@PLANTS.register(
    "mujoco-car",
    "MuJoCo multibody car (models/xml/car.xml or --plant-xml), δ(t) as a chassis wrench",
    options=MujocoCarOptions,
)
class MujocoCarPlant(Plant):
    """A car from an MJCF file that follows the naming contract (``models/xml/README.md``).

    Args:
        params: control limits and period (the control period must be a whole number of physics steps).
        disturbance: δ(t); ``velocity`` mode applies the wrench that gives a free body exactly the drift
            δ(t) (F = M·dδ_xy/dt, τ_z = I_zz·dδ_θ/dt about the car's centre of mass), ``force`` mode reads
            the amplitudes as N, N, N·m.
        options: the car's file and variant keys.
    """

    def __init__(self, params: VehicleParams, disturbance: Disturbance, options: MujocoCarOptions | None = None):
        options = options or MujocoCarOptions()
        self.params = params
        self.disturbance = disturbance
        self.options = options
        self.xml = resolve_xml(options.xml)
        self.model = build_spec(options).compile()
        self.geometry = inspect_car(self.model, params.dt, str(self.xml))
        self.data = mujoco.MjData(self.model)
        g = self.geometry
        self.h = self.model.opt.timestep
        self.delta_limit = g.steer_limit(params.delta_max)
        self.mass = float(self.model.body_subtreemass[g.chassis])
        self._velocity_mode = disturbance.mode == "velocity"
        self._drift_on = disturbance.enabled
        self._steer_qpos = np.array([self.model.jnt_qposadr[j] for j in g.steer_joints])
        self._drive_dof = np.array([self.model.jnt_dofadr[j] for j in g.drive_joints])
        self._steer_act = np.array(g.steer_actuators)
        self._drive_act = np.array(g.drive_actuators)
        self._subtree = [b for b in range(self.model.nbody) if self._in_subtree(b, g.chassis)]
        self._site_offset = (
            tuple(self.model.site_pos[g.rear_axle][:2])
            if self.model.site_bodyid[g.rear_axle] == g.chassis
            else (0.0, 0.0)
        )
        self._time = 0.0
        self._yaw = 0.0
        self.yaw_inertia = 0.0
        self.speed_cmd = 0.0
        self.steer_cmd = 0.0

    def _in_subtree(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = int(self.model.body_parentid[body])
        return False

    @property
    def renderable(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return self.model, self.data

    @property
    def time(self) -> float:
        return self._time

    def _composite_yaw_inertia(self) -> float:
        """I_zz of the whole car about the vertical through its centre of mass (current pose)."""
        d = self.data
        com = d.subtree_com[self.geometry.chassis]
        total = 0.0
        for b in self._subtree:
            R = d.ximat[b].reshape(3, 3)
            inertia_world = R @ np.diag(self.model.body_inertia[b]) @ R.T
            r = d.xipos[b] - com
            total += inertia_world[2, 2] + self.model.body_mass[b] * (r[0] ** 2 + r[1] ** 2)
        return float(total)

    def reset(self, seed: int, state: np.ndarray) -> np.ndarray:
        """Place the car at ``state`` (rear axle at (x, y), yaw θ, speed v, steering δ), rolling.

        The plant is deterministic; ``seed`` is accepted for the shared protocol.
        """
        m, d, g = self.model, self.data, self.geometry
        x, y, yaw, v, delta = (float(s) for s in state)
        mujoco.mj_resetData(m, d)
        delta = max(-self.delta_limit, min(self.delta_limit, delta))
        c, s = math.cos(yaw), math.sin(yaw)
        ox, oy = self._site_offset  # rear_axle in the chassis frame: place the *site* at (x, y)
        d.qpos[g.qpos_adr : g.qpos_adr + 3] = [x - (c * ox - s * oy), y - (s * ox + c * oy), m.qpos0[g.qpos_adr + 2]]
        d.qpos[g.qpos_adr + 3 : g.qpos_adr + 7] = quat_from_yaw(yaw)
        d.qpos[self._steer_qpos] = g.wheel_angles(delta)
        yaw_rate = v * math.tan(delta) / g.wheelbase
        # chassis-origin velocity = site velocity − ω × (site − origin), for a car turning at yaw_rate
        d.qvel[g.dof_adr : g.dof_adr + 3] = [
            v * c + yaw_rate * (s * ox + c * oy),
            v * s - yaw_rate * (c * ox - s * oy),
            0.0,
        ]
        d.qvel[g.dof_adr + 5] = yaw_rate  # body-frame z = world z (level)
        d.qvel[self._drive_dof] = v / g.wheel_radius
        self.speed_cmd, self.steer_cmd = v, delta
        self._apply_setpoints()
        self._time = 0.0
        self._yaw = yaw
        mujoco.mj_forward(m, d)
        self.yaw_inertia = self._composite_yaw_inertia()
        return self._read_state()

    def _apply_setpoints(self) -> None:
        d, g = self.data, self.geometry
        d.ctrl[self._steer_act] = g.wheel_angles(self.steer_cmd)
        d.ctrl[self._drive_act] = self.speed_cmd / g.wheel_radius

    def wrench(self, t: float) -> np.ndarray:
        """The chassis wrench ``[6]`` (world frame, force then torque at the chassis CoM) at time t."""
        out = np.zeros(6)
        if not self._drift_on:
            return out
        if self._velocity_mode:
            rate = self.disturbance.components_rate(t)
            force = np.array([self.mass * rate[0], self.mass * rate[1], 0.0])
            torque_z = self.yaw_inertia * rate[2]
        else:
            c = self.disturbance.components(t)
            force, torque_z = np.array([c[0], c[1], 0.0]), c[2]
        d, chassis = self.data, self.geometry.chassis
        # xfrc_applied acts at the chassis CoM; cancel the moment of F about the car's CoM so that
        # the net moment is the intended pure yaw torque.
        lever = d.xipos[chassis] - d.subtree_com[chassis]
        out[:3] = force
        out[3:] = np.array([0.0, 0.0, torque_z]) - np.cross(lever, force)
        return out

    def step(self, u: np.ndarray) -> np.ndarray:
        a, omega = np.clip(np.asarray(u, dtype=float), self.params.u_min, self.params.u_max)
        m, d, chassis, h = self.model, self.data, self.geometry.chassis, self.h
        for _ in range(self.geometry.substeps):
            self.speed_cmd += a * h
            self.steer_cmd = max(-self.delta_limit, min(self.delta_limit, self.steer_cmd + omega * h))
            self._apply_setpoints()
            d.xfrc_applied[chassis] = self.wrench(self._time)
            mujoco.mj_step(m, d)
            self._time += h
        mujoco.mj_forward(m, d)  # positions and sensors now describe the state after the step
        return self._read_state()

    def _read_state(self) -> np.ndarray:
        m, d, g = self.model, self.data, self.geometry
        R = d.site_xmat[g.rear_axle].reshape(3, 3)
        yaw = yaw_of(R)
        self._yaw += math.remainder(yaw - self._yaw, 2.0 * math.pi)  # continuous, as on the kinematic plant
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, g.rear_axle, vel, 1)
        pos = d.site_xpos[g.rear_axle]
        delta = g.bicycle_angle(d.qpos[self._steer_qpos])
        return np.array([pos[0], pos[1], self._yaw, vel[3], delta])  # vel = [rotation, translation], local

    def record(self) -> dict[str, np.ndarray]:
        """What a video needs to redraw this instant: the full ``qpos``."""
        return {"qpos": self.data.qpos.copy()}
