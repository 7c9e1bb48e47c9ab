"""Loading an MJCF car as a ``mujoco.MjSpec``: the file (the default car or a user's, following the
naming contract of models/xml/README.md), plant variants made by editing the spec, and the contact
edits the Magic Formula tyres need. What the plant reads off the compiled model is in
:mod:`mjx_vehicle.plants.car_geometry`."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path as FilePath
from typing import Protocol

import mujoco
import numpy as np

from mjx_vehicle.errors import UsageError

# models/xml of the source tree, installed as the package data ``mjx_vehicle.models``.
DEFAULT_XML = FilePath(str(resources.files("mjx_vehicle.models") / "xml" / "car.xml"))
CONTRACT_DOC = "models/xml/README.md"


def resolve_xml(xml: str) -> FilePath:
    """The MJCF file a plant loads: ``xml``, or the default car when it is ""."""
    file = FilePath(xml) if xml else DEFAULT_XML
    if not file.is_file():
        raise UsageError(f"plant xml not found: {file}")
    return file


class CarSpecOptions(Protocol):
    """What :func:`build_spec` reads of the car's ``[plant]`` options (``MujocoCarOptions``)."""

    xml: str
    tyres: str
    mass_scale: float
    friction: float
    wheelbase: float
    steer_kp: float
    suspension: float
    suspension_damping: float


@contextmanager
def mujoco_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings (``XML contains a 'NaN'``, which it would print on stderr itself)
    while the block runs, so that the caller decides when to show them: not before a one-line error."""
    notes: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(notes.append)
    try:
        yield notes
    finally:
        mujoco.set_mju_user_warning(previous)


LOAD_SENSOR = "mjxv_load_"
"""Prefix of the touch sensors (and their sites) added on each wheel for the Magic Formula tyres."""


def build_spec(config: CarSpecOptions) -> mujoco.MjSpec:
    """Parse the plant's MJCF, apply the variant keys of ``[plant]`` and, for the Magic Formula
    tyres, the contact edits they need."""
    file = resolve_xml(config.xml)
    try:
        spec = mujoco.MjSpec.from_file(str(file))
    except Exception as exc:  # mujoco raises ValueError with the XML line; keep it to one line
        raise UsageError(f"cannot parse plant xml {file}: {' '.join(str(exc).split())}") from None
    apply_variant(spec, config)
    if config.suspension:
        add_suspension(spec, config.suspension, config.suspension_damping)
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


def exclude_tyres(spec: mujoco.MjSpec) -> None:
    """No contact between the wheels and the world body's geoms (the floor): on a terrain the
    Magic Formula tyres carry the car themselves (``CarPhysics``, ``radial``)."""
    for body in spec_wheels(spec):
        exclude = spec.add_exclude()
        exclude.bodyname1, exclude.bodyname2 = "world", body.name


def apply_variant(spec: mujoco.MjSpec, config: CarSpecOptions) -> None:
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


JOINT_FIELDS = (
    "name", "type", "axis", "pos", "ref", "range", "limited", "stiffness", "springref", "springdamper",
    "damping", "armature", "frictionloss", "group", "margin", "actfrclimited", "actfrcrange", "actgravcomp",
    "solref_limit", "solimp_limit", "solref_friction", "solimp_friction",
)  # fmt: skip
SUSPENSION = "mjxv_suspension_"
TRAVEL = 0.15  # m either way from the static ride height, then the bump stops (joint limits)


def add_suspension(spec: mujoco.MjSpec, frequency: float, damping: float) -> None:
    """A vertical spring and damper at each wheel: a slide joint (axis z of the chassis, the
    first joint of the wheel's branch off the chassis — the knuckle of a steered wheel), whose
    stiffness gives the sprung mass on that corner a ride frequency of ``frequency`` Hz with a
    damping ratio ``damping``, preloaded so that the car rests at the file's reference pose
    (every spring compressed by the static sag g/(2πf)², the same for each corner), with
    ±``TRAVEL`` m of travel. The corner loads come from the centre of mass between the axles."""
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    chassis = spec.body("chassis")
    if chassis is None:
        raise UsageError("plant.suspension needs the contract's body 'chassis'")
    corners = []
    for wheel in spec_wheels(spec):
        body = wheel
        while body.parent is not None and body.parent.name != "chassis":
            body = body.parent
        if body.parent is None:
            raise UsageError(f"plant.suspension: wheel {wheel.name!r} is not carried by the chassis")
        corners.append(body)
    corner_id = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b.name) for b in corners])
    chassis_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    gravity = float(-model.opt.gravity[2])
    # static corner loads: each axle (wheels grouped by their x) carries the weight by the lever rule
    R = data.xmat[chassis_id].reshape(3, 3)
    x = (data.xpos[corner_id] - data.xpos[chassis_id]) @ R[:, 0]
    x_com = float((data.subtree_com[chassis_id] - data.xpos[chassis_id]) @ R[:, 0])
    axles = sorted({round(float(v), 3) for v in x})
    if len(axles) != 2:
        raise UsageError(f"plant.suspension needs the wheels on two axles, found {len(axles)}")
    rear, front = axles
    weight = float(model.body_subtreemass[chassis_id]) * gravity
    share = {front: (x_com - rear) / (front - rear), rear: (front - x_com) / (front - rear)}
    omega = 2.0 * math.pi * frequency
    for body, bid, xi in zip(corners, corner_id, x, strict=True):
        axle = round(float(xi), 3)
        on_axle = sum(1 for v in x if round(float(v), 3) == axle)
        sprung = share[axle] * weight / on_axle / gravity - float(model.body_subtreemass[bid])
        if sprung <= 0:
            raise UsageError(f"plant.suspension: corner {body.name!r} carries no sprung mass")
        kept = [{f: getattr(j, f) for f in JOINT_FIELDS} for j in body.joints]
        for joint in list(body.joints):
            spec.delete(joint)
        spring = body.add_joint()
        spring.name, spring.type = f"{SUSPENSION}{body.name}", mujoco.mjtJoint.mjJNT_SLIDE
        spring.axis = [0.0, 0.0, 1.0]  # the corner body's own z (upright in the reference pose)
        spring.stiffness = [sprung * omega**2, 0.0, 0.0]  # linear spring and damper
        spring.damping = [2.0 * damping * sprung * omega, 0.0, 0.0]
        spring.springref = -gravity / omega**2
        spring.limited, spring.range = mujoco.mjtLimited.mjLIMITED_TRUE, [-TRAVEL, TRAVEL]
        for attrs in kept:
            joint = body.add_joint()
            for f, v in attrs.items():
                setattr(joint, f, v)
