"""The sinusoidal disturbance δ(t) of the paper (Section IV-A).

    δ(t) = [A_x sin(ω_x t + φ_x), A_y cos(ω_y t + φ_y), A_θ sin(ω_θ t + φ_θ), 0, 0]

On the kinematic plant δ(t) is added to the state derivative (m/s, m/s, rad/s). On a physics plant
there are three modes:

- ``road``: the road moves under the tyres with velocity δ_xy(t) and turns at δ_θ(t) about the rear
  axle, so a car that rolls without slipping gains exactly the drift δ(t) (on the kinematic plant
  this is the same as adding δ to ẋ);
- ``velocity`` (a gust): the chassis wrench that makes a *free* body gain exactly the drift δ(t)
  (a car whose tyres grip absorbs most of it);
- ``force`` (a gust): the amplitudes read directly as N, N, N·m.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mjx_vehicle.errors import UsageError

MODES = ("velocity", "road", "force")


@dataclass(frozen=True)
class Disturbance:
    """δ(t) with amplitudes ``A`` (m/s, m/s, rad/s in velocity mode), angular frequencies ``ω``
    (rad/s) and phases ``φ`` (rad), each ordered (x, y, θ). ``random_phase`` adds a seeded random
    offset to each phase (see :meth:`realize`)."""

    enabled: bool = True
    mode: str = "velocity"
    amplitude: tuple[float, float, float] = (1.0, 1.0, 0.3)
    omega: tuple[float, float, float] = (0.5, 0.5, 0.5)
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)
    random_phase: bool = False

    def __post_init__(self):
        if self.mode not in MODES:
            raise UsageError(f"disturbance.mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if any(w < 0 for w in self.omega):
            raise UsageError(f"disturbance.omega must be ≥ 0, got {list(self.omega)}")

    def realize(self, seed: int) -> Disturbance:
        """The δ(t) an episode with this seed sees. With ``random_phase`` each phase gets an
        offset drawn uniformly from [0, 2π) by a generator seeded with ``seed`` (so seeds are
        different disturbance realisations, and the oracle sees the same one as the plant)."""
        if not self.random_phase:
            return self
        offsets = np.random.default_rng([seed, 0x5EED]).uniform(0.0, 2.0 * math.pi, size=3)
        phase = tuple(float(p + o) for p, o in zip(self.phase, offsets, strict=True))
        return dataclasses.replace(self, phase=phase, random_phase=False)

    def drift(self, t: float) -> np.ndarray:
        """δ(t) as ``[5]``: added to ẋ = [ẋ, ẏ, θ̇, v̇, δ̇]."""
        out = np.zeros(5)
        if self.enabled:
            out[:3] = self.components(t)
        return out

    def drift_at(self, t) -> np.ndarray:
        """δ(t) ``[N, 5]`` at times ``t [N]`` (zeros when disabled)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        out = np.zeros((len(t), 5))
        if self.enabled:
            (ax, ay, ath), (wx, wy, wth), (px, py, pth) = self.amplitude, self.omega, self.phase
            out[:, 0] = ax * np.sin(wx * t + px)
            out[:, 1] = ay * np.cos(wy * t + py)
            out[:, 2] = ath * np.sin(wth * t + pth)
        return out

    def components(self, t: float) -> np.ndarray:
        """``[3]``: (δ_x, δ_y, δ_θ) at time t, ignoring ``enabled``."""
        (ax, ay, ath), (wx, wy, wth), (px, py, pth) = self.amplitude, self.omega, self.phase
        return np.array([ax * math.sin(wx * t + px), ay * math.cos(wy * t + py), ath * math.sin(wth * t + pth)])

    def components_rate(self, t: float) -> np.ndarray:
        """``[3]``: d/dt (δ_x, δ_y, δ_θ) at time t — what a velocity-mode wrench must produce."""
        (ax, ay, ath), (wx, wy, wth), (px, py, pth) = self.amplitude, self.omega, self.phase
        return np.array(
            [ax * wx * math.cos(wx * t + px), -ay * wy * math.sin(wy * t + py), ath * wth * math.cos(wth * t + pth)]
        )
