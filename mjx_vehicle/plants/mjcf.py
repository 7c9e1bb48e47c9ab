"""Loading an MJCF car: the naming contract (models/xml/README.md), plant variants built with
``mujoco.MjSpec``, the edits the Magic Formula tyres need, and the geometry the plant needs
(steer-joint offsets, wheels, masses, limits)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path as FilePath
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from mjx_vehicle.errors import UsageError

if TYPE_CHECKING:
    from mjx_vehicle.plants.mujoco_car import MujocoCarOptions

# models/xml of the source tree, installed as the package data ``mjx_vehicle.models``.
DEFAULT_XML = FilePath(str(resources.files("mjx_vehicle.models") / "xml" / "car.xml"))
CONTRACT_DOC = "models/xml/README.md"


def resolve_xml(xml: str) -> FilePath:
    """The MJCF file a plant loads: ``xml``, or the default car when it is ""."""
    file = FilePath(xml) if xml else DEFAULT_XML
    if not file.is_file():
        raise UsageError(f"plant xml not found: {file}")
    return file


LOAD_SENSOR = "mjxv_load_"
"""Prefix of the touch sensors (and their sites) added on each wheel for the Magic Formula tyres."""


def build_spec(config: MujocoCarOptions) -> mujoco.MjSpec:
    """Parse the plant's MJCF, apply the variant keys of ``[plant]`` and, for the Magic Formula
    tyres, the contact edits they need."""
    file = resolve_xml(config.xml)
    try:
        spec = mujoco.MjSpec.from_file(str(file))
    except Exception as exc:  # mujoco raises ValueError with the XML line; keep it to one line
        raise UsageError(f"cannot parse plant xml {file}: {' '.join(str(exc).split())}") from None
    apply_variant(spec, config)
    if config.tyres == "magic-formula":
        support_only(spec)
    return spec


def _is_wheel_joint(joint) -> bool:
    return joint.type == mujoco.mjtJoint.mjJNT_HINGE and not joint.name.startswith("steer")


def _colliding(geom) -> bool:
    return bool(geom.contype or geom.conaffinity)


def spec_wheels(spec: mujoco.MjSpec) -> list:
    """The wheel bodies of a contract car: bodies that carry a hinge joint not named ``steer*``
    and at least one colliding geom (the tyre)."""
    bodies = []
    for joint in spec.joints:
        body = joint.parent
        if _is_wheel_joint(joint) and any(_colliding(g) for g in body.geoms) and body not in bodies:
            bodies.append(body)
    return bodies


def support_only(spec: mujoco.MjSpec) -> None:
    """Wheel–ground contact keeps only the normal support: the tyre geoms become frictionless
    (condim 1) with a priority above every other geom, so their condim decides each tyre contact
    (MuJoCo would otherwise take the larger condim of the two geoms and keep its own friction);
    a sphere site around each wheel carries a touch sensor that reads the wheel's normal load."""
    priority = max((g.priority for g in spec.geoms), default=0) + 1
    for i, body in enumerate(spec_wheels(spec)):
        radius = 0.0
        for geom in body.geoms:
            if _colliding(geom):
                geom.condim, geom.priority = 1, priority
                radius = max(radius, float(np.hypot(geom.size[0], geom.size[1])))
        tyre = next(g for g in body.geoms if _colliding(g))
        site = body.add_site()
        site.name, site.type, site.size = f"{LOAD_SENSOR}{i}", mujoco.mjtGeom.mjGEOM_SPHERE, [1.2 * radius, 0, 0]
        site.pos = list(tyre.pos)
        site.group = 5  # never drawn
        sensor = spec.add_sensor()
        sensor.name, sensor.type = f"{LOAD_SENSOR}{i}", mujoco.mjtSensor.mjSENS_TOUCH
        sensor.objtype, sensor.objname = mujoco.mjtObj.mjOBJ_SITE, site.name


