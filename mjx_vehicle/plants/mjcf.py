"""Loading an MJCF car: the naming contract (models/xml/README.md), plant variants built with
``mujoco.MjSpec``, and the geometry the plant needs (steer-joint offsets, masses, limits)."""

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


def build_spec(config: MujocoCarOptions) -> mujoco.MjSpec:
    """Parse the plant's MJCF and apply the variant keys of ``[plant]`` to it."""
    file = resolve_xml(config.xml)
    try:
        spec = mujoco.MjSpec.from_file(str(file))
    except Exception as exc:  # mujoco raises ValueError with the XML line; keep it to one line
        raise UsageError(f"cannot parse plant xml {file}: {' '.join(str(exc).split())}") from None
    apply_variant(spec, config)
    return spec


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
class CarGeometry:
    """What the plant reads off a model that follows the contract.

    Attributes:
        chassis: body id of ``chassis``.
        rear_axle: site id of ``rear_axle``.
        qpos_adr, dof_adr: addresses of the chassis free joint.
        steer_joints, steer_actuators: ids, paired; ``steer_offsets`` their lateral offsets y_i (m,
            left positive) from the rear-axle centre line; ``steer_limits`` |angle| limits (rad).
        drive_joints, drive_actuators: ids, paired.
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

    def wheel_angles(self, delta: float) -> np.ndarray:
        """Ackermann: the angle of each steered wheel for bicycle angle δ, tan δ_i = L / (R − y_i)."""
        L, s, c = self.wheelbase, math.sin(delta), math.cos(delta)
        return np.array([math.atan2(L * s, L * c - y * s) for y in self.steer_offsets])

    def bicycle_angle(self, wheel_angles: np.ndarray) -> float:
        """Inverse Ackermann, averaged over the steered wheels: tan δ = L tan δ_i / (L + y_i tan δ_i)."""
        L = self.wheelbase
        t = np.tan(wheel_angles)
        return float(np.arctan(np.mean(L * t / (L + np.asarray(self.steer_offsets) * t))))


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
    return CarGeometry(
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
