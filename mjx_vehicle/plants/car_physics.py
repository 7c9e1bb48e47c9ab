"""K copies of an MJCF car stepped together (``mujoco.batch.Batch``): servo set-points, the
disturbance and the tyre forces applied at every physics substep, vectorised over copies and wheels.

The ``mujoco-car`` plant is one copy; ``mujoco-mppi`` rolls out K copies started from the plant's
own state (:meth:`CarPhysics.snapshot` / :meth:`CarPhysics.restore`), so the controller's model and
the plant are the same code on the same numbers.

Each substep: MuJoCo's position and velocity stages are current (``step(stage=VEL)``, as
``mj_step1``); the set-points, the chassis wrench (gust modes) and the tyre forces are written;
the next ``step`` solves the contacts and integrates (as ``mj_step2``). The wheels' normal loads are
the touch sensors of that solve, so the tyre forces use the loads of the previous substep (5 ms).

Magic Formula tyres (``mjx_vehicle.tyres``, CommonRoad's formulas): for each wheel, from MuJoCo's
own kinematics — the wheel centre c, its spin axis a, and the contact point p = c + R·ê_down below
it on the flat ground (normal ẑ) — the velocities of the centre and of the tyre's material point at
p (the latter includes the spin), both relative to the road, give the slip velocity V_s and the
rolling velocity V_c in the wheel frame (x = a × ẑ forward, y = ẑ × x left). Slip enters through
a relaxation length σ (Pacejka's transient tyre): the deflections u, v obey
u̇ = V_sx − |V_cx| u / σ, v̇ = V_sy − |V_cx| v / σ, and κ = u/σ, tan α = v/σ — no division by a
speed anywhere, and a parked car is held by the tyre's stiffness instead of creeping. Below
``low_speed`` a damping of the slip velocity fades in (Pacejka's low-speed damping) so that the
undamped tyre spring does not ring at standstill. The force (F_x, F_y) acts at p on the wheel body.
A tyre left of the chassis is the mirror image of one on the right (α and F_y change sign), so the
curve's asymmetric terms cancel across the car and a car steered straight runs straight.

Road mode: the road moves with the velocity field w(p, t) = δ_xy(t) + δ_θ(t) ẑ × (p − r), r the
rear axle: slip is taken relative to it, so a car that rolls without slip gains exactly the paper's
drift ẋ = f_nom + δ(t). The state's speed v is the car's speed relative to the road.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.plants.car_contact import UP, TyreContact, TyreModel, _cross, settle
from mjx_vehicle.plants.car_drive import GRAVITY, Drivetrain, SteeringActuator, TractionControl, brake_torque
from mjx_vehicle.plants.car_geometry import CarGeometry
from mjx_vehicle.plants.terrain import Terrain
from mjx_vehicle.tyres import MagicFormula

STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL
MUJOCO_STATE = ("qpos", "qvel", "act", "qacc_warmstart", "ctrl", "qfrc_applied", "xfrc_applied", "time")
"""The batch's own state fields (mjSTATE_INTEGRATION): what a copy needs to continue bit for bit."""
OWN_STATE = ("speed_cmd", "steer_cmd", "steer_act", "yaw", "load", "deflection", "brake_anchor")
"""This class's per-copy state beside MuJoCo's: set-points (the commanded steering and the steering
actuator's output), continuous yaw, wheel loads, tyre deflections, the brakes' anchors."""
BRAKE_BANDWIDTH = 60.0
"""rad/s: the holding brake's spring and damper per wheel, k = I·ω², c = 2·I·ω with I the wheel's
own spin inertia (critically damped on the wheel alone, ω·h ≪ 2 for explicit stepping at 5 ms)."""