def apply_variant(spec: mujoco.MjSpec, config: MujocoCarOptions) -> None:
    """Model mismatch without writing XML.

    - ``mass_scale`` multiplies every mass and inertia (geoms, explicit inertials, densities).
    - ``friction`` sets the sliding friction of every colliding geom (tyres, floor, body): MuJoCo
      combines the two geoms' coefficients with a max, so both sides must change.
    - ``wheelbase`` (m, > 0) moves the bodies that carry ``steer*`` joints to that distance ahead of
      the rear axle and updates the ``wheelbase`` numeric.
    - ``steer_kp`` sets the stiffness of every ``steer*`` position actuator (N·m/rad).
    Zero means "as in the file" for the last three.
    """
    if config.mass_scale != 1.0:
        s = config.mass_scale
        for geom in spec.geoms:
            if math.isnan(geom.mass):
                geom.density *= s
            else:
                geom.mass *= s
        for body in spec.bodies:
            if body.explicitinertial:
                body.mass *= s
                body.inertia = np.asarray(body.inertia) * s
                body.fullinertia = np.asarray(body.fullinertia) * s
    if config.friction:
        for geom in spec.geoms:
            if geom.contype or geom.conaffinity:
                geom.friction = [config.friction, geom.friction[1], geom.friction[2]]
    if config.wheelbase:
        steer_joints = [j for j in spec.joints if j.name.startswith("steer")]
        for joint in steer_joints:
            body = joint.parent
            body.pos = [config.wheelbase, body.pos[1], body.pos[2]]
        for numeric in spec.numerics:
            if numeric.name == "wheelbase":
                numeric.data = [config.wheelbase]
    if config.steer_kp:
        for act in spec.actuators:
            if act.name.startswith("steer"):
                gain, bias = list(act.gainprm), list(act.biasprm)
                gain[0], bias[1] = config.steer_kp, -config.steer_kp
                act.gainprm, act.biasprm = gain, bias


@dataclass(frozen=True)
class Wheels:
    """The wheels of a contract car: bodies with a hinge joint not named ``steer*`` and a colliding
    geom (models/xml/README.md). Arrays are ordered alike, one entry per wheel.

    Attributes:
        bodies, joints, dofs, geoms: the wheel body, its spin hinge, that hinge's dof, its tyre geom.
        radius: the tyre geom's radius (m).
        sign: +1 where positive spin rolls the car forward, −1 where the hinge axis points the other way.
        loads: the ``sensordata`` addresses of the wheels' touch sensors (Magic Formula tyres), or empty.
        root: the body whose subtree centre of mass MuJoCo's ``cvel`` refers to.
    """

    bodies: np.ndarray
    joints: np.ndarray
    dofs: np.ndarray
    geoms: np.ndarray
    radius: np.ndarray
    sign: np.ndarray
    loads: np.ndarray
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
    forward = data.xmat[chassis].reshape(3, 3)[:, 0]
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


def inspect_car(model: mujoco.MjModel, dt: float, file: str) -> CarGeometry:
    """Check the naming contract and return the car's geometry; every breach is named in one line."""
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

    def actuators(prefix: str, position: bool):
        found, bad = [], []
        for a in range(model.nu):
            name = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
            if not name.startswith(prefix):
                continue
            j = int(model.actuator_trnid[a, 0])
            hinge = (
                model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
            )
            gain, bias = model.actuator_gainprm[a], model.actuator_biasprm[a]
            kind_ok = gain[0] > 0 and (bias[1] == -gain[0] if position else (bias[1] == 0 and bias[2] < 0))
            if not hinge or not kind_ok:
                bad.append(name)
            else:
                found.append((j, a))
        return found, bad

    steer, bad_steer = actuators("steer", position=True)
    drive, bad_drive = actuators("drive", position=False)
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

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    R = data.site_xmat[rear_axle].reshape(3, 3)
    origin = data.site_xpos[rear_axle]
    offsets, limits = [], []
    for j, a in steer:
        local = R.T @ (data.xanchor[j] - origin)
        offsets.append(float(local[1]))
        lim = [math.inf]
        if model.jnt_limited[j]:
            lim.append(min(abs(model.jnt_range[j, 0]), abs(model.jnt_range[j, 1])))
        if model.actuator_ctrllimited[a]:
            lim.append(min(abs(model.actuator_ctrlrange[a, 0]), abs(model.actuator_ctrlrange[a, 1])))
        limits.append(min(lim))
    steer_bodies = [int(model.jnt_bodyid[j]) for j, _ in steer]

    def steered_by(body: int) -> int:
        """The index of the steer joint that turns ``body`` (its own or an ancestor's), or −1."""
        while body > 0:
            if body in steer_bodies:
                return steer_bodies.index(body)
            body = int(model.body_parentid[body])
        return -1

    drive_offsets = tuple(tuple(float(v) for v in (R.T @ (data.xanchor[j] - origin))[:2]) for j, _ in drive)
    return CarGeometry(
        drive_offsets=drive_offsets,
        drive_steer=tuple(steered_by(int(model.jnt_bodyid[j])) for j, _ in drive),
        wheels=find_wheels(model, data, chassis),
        chassis=chassis,
        rear_axle=rear_axle,
        qpos_adr=int(model.jnt_qposadr[free]),
        dof_adr=int(model.jnt_dofadr[free]),
        steer_joints=tuple(j for j, _ in steer),
        steer_actuators=tuple(a for _, a in steer),
        steer_offsets=tuple(offsets),
        steer_limits=tuple(limits),
        drive_joints=tuple(j for j, _ in drive),
        drive_actuators=tuple(a for _, a in drive),
        wheelbase=numerics["wheelbase"],
        wheel_radius=numerics["wheel_radius"],
        substeps=substeps,
    )
