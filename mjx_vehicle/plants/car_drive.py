"""What stands between the controls and the car's knuckles and wheels: the steering actuator and
the drivetrain (with the resistances to the car's motion), plant options of every contract car."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_vehicle.plants.car_geometry import CarGeometry


@dataclass(frozen=True)
class SteeringActuator:
    """What stands between the steering-rate command ω and the knuckles' set-point: the command
    is realised at most at ``rate`` (rad/s of the bicycle-equivalent angle; 0: no limit), and the
    set-point follows it through a first-order lag of time constant ``lag`` (s; 0: none) — an
    electric power steering's slew limit and bandwidth. The knuckles' own servos then follow the
    set-point (their stiffness: ``plant.steer_kp``)."""

    rate: float = 0.0
    lag: float = 0.0


DRIVETRAINS = ("servo", "torque")
AIR_DENSITY = 1.2  # kg/m³
GRAVITY = 9.81


@dataclass(frozen=True)
class Drivetrain:
    """How the acceleration command a reaches the road, and what resists the car's motion.

    ``mode``: ``servo`` — the driven wheels' speed servos hold the speed ∫a dt, an ideal drive that
    delivers any a its torque allows whatever the load; ``torque`` — a is a force demand F = M·a
    (M the car's mass), as a pedal is: the driven wheels get F·r/n together, at most ``power``/v
    while driving (W; 0: no limit; v ≥ 1 m/s in the quotient), and a < 0 brakes every wheel with
    up to |F|·r/n each (n wheels; :func:`brake_torque`: a brake that slides above that torque and
    holds below it, so a braked car stays put on a grade it can hold), so the command's effect
    falls with speed and a load slows the car. In both modes ``rolling`` (C_rr, F = C_rr·M·g) and
    ``drag_area`` (C_d·A in m², F = ½ρ C_d A v², ρ = 1.2 kg/m³) push against the chassis's forward
    motion (at its centre of mass). ``traction``: the servo drive's own traction control and ABS
    (:class:`TractionControl`; Magic Formula tyres)."""

    mode: str = "servo"
    power: float = 0.0
    rolling: float = 0.0
    drag_area: float = 0.0
    traction: bool = True

    @property
    def resists(self) -> bool:
        return self.rolling > 0 or self.drag_area > 0

    def torques(self, force, spin, radius, sign, driven) -> tuple[np.ndarray, np.ndarray]:
        """Torque mode, for the force demand ``force [nsim]`` (N): the drive's spin torques
        ``[nsim, W]`` (about each hinge's own axis) on the ``driven`` wheels within the power limit,
        and each wheel's brake capacity ``[nsim, W]`` (N·m, ≥ 0); ``spin [nsim, W]`` the hinges'
        velocities, ``radius``, ``sign`` per wheel (:class:`~mjx_vehicle.plants.car_geometry.Wheels`)."""
        share = driven / driven.sum()
        if self.power > 0:
            speed = np.abs(spin) @ (share * radius)  # the driven wheels' mean rolling speed
            force = np.minimum(force, self.power / np.maximum(speed, 1.0))
        drive = np.maximum(force, 0.0)[:, None] * (share * radius * sign)
        capacity = np.maximum(-force, 0.0)[:, None] * (radius / len(sign))
        return drive, capacity

    def resistance(self, mass: float, speed: np.ndarray) -> np.ndarray:
        """Rolling resistance and aerodynamic drag ``[nsim]`` (N, against the forward ``speed``)."""
        rolling = self.rolling * mass * GRAVITY * np.tanh(speed / 0.1)
        return rolling + 0.5 * AIR_DENSITY * self.drag_area * speed * np.abs(speed)


class TractionControl:
    """The car's own traction control and ABS on its speed-servo drive: every substep each drive
    servo's set-point is held between the wheel spins at which its tyre's longitudinal slip is the
    tyre's peak slip braking and driving (ω = (V_cx − κ·|V_cx|)/r at κ = p_hx1 ± peak_x·g, g the
    road's friction factor there), each widened by the speed error at which the servo exerts the
    tyre's peak torque D·r = μ_x·g·F_z·r. A servo held there rests where its torque meets the tyre's
    peak force, and turns the wheel back if it slips further (past the peak the force falls): the
    slip stays near the peak instead of spinning or locking the wheel (on ice, μ scale 0.1, the
    servos would reach κ ≈ −1.35 against a peak at −0.0145). Below the peak it changes nothing. An
    idealised controller: it knows the tyre's curve, the road's friction and the wheel loads.

    Args:
        formula: the tyres' curve (its λ_μ and peak slip, :class:`~mjx_vehicle.tyres.MagicFormula`).
        model, geometry: the drive servos (velocity actuators: their kv·gear² is the torque per
            rad/s of speed error) and the driven wheels.
    """

    def __init__(self, formula, model: mujoco.MjModel, geometry: CarGeometry):
        w, joints = geometry.wheels, list(geometry.wheels.joints)
        wheels = [joints.index(j) for j in geometry.drive_joints]
        contiguous = wheels == list(range(wheels[0], wheels[0] + len(wheels)))
        self.wheels = slice(wheels[0], wheels[-1] + 1) if contiguous else np.array(wheels)  # a view is cheaper
        act = np.array(geometry.drive_actuators, dtype=int)
        stiffness = -model.actuator_biasprm[act, 2] * model.actuator_gear[act, 0] ** 2
        radius = w.radius[wheels]
        self.inv_radius, self.shift = 1.0 / radius, formula.p.p_hx1
        self.feed = formula.mu_x * radius / stiffness  # × F_z: the speed error of the peak torque
        self.reach = formula.peak_x / radius  # × |V_cx|: the spin from zero slip to the peak

    def limit(self, drive: np.ndarray, rolling: np.ndarray, load: np.ndarray, grip: np.ndarray | None) -> np.ndarray:
        """The drive set-points ``drive [nsim, n]`` (rad/s of forward spin, as the servos take them;
        broadcastable) held in the window for each wheel's rolling speed V_cx ``rolling``, load
        ``load`` (both ``[nsim, W]``) and friction factor ``grip`` (``[nsim, W]`` or None: 1)."""
        i = self.wheels
        v = rolling[:, i]
        speed = np.abs(v)
        spread = self.feed * load[:, i] + self.reach * speed
        if grip is not None:
            spread *= grip[:, i]
        centre = (v - self.shift * speed) * self.inv_radius
        return np.minimum(np.maximum(drive, centre - spread), centre + spread)


def brake_torque(capacity, angle, spin, anchor, stiffness, damping) -> np.ndarray:
    """A brake that holds and slides (an elasto-plastic friction element per wheel): a spring of
    ``stiffness`` and a damper of ``damping`` tie the wheel's hinge ``angle`` to an ``anchor``,
    the torque saturates at ``capacity`` (all ``[nsim, W]``), and the anchor slides (updated in
    place) so that the spring alone never exceeds it. Released (capacity 0) the anchor follows the
    wheel. Below the capacity a wheel is held still (a parked car stays put); above it the brake
    exerts −capacity·sign(spin), as a sliding brake does."""
    reach = capacity / stiffness
    anchor[:] = angle + np.clip(anchor - angle, -reach, reach)
    return np.clip(stiffness * (anchor - angle) - damping * spin, -capacity, capacity)


def torque_drive(model: mujoco.MjModel, geometry: CarGeometry) -> None:
    """Switch ``model``'s drive actuators off (no gain, no bias: their speed servos exert nothing),
    for the ``torque`` drivetrain, which applies the wheel torques itself."""
    for act in geometry.drive_actuators:
        model.actuator_gainprm[act, :] = 0.0
        model.actuator_biasprm[act, :] = 0.0