class CarPhysics(TyreContact):
    """``nsim`` copies of one car.

    Args:
        model: the compiled MJCF car (with the Magic Formula edits when ``tyres`` is given).
        geometry: what :func:`~mjx_vehicle.plants.car_geometry.inspect_car` read off it.
        vehicle: control limits and period.
        disturbance: the realised δ(t): ``velocity`` / ``force`` modes push the chassis (a gust),
            ``road`` moves the road under the tyres (needs ``tyres``).
        tyres: the Magic Formula tyres, or None for MuJoCo's contact friction.
        differential: drive set-points that follow each driven wheel's own rolling speed in a turn
            (:meth:`CarGeometry.drive_speeds`); False drives every wheel at v/r (a locked axle, which
            scrubs in turns and understeers).
        nsim, nthread: copies, and the threads that step them (0: all CPUs).
        steering: the steering actuator's rate limit and lag (none by default).
        drivetrain: the drive (speed servos, with their traction control on Magic Formula tyres, or
            torque: the model's drive actuators switched off, :func:`torque_drive`), the resistances.
        terrain: the ground when it is a height field (``Terrain.from_model(model)``), else None (a
            level floor at z = 0): the car is placed on it at reset, and the tyres' frames, contact
            points and the road's motion follow its normal. With the Magic Formula tyres the tyre
            itself carries the load there (``radial``): MuJoCo's height-field contact gives a wheel
            0–3 contacts that come and go as it rolls from prism to prism (the load jumps by ±25%),
            so the wheel–floor contacts are excluded (``mjcf.exclude_tyres``) and each tyre is a
            radial spring and damper on the terrain's surface, pushing along its normal at the
            contact point, with the load it computes.
        grip: the road's friction factor by position (``terrain.grip_map``), read at each tyre's
            contact point every substep, or None (uniform).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geometry: CarGeometry,
        vehicle: VehicleParams,
        disturbance: Disturbance,
        tyres: TyreModel | None,
        differential: bool = True,
        nsim: int = 1,
        nthread: int = 1,
        steering: SteeringActuator | None = None,
        drivetrain: Drivetrain | None = None,
        terrain: Terrain | None = None,
        grip: Terrain | None = None,
    ):
        self.model, self.geometry, self.vehicle, self.tyres = model, geometry, vehicle, tyres
        self.terrain, self.grip = terrain, grip
        self.radial = terrain is not None and tyres is not None
        self.steering = steering or SteeringActuator()
        self.drivetrain = drivetrain or Drivetrain()
        self.differential = differential
        self.disturbance = disturbance
        self.nsim = nsim
        self.batch = mjbatch.Batch(model, nsim, nthread=nthread, persistent=True)
        g, w = geometry, geometry.wheels
        self.h = float(model.opt.timestep)
        self.delta_limit = g.steer_limit(vehicle.delta_max)
        self.mass = float(model.body_subtreemass[g.chassis])
        self.drift_on = disturbance.enabled
        self.mode = disturbance.mode
        self.road = self.drift_on and self.mode == "road"
        self.site_body = int(model.site_bodyid[g.rear_axle])
        self.root = w.root
        self._steer_qpos = np.array([model.jnt_qposadr[j] for j in g.steer_joints], dtype=int)
        self._steer_act = np.array(g.steer_actuators, dtype=int)
        self._drive_act = np.array(g.drive_actuators, dtype=int)
        driven = {int(model.jnt_dofadr[j]) for j in g.drive_joints}
        self._driven = np.array([d in driven for d in w.dofs])  # per wheel
        self._subtree = np.array([b for b in range(model.nbody) if model.body_rootid[b] == self.root], dtype=int)
        self.time = self.yaw_inertia = 0.0
        self.speed_cmd = np.zeros(nsim)
        self.steer_cmd = np.zeros(nsim)
        self.steer_act = np.zeros(nsim)
        self.yaw = np.zeros(nsim)
        self.load = np.zeros((nsim, len(w.bodies)))
        self.deflection = np.zeros((nsim, len(w.bodies), 2))
        self.brake_anchor = np.zeros((nsim, len(w.bodies)))
        self._wheel_qpos = np.array([model.jnt_qposadr[j] for j in w.joints], dtype=int)
        held = {g.dof_adr, g.dof_adr + 1, g.dof_adr + 5, *model.jnt_dofadr[list(g.steer_joints)], *w.dofs}
        self._free = np.array([d for d in range(model.nv) if d not in held], dtype=int)  # height, roll, pitch, …
        self._rest = mujoco.MjData(model)
        self._reference(model)
        self._live = {name: self.batch.bind(name) for name in MUJOCO_STATE}
        # what the last substep applied, for videos: tyre force and contact point (world), slip (κ, α)
        self.tyre_force = np.zeros((nsim, len(w.bodies), 3))
        self.tyre_contact = np.zeros((nsim, len(w.bodies), 3))
        self.tyre_slip = np.zeros((nsim, len(w.bodies), 2))
        self._formula = MagicFormula(tyres.params, tyres.mu, w.mirror) if tyres is not None else None
        servo_tc = self.drivetrain.traction and self.drivetrain.mode == "servo" and tyres is not None
        self._traction = TractionControl(self._formula, model, g) if servo_tc else None

    def _reference(self, model: mujoco.MjModel) -> None:
        """What the file's reference pose (qpos0) tells: each wheel's spin inertia (the brakes'
        gains), and the wheels' footprint and the rear axle's height above it, in the car's frame
        (to place the car on a terrain)."""
        g, w = self.geometry, self.geometry.wheels
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        inertia = np.diag(full)[w.dofs]
        self._brake = (inertia * BRAKE_BANDWIDTH**2, 2.0 * inertia * BRAKE_BANDWIDTH)
        R = data.xmat[g.chassis].reshape(3, 3)
        rear = data.site_xpos[g.rear_axle]
        low = data.geom_xpos[w.geoms] - rear
        low[:, 2] -= w.radius
        local = low @ R  # rows: Rᵀ·p
        self._footprint = local[:, :2]
        self._clearance = -float(np.mean(local[:, 2]))
        self._axle_offset = (data.site_xpos[g.rear_axle] - data.xpos[g.chassis]) @ R

    # ------------------------------------------------------------------------------ state

    def bound(self, name: str) -> np.ndarray:
        """A live ``(nsim, ...)`` view of an MjData field (outputs are refreshed after each call)."""
        return self.batch.bind(name)

    def snapshot(self, i: int = 0) -> dict[str, np.ndarray]:
        """Everything copy ``i`` needs to continue exactly: MuJoCo's state and this class's own."""
        snap = {name: np.array(self._live[name][i]) for name in MUJOCO_STATE}
        snap.update({name: np.array(getattr(self, name)[i]) for name in OWN_STATE})
        snap["clock"] = np.array(self.time)
        snap["yaw_inertia"] = np.array(self.yaw_inertia)
        return snap

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        """Put every copy in the state of ``snap`` (from :meth:`snapshot`, here or in another CarPhysics
        of the same car)."""
        for name in MUJOCO_STATE:
            self._live[name][:] = snap[name]
        for name in OWN_STATE:
            getattr(self, name)[:] = snap[name]
        self.time = float(snap["clock"])
        self.yaw_inertia = float(snap["yaw_inertia"])
        self.batch.forward(stage=STAGE_VEL)
        self._update_ground()

    def reset(self, state: np.ndarray, time: float = 0.0) -> None:
        """Place every copy at ``state`` (rear axle at (x, y), yaw θ, speed v relative to the road,
        steering δ), rolling without slip relative to the road, at ``time`` (s), at rest on its wheels
        (:func:`~mjx_vehicle.plants.car_contact.settle`; on a terrain the tyres' own springs,
        compressed by the car's weight)."""
        m, g, w = self.model, self.geometry, self.geometry.wheels
        x, y, yaw, v, delta = (float(s) for s in state)
        self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos, qvel = self._live["qpos"], self._live["qvel"]
        delta = max(-self.delta_limit, min(self.delta_limit, delta))
        c, s = math.cos(yaw), math.sin(yaw)
        a = g.qpos_adr
        if self.terrain is None:
            ox, oy = tuple(m.site_pos[g.rear_axle][:2]) if self.site_body == g.chassis else (0.0, 0.0)
            qpos[:, a : a + 3] = [x - (c * ox - s * oy), y - (s * ox + c * oy), m.qpos0[a + 2]]
            qpos[:, a + 3 : a + 7] = [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]
            normal, heading = UP, np.array([c, s, 0.0])
        else:
            origin, quat, normal, heading = self._on_ground(x, y, yaw)
            qpos[:, a : a + 3], qpos[:, a + 3 : a + 7] = origin, quat
        qpos[:, self._steer_qpos] = g.wheel_angles(delta)
        if not self.radial:  # at rest on MuJoCo's contacts, not just touching them
            rest = self._rest
            rest.qpos[:], rest.ctrl[:] = qpos[0], 0.0
            rest.ctrl[self._steer_act] = g.wheel_angles(delta)
            settle(m, rest, self._free)
            qpos[:] = rest.qpos
        self.batch.forward(stage=mujoco.mjtStage.mjSTAGE_POS)
        self._update_ground()
        drift = self._drift_now(time) if self.road else np.zeros(3)  # the road's motion; gusts start at rest
        yaw_rate = v * math.tan(delta) / g.wheelbase
        rear = self.bound("site_xpos")[:, g.rear_axle]  # [n, 3]
        omega = yaw_rate + drift[2]  # the road turns the car with it
        origin = self.bound("xpos")[:, g.chassis]
        road = np.array([drift[0], drift[1], 0.0])
        lin_rear = v * heading + road - np.dot(road, normal) * normal  # the road moves along the ground
        qvel[:, g.dof_adr : g.dof_adr + 3] = lin_rear + omega * _cross(normal, origin - rear)
        qvel[:, g.dof_adr + 3 : g.dof_adr + 6] = [0.0, 0.0, omega]  # body frame: z is the ground's normal
        # each wheel spins at its own rolling speed relative to the road (no slip at t = 0)
        centre = self.bound("geom_xpos")[:, w.geoms]
        forward = self.wheel_frames()[0]
        rolling = v * heading + yaw_rate * _cross(np.broadcast_to(normal, centre.shape), centre - rear[:, None])
        qvel[:, w.dofs] = w.sign * np.sum(rolling * forward, -1) / w.radius
        self.brake_anchor[:] = qpos[:, self._wheel_qpos]
        self.speed_cmd[:], self.steer_cmd[:], self.steer_act[:] = v, delta, delta
        self.yaw[:] = yaw
        self.deflection[:] = 0.0
        self._live["time"][:] = time
        self.time = float(time)
        self._apply_setpoints(traction=False)
        self.batch.forward()  # everything, sensors included: the loads at t = 0
        self.load[:] = self.bound("sensordata")[:, w.loads] if len(w.loads) else 0.0
        if self.radial:
            self.load[:] = self._radial_load(self.slip_kinematics(time))
        self.yaw_inertia = self._composite_yaw_inertia()
        self.batch.forward(stage=STAGE_VEL)

    def _on_ground(self, x: float, y: float, yaw: float):
        """The chassis pose that stands the car on the terrain with its rear axle over (x, y) at
        yaw θ: the plane through the ground under its wheels (least squares), the car's forward
        direction in it with heading θ seen from above, the rear axle at its reference clearance
        above the plane. Returns the chassis origin, its quaternion, the plane's normal and the
        forward direction."""
        c, s = math.cos(yaw), math.sin(yaw)
        fx, fy = self._footprint[:, 0], self._footprint[:, 1]
        px, py = x + c * fx - s * fy, y + s * fx + c * fy
        A = np.column_stack((np.ones_like(px), px - x, py - y))
        h0, gx, gy = np.linalg.lstsq(A, self.terrain.height(px, py), rcond=None)[0]
        normal = np.array([-gx, -gy, 1.0]) / math.sqrt(1.0 + gx * gx + gy * gy)
        forward = np.array([c, s, -(normal[0] * c + normal[1] * s) / normal[2]])
        forward /= np.linalg.norm(forward)
        R = np.column_stack((forward, np.cross(normal, forward), normal))
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, R.ravel())
        sink = self.mass * GRAVITY / len(self._footprint) / self.tyres.radial_stiffness if self.radial else 0.0
        rear = np.array([x, y, h0 + (self._clearance - sink) / normal[2]])
        return rear - R @ self._axle_offset, quat, normal, forward

    def _composite_yaw_inertia(self) -> float:
        """I_zz of the whole car (copy 0) about the vertical through its centre of mass."""
        m, b = self.model, self._subtree
        R = self.bound("ximat")[0, b].reshape(-1, 3, 3)
        r = self.bound("xipos")[0, b] - self.bound("subtree_com")[0, self.root]
        izz = np.einsum("bi,bi->b", R[:, 2, :] ** 2, m.body_inertia[b])
        return float(np.sum(izz + m.body_mass[b] * (r[:, 0] ** 2 + r[:, 1] ** 2)))

    # ------------------------------------------------------------------------------ stepping

    def _drift_now(self, t: float) -> np.ndarray:
        return self.disturbance.components(t) if self.drift_on else np.zeros(3)

    def _apply_setpoints(self, traction: bool = True) -> None:
        ctrl, g = self._live["ctrl"], self.geometry
        ctrl[:, self._steer_act] = g.wheel_angles(self.steer_act)
        if self.drivetrain.mode == "torque":  # the drive servos are off
            return
        if self.differential:
            drive = g.drive_speeds(self.speed_cmd, self.steer_act) / g.wheel_radius
        else:
            drive = (self.speed_cmd / g.wheel_radius)[:, None]
        if traction and self._traction is not None:  # after a tyre step: its slip kinematics are current
            drive = self._traction.limit(drive, self._rolling, self.load, self._grip)
        ctrl[:, self._drive_act] = drive

    def step(self, u: np.ndarray) -> None:
        """One control period: ``u [nsim, 2]`` (clipped to the bounds) held over every substep."""
        u = np.clip(np.asarray(u, dtype=float).reshape(self.nsim, 2), self.vehicle.u_min, self.vehicle.u_max)
        a, omega, h = u[:, 0], u[:, 1], self.h
        steering = self.steering
        if steering.rate > 0:
            omega = np.clip(omega, -steering.rate, steering.rate)
        follow = -math.expm1(-h / steering.lag) if steering.lag > 0 else 1.0  # the lag's share per substep
        xfrc = self._live["xfrc_applied"]
        wheels = self.geometry.wheels
        self._update_ground()
        for _ in range(self.geometry.substeps):
            self.speed_cmd += a * h
            self.steer_cmd = np.clip(self.steer_cmd + omega * h, -self.delta_limit, self.delta_limit)
            self.steer_act += follow * (self.steer_cmd - self.steer_act)
            xfrc[:] = 0.0
            if self.drift_on and self.mode != "road":
                xfrc[:, self.geometry.chassis] = self._gust(self.time)
            if self.tyres is not None:
                xfrc[:, wheels.bodies] += self._tyre_wrench(self.time)
            self._apply_setpoints()  # after the tyre step, whose slip the traction control reads
            if self.drivetrain.mode == "torque":
                self._live["qfrc_applied"][:, wheels.dofs] = self._wheel_torques(a)
            if self.drivetrain.resists:
                heading, speed = self.forward_velocity(relative=False)
                xfrc[:, self.geometry.chassis, :3] -= self.drivetrain.resistance(self.mass, speed)[:, None] * heading
            self.batch.step(nstep=1, stage=STAGE_VEL)
            if len(wheels.loads) and not self.radial:
                self.load[:] = self.bound("sensordata")[:, wheels.loads]
            self.time += h

    def _wheel_torques(self, a: np.ndarray) -> np.ndarray:
        """Torque mode: the spin torques ``[nsim, W]`` for the demand M·a (:meth:`Drivetrain.torques`)."""
        w = self.geometry.wheels
        spin = self._live["qvel"][:, w.dofs]
        drive, capacity = self.drivetrain.torques(self.mass * a, spin, w.radius, w.sign, self._driven)
        angle = self._live["qpos"][:, self._wheel_qpos]
        if not (a < 0).any():  # no brakes: their anchors follow the wheels
            self.brake_anchor[:] = angle
            return drive
        return drive + brake_torque(capacity, angle, spin, self.brake_anchor, *self._brake)

    def _gust(self, t: float) -> np.ndarray:
        """The chassis wrench ``[nsim, 6]`` (world frame, force then torque at the chassis CoM): in
        ``velocity`` mode the one that gives a free body the drift δ(t) (F = M·dδ_xy/dt,
        τ_z = I_zz·dδ_θ/dt about the car's CoM), in ``force`` mode the amplitudes read as N, N, N·m."""
        if self.mode == "velocity":
            rate = self.disturbance.components_rate(t)
            force = np.array([self.mass * rate[0], self.mass * rate[1], 0.0])
            torque_z = self.yaw_inertia * rate[2]
        else:
            c = self.disturbance.components(t)
            force, torque_z = np.array([c[0], c[1], 0.0]), c[2]
        chassis = self.geometry.chassis
        # xfrc_applied acts at the chassis CoM; cancel the moment of F about the car's CoM so that
        # the net moment is the intended pure yaw torque
        lever = self.bound("xipos")[:, chassis] - self.bound("subtree_com")[:, self.root]
        out = np.zeros((self.nsim, 6))
        out[:, :3] = force
        out[:, 3:] = np.array([0.0, 0.0, torque_z]) - _cross(lever, np.broadcast_to(force, lever.shape))
        return out

    # ------------------------------------------------------------------------------ reading

    def axle_velocity(self, relative: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The rear axle's frame ``[nsim, 3, 3]`` and its velocity ``[nsim, 3]`` (world axes) —
        relative to the road in road mode when ``relative``, else over the ground."""
        g = self.geometry
        pos = self.bound("site_xpos")[:, g.rear_axle]
        R = self.bound("site_xmat")[:, g.rear_axle].reshape(-1, 3, 3)
        cvel = self.bound("cvel")[:, self.site_body]
        velocity = cvel[:, 3:] + _cross(cvel[:, :3], pos - self.bound("subtree_com")[:, self.root])
        if self.road and relative:
            d = self._drift_now(self.time)
            velocity = velocity - np.array([d[0], d[1], 0.0])
        return R, velocity

    def forward_velocity(self, relative: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The rear axle's forward direction ``[nsim, 3]`` and its speed along it ``[nsim]`` (:meth:`axle_velocity`)."""
        R, velocity = self.axle_velocity(relative)
        return R[:, :, 0], (R[:, :, 0] * velocity).sum(-1)

    def observe(self) -> np.ndarray:
        """The state ``[nsim, 5]``: rear-axle position, continuous yaw, forward speed of the rear
        axle relative to the road, bicycle-equivalent steering of the measured steer joints."""
        g = self.geometry
        pos = self.bound("site_xpos")[:, g.rear_axle]
        R = self.bound("site_xmat")[:, g.rear_axle].reshape(-1, 3, 3)
        raw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
        self.yaw += np.remainder(raw - self.yaw + math.pi, 2.0 * math.pi) - math.pi
        speed = self.forward_velocity()[1]
        delta = g.bicycle_angle(self._live["qpos"][:, self._steer_qpos])
        return np.column_stack((pos[:, 0], pos[:, 1], self.yaw, speed, delta))
