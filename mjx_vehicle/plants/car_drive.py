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
    while driving (W; 0: no limit; v ≥ 1 m/s in the quotient), and a < 0 brakes every wheel
    against its spin (F·r/4 each, faded in over the first 0.5 rad/s of spin), so the command's effect
    falls with speed and a load slows the car. In both modes ``rolling`` (C_rr, F = C_rr·M·g) and
    ``drag_area`` (C_d·A in m², F = ½ρ C_d A v², ρ = 1.2 kg/m³) push against the chassis's forward
    motion (at its centre of mass)."""

    mode: str = "servo"
    power: float = 0.0
    rolling: float = 0.0
    drag_area: float = 0.0

    @property
    def resists(self) -> bool:
        return self.rolling > 0 or self.drag_area > 0

    def torques(self, force, spin, radius, sign, driven) -> np.ndarray:
        """Torque mode: the spin torques ``[nsim, W]`` (about each hinge's own axis) for the force
        demand ``force [nsim]`` (N) — drive on the ``driven`` wheels within the power limit, brakes
        on every wheel; ``spin [nsim, W]`` the hinges' velocities, ``radius``, ``sign`` per wheel
        (:class:`~mjx_vehicle.plants.car_geometry.Wheels`)."""
        rolling = spin * sign  # forward-rolling positive
        if self.power > 0:
            speed = np.mean(np.abs(rolling[:, driven]) * radius[driven], -1)
            force = np.minimum(force, self.power / np.maximum(speed, 1.0))
        drive = np.where(driven, np.maximum(force, 0.0)[:, None] / driven.sum(), 0.0)
        brake = np.minimum(force, 0.0)[:, None] / len(sign) * np.tanh(rolling / 0.5)
        return (drive + brake) * radius * sign

    def resistance(self, mass: float, speed: np.ndarray) -> np.ndarray:
        """Rolling resistance and aerodynamic drag ``[nsim]`` (N, against the forward ``speed``)."""
        rolling = self.rolling * mass * GRAVITY * np.tanh(speed / 0.1)
        return rolling + 0.5 * AIR_DENSITY * self.drag_area * speed * np.abs(speed)


def torque_drive(model: mujoco.MjModel, geometry: CarGeometry) -> None:
    """Switch ``model``'s drive actuators off (no gain, no bias: their speed servos exert nothing),
    for the ``torque`` drivetrain, which applies the wheel torques itself."""
    for act in geometry.drive_actuators:
        model.actuator_gainprm[act, :] = 0.0
        model.actuator_biasprm[act, :] = 0.0
