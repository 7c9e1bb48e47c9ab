"""Where a MuJoCo car meets the ground: the Magic Formula tyre settings, each wheel's frame on the
ground (level, or a terrain's normal), the slip kinematics relative to the (possibly moving) road,
the tyres' radial load on a terrain, and the tyre wrench applied at every substep — the part of
:class:`~mjx_vehicle.plants.car_physics.CarPhysics` that the tyres are (its docstring has the model)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_vehicle.plants.tyre_kernel import AVAILABLE as KERNEL
from mjx_vehicle.plants.tyre_kernel import CompiledTyres
from mjx_vehicle.tyres import TyreParams

UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class TyreModel:
    """The Magic Formula tyre settings.

    Attributes:
        params: Pacejka coefficients (CommonRoad's vehicle-2 tyre by default).
        mu: Pacejka's friction scaling λ_μ (road friction relative to the tyre data's dry road).
        relaxation: relaxation length σ (m), longitudinal and lateral.
        low_speed: below this rolling speed (m/s) the low-speed damping fades in (full at standstill).
        damping: low-speed damping of the slip velocity (N·s/m), longitudinal and lateral, at standstill.
        radial_stiffness, radial_damping: the tyre's vertical spring (N/m) and damper (N·s/m),
            which carry the car on a terrain (:class:`CarPhysics`); a road car's tyre: ≈ 200–300 kN/m.
    """

    params: TyreParams
    mu: float = 1.0
    relaxation: float = 0.4
    low_speed: float = 1.0
    damping: tuple[float, float] = (1000.0, 5000.0)
    radial_stiffness: float = 250_000.0
    radial_damping: float = 500.0


_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def settle(model: mujoco.MjModel, data: mujoco.MjData, dofs: np.ndarray, tolerance: float = 1e-6) -> float:
    """Move ``data.qpos`` to where the car rests on MuJoCo's soft contacts: Newton's method on the
    accelerations of ``dofs`` (its height, roll, pitch and any suspension) at zero velocity, the
    Jacobian by finite differences, the other freedoms held. Placed just touching, a car would fall
    through the contacts' softness (0.13 mm on the default car) with no load at first and land at
    1.5× its static load. ``data.ctrl`` holds the servos' set-points. Returns the largest remaining
    acceleration (m/s² or rad/s²)."""
    qvel = np.zeros(model.nv)
    data.qvel[:] = 0.0

    def accelerations() -> np.ndarray:
        mujoco.mj_forward(model, data)
        return data.qacc[dofs].copy()

    qvel[dofs[0]] = -1e-5  # start just inside the contacts (at distance 0 MuJoCo makes none)
    mujoco.mj_integratePos(model, data.qpos, qvel, 1.0)
    residual = accelerations()
    for _ in range(12):
        if np.abs(residual).max() < tolerance:
            break
        base, jacobian = data.qpos.copy(), np.empty((len(dofs), len(dofs)))
        for i, dof in enumerate(dofs):
            qvel[:] = 0.0
            qvel[dof] = 1e-7
            mujoco.mj_integratePos(model, data.qpos, qvel, 1.0)
            jacobian[:, i] = (accelerations() - residual) / 1e-7
            data.qpos[:] = base
        qvel[:] = 0.0
        qvel[dofs] = -np.linalg.lstsq(jacobian, residual, rcond=None)[0]
        mujoco.mj_integratePos(model, data.qpos, qvel, 1.0)
        residual = accelerations()
    return float(np.abs(residual).max())


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (np.cross costs 10× more on the small arrays of the hot loop)."""
    return a.take(_NEXT, -1) * b.take(_PREV, -1) - a.take(_PREV, -1) * b.take(_NEXT, -1)


