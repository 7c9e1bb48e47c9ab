"""What the plant reads off a compiled MJCF car: the naming contract checked
(models/xml/README.md, every breach named in one line) and the geometry measured in the reference
pose (steer-joint offsets and limits, Ackermann, the driven wheels, every wheel and its load sensor)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants.mjcf import CONTRACT_DOC, LOAD_SENSOR, CarSpecOptions, build_spec, mujoco_warnings


@dataclass(frozen=True)
class Wheels:
    """The wheels of a contract car: bodies with a hinge joint not named ``steer*`` and a colliding
    geom (models/xml/README.md). Arrays are ordered alike, one entry per wheel.

    Attributes:
        bodies, joints, dofs, geoms: the wheel body, its spin hinge, that hinge's dof, its tyre geom.
        radius: the tyre geom's radius (m).
        sign: +1 where positive spin rolls the car forward, −1 where the hinge axis points the other way.
        loads: the ``sensordata`` addresses of the wheels' touch sensors (Magic Formula tyres), or empty.
        mirror: −1 for a wheel left of the chassis's centre line, +1 otherwise: a left tyre is the
            mirror image of a right one, so its asymmetric Magic Formula terms act the other way.
        root: the body whose subtree centre of mass MuJoCo's ``cvel`` refers to.
    """

    bodies: np.ndarray
    joints: np.ndarray
    dofs: np.ndarray
    geoms: np.ndarray
    radius: np.ndarray
    sign: np.ndarray
    loads: np.ndarray
    mirror: np.ndarray
    root: int


def find_wheels(model: mujoco.MjModel, data: mujoco.MjData, chassis: int) -> Wheels:
    """The wheels of ``model`` (``data`` holds its reference pose after ``mj_forward``)."""
    rows = []
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or _name(model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith(
            "steer"
        ):
            continue
        b = int(model.jnt_bodyid[j])
        geoms = [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] == b and (model.geom_contype[g] or model.geom_conaffinity[g])
        ]
        if geoms and all(r[0] != b for r in rows):
            rows.append((b, j, geoms[0]))
    axes = data.xmat[chassis].reshape(3, 3)
    forward = axes[:, 0]
    left = [float((data.xpos[b] - data.xpos[chassis]) @ axes[:, 1]) for b, _, _ in rows]
    sign = [float(np.sign(np.cross(data.xaxis[j], [0.0, 0.0, 1.0]) @ forward)) or 1.0 for _, j, _ in rows]
    load_of = {}  # wheel body → sensordata address of its touch sensor (Magic Formula tyres only)
    for sensor in range(model.nsensor):
        if _name(model, mujoco.mjtObj.mjOBJ_SENSOR, sensor).startswith(LOAD_SENSOR):
            load_of[int(model.site_bodyid[model.sensor_objid[sensor]])] = int(model.sensor_adr[sensor])
    loads = [load_of[b] for b, _, _ in rows if b in load_of]
    return Wheels(
        bodies=np.array([b for b, _, _ in rows], dtype=int),
        joints=np.array([j for _, j, _ in rows], dtype=int),
        dofs=np.array([model.jnt_dofadr[j] for _, j, _ in rows], dtype=int),
        geoms=np.array([g for _, _, g in rows], dtype=int),
        radius=np.array([model.geom_size[g, 0] for _, _, g in rows]),
        sign=np.array(sign),
        loads=np.array(loads, dtype=int),
        mirror=np.where(np.array(left) > 1e-9, -1.0, 1.0),
        root=int(model.body_rootid[chassis]),
    )


@dataclass(frozen=True)
class CarGeometry:
    """What the plant reads off a model that follows the contract.

    Attributes:
        chassis: body id of ``chassis``.
        rear_axle: site id of ``rear_axle``.
        qpos_adr, dof_adr: addresses of the chassis free joint.
        steer_joints, steer_actuators: ids, paired; ``steer_offsets`` their lateral offsets y_i (m,
            left positive) from the rear-axle centre line; ``steer_limits`` |angle| limits (rad).
        drive_joints, drive_actuators: ids, paired; ``drive_offsets`` the driven wheels' (x, y) in the
            rear-axle frame (m), ``drive_steer`` the index of the steer joint that turns each (−1: none).
        wheels: every wheel (driven or not), see :class:`Wheels`.
        wheelbase, wheel_radius: from the ``<custom>`` numerics (m).
        substeps: physics steps per control period.
    """

    chassis: int
    rear_axle: int
    qpos_adr: int
    dof_adr: int
    steer_joints: tuple[int, ...]
    steer_actuators: tuple[int, ...]
    steer_offsets: tuple[float, ...]
    steer_limits: tuple[float, ...]
    drive_joints: tuple[int, ...]
    drive_actuators: tuple[int, ...]
    drive_offsets: tuple[tuple[float, float], ...]
    drive_steer: tuple[int, ...]
    wheels: Wheels
    wheelbase: float
    wheel_radius: float
    substeps: int

    def steer_limit(self, delta_max: float) -> float:
        """The largest bicycle-equivalent |δ| at which no wheel passes its limit, capped at δ_max."""
        limits = [delta_max]
        L = self.wheelbase
        for y, lim in zip(self.steer_offsets, self.steer_limits, strict=True):
            if not math.isfinite(lim):  # a knuckle with neither a joint range nor a control range
                continue
            for sign in (1.0, -1.0):
                t = math.tan(sign * lim)
                denom = L + y * t
                if denom > 0:
                    limits.append(abs(math.atan(L * t / denom)))
        return min(limits)

    def wheel_angles(self, delta) -> np.ndarray:
        """Ackermann: the angle of each steered wheel ``[..., n]`` for bicycle angles δ ``[...]``,
        tan δ_i = L / (R − y_i)."""
        delta = np.asarray(delta, dtype=float)[..., None]
        L, s, c = self.wheelbase, np.sin(delta), np.cos(delta)
        return np.arctan2(L * s, L * c - np.asarray(self.steer_offsets) * s)

    def drive_speeds(self, speed, delta) -> np.ndarray:
        """Each driven wheel's rolling speed ``[..., n]`` (m/s) when the rear axle moves at ``speed``
        ``[...]`` with bicycle steering δ: (v − ψ̇ y_i) cos δ_i + ψ̇ x_i sin δ_i, ψ̇ = v tan δ / L — the
        set-points of a differential, under which no driven wheel scrubs against another."""
        speed, delta = np.asarray(speed, dtype=float)[..., None], np.asarray(delta, dtype=float)
        yaw_rate = speed * np.tan(delta)[..., None] / self.wheelbase
        angles = np.concatenate((self.wheel_angles(delta), np.zeros_like(yaw_rate)), -1)[..., list(self.drive_steer)]
        x, y = np.array(self.drive_offsets).T
        return (speed - yaw_rate * y) * np.cos(angles) + yaw_rate * x * np.sin(angles)

    def bicycle_angle(self, wheel_angles: np.ndarray):
        """Inverse Ackermann, averaged over the steered wheels ``[..., n] → [...]``:
        tan δ = L tan δ_i / (L + y_i tan δ_i)."""
        L = self.wheelbase
        t = np.tan(wheel_angles)
        return np.arctan(np.mean(L * t / (L + np.asarray(self.steer_offsets) * t), axis=-1))


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int) -> str:
    return mujoco.mj_id2name(model, obj, i) or ""


@dataclass(frozen=True)
class Contract:
    """The named parts of a car that follows the contract (ids into the compiled model).

    Attributes:
        chassis, free, rear_axle: body ``chassis``, its free joint, site ``rear_axle``.
        steer, drive: (joint, actuator) pairs of the ``steer*`` position and ``drive*`` velocity actuators.
        wheelbase, wheel_radius: the ``<custom>`` numerics (m).
        substeps: physics steps per control period.
    """

    chassis: int
    free: int
    rear_axle: int
    steer: tuple[tuple[int, int], ...]
    drive: tuple[tuple[int, int], ...]
    wheelbase: float
    wheel_radius: float
    substeps: int


def _actuators(model: mujoco.MjModel, prefix: str, position: bool) -> tuple[list, list]:
    """(joint, actuator) pairs of the actuators named ``prefix*`` that are position (or velocity)
    actuators on hinge joints, and the names of those that are not."""
    found, bad = [], []
    for a in range(model.nu):
        name = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        if not name.startswith(prefix):
            continue
        j = int(model.actuator_trnid[a, 0])
        hinge = (
            model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        )
        gain, bias = model.actuator_gainprm[a], model.actuator_biasprm[a]
        kind_ok = gain[0] > 0 and (bias[1] == -gain[0] if position else (bias[1] == 0 and bias[2] < 0))
        if not hinge or not kind_ok:
            bad.append(name)
        else:
            found.append((j, a))
    return found, bad


def check_contract(model: mujoco.MjModel, dt: float, file: str) -> Contract:
    """The car's named parts; every breach of the naming contract is named in one UsageError line."""
    problems = []
    chassis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    free = -1
    if chassis < 0:
        problems.append("body 'chassis'")
    else:
        joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == chassis]
        free = next((j for j in joints if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE), -1)
        if free < 0:
            problems.append("a free joint on body 'chassis'")
    rear_axle = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "rear_axle")
    if rear_axle < 0:
        problems.append("site 'rear_axle'")
    steer, bad_steer = _actuators(model, "steer", position=True)
    drive, bad_drive = _actuators(model, "drive", position=False)
    if not steer:
        problems.append("position actuators named steer* on hinge joints")
    if bad_steer:
        problems.append(f"steer actuators {', '.join(bad_steer)} must be position actuators on hinge joints")
    if steer and not all(_name(model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith("steer") for j, _ in steer):
        problems.append("steer* actuators must drive hinge joints named steer*")
    servoed = {j for j, _ in steer}
    unservoed = [
        _name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        for j in range(model.njnt)
        if _name(model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith("steer") and j not in servoed
    ]
    if unservoed:
        problems.append(f"a steer* position actuator on steering joint(s) {', '.join(unservoed)}")
    if not drive:
        problems.append("velocity actuators named drive* on wheel hinge joints")
    if bad_drive:
        problems.append(f"drive actuators {', '.join(bad_drive)} must be velocity actuators on hinge joints")
    numerics = {}
    for key in ("wheelbase", "wheel_radius"):
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, key)
        if i < 0 or model.numeric_size[i] < 1 or not model.numeric_data[model.numeric_adr[i]] > 0:
            problems.append(f"a positive <custom><numeric name='{key}'>")
        else:
            numerics[key] = float(model.numeric_data[model.numeric_adr[i]])
    ratio = dt / model.opt.timestep
    substeps = round(ratio)
    if substeps < 1 or abs(ratio - substeps) > 1e-6:
        problems.append(f"a timestep that divides the control period {dt} s (it is {model.opt.timestep} s)")
    if problems:
        raise UsageError(
            f"plant xml {file} breaks the naming contract ({CONTRACT_DOC}): missing {'; missing '.join(problems)}"
        )
    return Contract(
        chassis, free, rear_axle, tuple(steer), tuple(drive), numerics["wheelbase"], numerics["wheel_radius"], substeps
    )


def measure(model: mujoco.MjModel, contract: Contract) -> CarGeometry:
    """The geometry of a contract car in its reference pose: steer-joint offsets and limits, the
    driven wheels' positions in the rear-axle frame, the wheels."""
    c = contract
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    R = data.site_xmat[c.rear_axle].reshape(3, 3)
    origin = data.site_xpos[c.rear_axle]
    offsets, limits = [], []
    for j, a in c.steer:
        local = R.T @ (data.xanchor[j] - origin)
        offsets.append(float(local[1]))
        lim = [math.inf]
        if model.jnt_limited[j]:
            lim.append(min(abs(model.jnt_range[j, 0]), abs(model.jnt_range[j, 1])))
        if model.actuator_ctrllimited[a]:
            lim.append(min(abs(model.actuator_ctrlrange[a, 0]), abs(model.actuator_ctrlrange[a, 1])))
        limits.append(min(lim))
    steer_bodies = [int(model.jnt_bodyid[j]) for j, _ in c.steer]

    def steered_by(body: int) -> int:
        """The index of the steer joint that turns ``body`` (its own or an ancestor's), or −1."""
        while body > 0:
            if body in steer_bodies:
                return steer_bodies.index(body)
            body = int(model.body_parentid[body])
        return -1

    drive_offsets = tuple(tuple(float(v) for v in (R.T @ (data.xanchor[j] - origin))[:2]) for j, _ in c.drive)
    return CarGeometry(
        drive_offsets=drive_offsets,
        drive_steer=tuple(steered_by(int(model.jnt_bodyid[j])) for j, _ in c.drive),
        wheels=find_wheels(model, data, c.chassis),
        chassis=c.chassis,
        rear_axle=c.rear_axle,
        qpos_adr=int(model.jnt_qposadr[c.free]),
        dof_adr=int(model.jnt_dofadr[c.free]),
        steer_joints=tuple(j for j, _ in c.steer),
        steer_actuators=tuple(a for _, a in c.steer),
        steer_offsets=tuple(offsets),
        steer_limits=tuple(limits),
        drive_joints=tuple(j for j, _ in c.drive),
        drive_actuators=tuple(a for _, a in c.drive),
        wheelbase=c.wheelbase,
        wheel_radius=c.wheel_radius,
        substeps=c.substeps,
    )


def inspect_car(model: mujoco.MjModel, dt: float, file: str) -> CarGeometry:
    """Check the naming contract (:func:`check_contract`) and measure the car (:func:`measure`)."""
    return measure(model, check_contract(model, dt, file))


@functools.cache
def steering_lock(options: CarSpecOptions) -> float:
    """The car's steering lock (rad): the largest bicycle-equivalent δ at which no steered wheel
    passes its joint or servo range, read off the compiled file (∞ where no knuckle is limited, or
    where the file does not compile: building the plant then says why, and shows MuJoCo's warnings)."""
    try:
        with mujoco_warnings():
            model = build_spec(options).compile()
        return inspect_car(model, float(model.opt.timestep), options.xml or "the default car").steer_limit(math.inf)
    except (ValueError, UsageError):
        return math.inf