class TyreContact:
    """The tyre methods of :class:`~mjx_vehicle.plants.car_physics.CarPhysics` (a mixin: they read
    its bound MuJoCo fields, geometry, terrain, tyres and tyre state)."""

    def road_velocity(self, points: np.ndarray, t: float) -> np.ndarray:
        """w(p, t) ``[nsim, n, 3]`` of the road at ``points [nsim, n, 3]``: δ_xy(t) + δ_θ(t) ẑ × (p − r)."""
        d = self._drift_now(t)
        r = points - self.bound("site_xpos")[:, self.geometry.rear_axle][:, None]
        w = np.zeros_like(points)
        w[..., 0] = d[0] - d[2] * r[..., 1]
        w[..., 1] = d[1] + d[2] * r[..., 0]
        return w

    def wheel_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each wheel's forward, left and down directions ``[nsim, W, 3]`` now: forward = a × n (its
        sign such that positive spin rolls forward), left = n × forward, down = −(n − (a·n) a)/|…|,
        with a the spin axis and n the ground's normal below the wheel (ẑ on a level floor);
        |a × n| = |n − (a·n) a| for unit a and n."""
        return self._wheel_frames()[:3]

    def _update_ground(self) -> None:
        """The terrain's normal under each wheel centre ``[nsim, W, 3]``, taken once per control
        period (and at reset and restore): in a period a wheel moves ≤ 0.5 m at 10 m/s, over which
        the built-in hills' normal turns by < 0.4°."""
        if self.terrain is not None:
            centre = self.bound("geom_xpos")[:, self.geometry.wheels.geoms]
            self._ground_normal = self.terrain.normal(centre[..., 0], centre[..., 1])

    def _wheel_frames(self):
        w = self.geometry.wheels
        axis = self.bound("xaxis")[:, w.joints]
        if self.terrain is not None:
            n = self._ground_normal
            forward = w.sign[:, None] * _cross(axis, n)
            norm = np.sqrt((forward * forward).sum(-1, keepdims=True))
            forward /= norm
            down = (axis * n).sum(-1, keepdims=True) * axis - n
            return forward, _cross(n, forward), down / norm, n
        norm = np.hypot(axis[..., 0], axis[..., 1])
        forward = np.zeros_like(axis)
        forward[..., 0], forward[..., 1] = w.sign * axis[..., 1] / norm, -w.sign * axis[..., 0] / norm
        left = np.zeros_like(axis)
        left[..., 0], left[..., 1] = -forward[..., 1], forward[..., 0]
        down = axis * (axis[..., 2:] / norm[..., None])
        down[..., 2] -= 1.0 / norm
        return forward, left, down, None

    def slip_kinematics(self, t: float) -> dict[str, np.ndarray]:
        """Per copy and wheel ``[nsim, W, ...]``: the contact point, the wheel's forward and left
        directions, and in them the rolling (centre) and slip (material point) velocities relative
        to the road; on a terrain also the ground's normal and the centre's velocity."""
        w = self.geometry.wheels
        centre = self.bound("geom_xpos")[:, w.geoms]
        forward, left, down, normal = self._wheel_frames()
        contact = centre + w.radius[:, None] * down
        cvel = self.bound("cvel")[:, w.bodies]
        spin = cvel[..., :3]
        com = self.bound("subtree_com")[:, self.root][:, None]
        v_centre = cvel[..., 3:] + _cross(spin, centre - com)
        v_contact = v_centre + _cross(spin, contact - centre)
        if self.road:
            road = self.road_velocity(contact, t)
            if normal is not None:  # the road moves along the ground
                road = road - (road * normal).sum(-1, keepdims=True) * normal
            v_centre, v_contact = v_centre - road, v_contact - road
        out = {
            "contact": contact,
            "forward": forward,
            "left": left,
            "vcx": (v_centre * forward).sum(-1),  # (ndarray.sum: np.sum's wrapper costs more than the sum here)
            "vsx": (v_contact * forward).sum(-1),
            "vsy": (v_contact * left).sum(-1),
        }
        if normal is not None:  # on a terrain: the ground's normal, the centre's velocity
            out["normal"], out["centre_velocity"] = normal, v_centre
        return out

    def _radial_load(self, k: dict) -> np.ndarray:
        """On a terrain, each tyre's normal load ``[nsim, W]`` (N, ≥ 0): its radial spring and
        damper, compressed by how far the contact point lies below the ground (measured along the
        ground's normal), at the rate the wheel centre approaches it."""
        p, n = k["contact"], k["normal"]
        depth = (self.terrain.height(p[..., 0], p[..., 1]) - p[..., 2]) * n[..., 2]
        rate = -(k["centre_velocity"] * n).sum(-1)
        load = self.tyres.radial_stiffness * depth + self.tyres.radial_damping * rate
        return np.where(depth > 0, np.maximum(load, 0.0), 0.0)

    def _tyre_wrench(self, t: float) -> np.ndarray:
        """The tyre forces as wheel-body wrenches ``[nsim, W, 6]``; advances the tyre deflections by h:
        by the compiled kernel (:mod:`~mjx_vehicle.plants.tyre_kernel`) where it is built, else by
        :meth:`_tyre_wrench_numpy` (also when ``_compiled`` is set to None before the first step)."""
        compiled = self.__dict__.get("_compiled", False)
        if compiled is False:  # the first substep
            compiled = self._compiled = CompiledTyres(self) if KERNEL else None
        return compiled(t) if compiled is not None else self._tyre_wrench_numpy(t)

    def _tyre_wrench_numpy(self, t: float) -> np.ndarray:
        """:meth:`_tyre_wrench` in numpy: the reference the kernel is checked against."""
        tm, h, k = self.tyres, self.h, self.slip_kinematics(t)
        if self.radial:
            self.load[:] = self._radial_load(k)
        rolling = np.abs(k["vcx"])
        rate = rolling * (h / tm.relaxation)
        decay = np.exp(-rate)
        # ∫₀ʰ e^(−|V|s/σ) ds, which is h when the wheel does not roll: no division by a speed near 0
        gain = h * np.where(rate > 1e-9, -np.expm1(-rate) / np.maximum(rate, 1e-300), 1.0)
        d = self.deflection
        d *= decay[..., None]
        d[..., 0] += gain * k["vsx"]
        d[..., 1] += gain * k["vsy"]
        slip = d / tm.relaxation
        p = k["contact"]
        grip = self.grip.height(p[..., 0], p[..., 1]) if self.grip is not None else None
        alpha = np.arctan(slip[..., 1])
        fx, fy = self._formula(slip[..., 0], alpha, self.load, grip)  # the left tyres mirrored (CarPhysics)
        self._rolling, self._grip = k["vcx"], grip  # for the traction control
        fade = (self.load > 0) * 0.5 * (1.0 + np.cos(np.pi * np.minimum(rolling / tm.low_speed, 1.0)))
        fx -= fade * tm.damping[0] * k["vsx"]
        fy -= fade * tm.damping[1] * k["vsy"]
        force = fx[..., None] * k["forward"] + fy[..., None] * k["left"]
        self.tyre_force, self.tyre_contact = force, k["contact"]
        self.tyre_slip[..., 0], self.tyre_slip[..., 1] = slip[..., 0], alpha
        if self.radial:  # and the ground's support, along its normal
            force = force + self.load[..., None] * k["normal"]
        lever = k["contact"] - self.bound("xipos")[:, self.geometry.wheels.bodies]
        return np.concatenate((force, _cross(lever, force)), -1)
