"""CommonRoad's Pacejka tyre formulas (``vehiclemodels/utils/tire_model.py``), vectorised with numpy.

Each function is a literal elementwise copy of its CommonRoad counterpart, quirks included, and broadcasts over
numpy arrays of any shape. Conventions (CommonRoad's, as ``vehicle_dynamics_mb.py`` uses them):

* ``kappa`` is the longitudinal slip ``s = 1 − R·ω/u``, positive when braking. ``longitudinal_pure`` negates it,
  so a driving wheel (``s < 0``) gets ``F_x > 0``. The combined-slip functions use ``s`` as given.
* ``alpha`` is the slip angle (rad): atan of lateral over longitudinal wheel-frame velocity. ``p_ky1 < 0``, so a
  positive ``alpha`` gives a negative ``F_y``.
* ``gamma`` is the camber (rad), ``F_z`` the vertical load (N); forces are in N in the wheel frame (x forward,
  y left). Turn slip is neglected and all Pacejka scaling factors are 1.

Library quirks kept: ``S_vx = p_vx1·F_z`` is added inside the sine (as an angle); the lateral shifts are scaled by
``sign(gamma)``, so they vanish at zero camber; the horizontal shift ``p_hx1`` gives a small ``F_x`` at ``s = 0``.
The pure-slip functions divide by ``F_z``, like the library; only ``combined_forces`` handles ``F_z ≤ 0``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import numpy as np

from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class TyreParams:
    """Pacejka coefficients, named as CommonRoad's ``TireParameters`` (see its comments for each meaning)."""

    p_cx1: float
    p_dx1: float
    p_dx3: float
    p_ex1: float
    p_kx1: float
    p_hx1: float
    p_vx1: float
    r_bx1: float
    r_bx2: float
    r_cx1: float
    r_ex1: float
    r_hx1: float
    p_cy1: float
    p_dy1: float
    p_dy3: float
    p_ey1: float
    p_ky1: float
    p_hy1: float
    p_hy3: float
    p_vy1: float
    p_vy3: float
    r_by1: float
    r_by2: float
    r_by3: float
    r_cy1: float
    r_ey1: float
    r_hy1: float
    r_vy1: float
    r_vy3: float
    r_vy4: float
    r_vy5: float
    r_vy6: float

    @classmethod
    def from_commonroad(cls, vehicle: int = 2) -> TyreParams:
        """The tyre data of CommonRoad vehicle 1–4 (all four share one tyre file)."""
        if vehicle not in (1, 2, 3, 4):
            raise UsageError(f"CommonRoad vehicle id must be 1, 2, 3 or 4, got {vehicle!r}")
        return cls(**_commonroad_tire(vehicle, tuple(f.name for f in fields(cls))))


@functools.cache
def _commonroad_tire(vehicle: int, names: tuple[str, ...]) -> dict[str, float]:
    """The tyre coefficients ``names`` of CommonRoad vehicle ``vehicle``, read once per process
    (the library parses its YAML files at every call: a quarter of a second, at every car built)."""
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

    tire = setup_vehicle_parameters(vehicle_id=vehicle).tire
    return {name: float(getattr(tire, name)) for name in names}


def _magic(b, c, e, x):
    """``C·atan(B·x − E·(B·x − atan(B·x)))``, the argument of the magic formula's sine or cosine."""
    return c * np.arctan(b * x - e * (b * x - np.arctan(b * x)))


def _peak(c: float, e: float) -> float:
    """Where ``sin(C·atan(x − E·(x − atan x)))`` first peaks: x − E·(x − atan x) = tan(π/2C)
    (increasing in x for E < 1; Newton from the linear guess); ∞ when C ≤ 1 (no peak)."""
    if c <= 1.0:
        return float("inf")
    target, x = np.tan(0.5 * np.pi / c), np.tan(0.5 * np.pi / c)
    for _ in range(50):
        x -= (x - e * (x - np.arctan(x)) - target) / (1.0 - e * x * x / (1.0 + x * x))
    return float(x)


def longitudinal_pure(kappa, gamma, fz, p: TyreParams, mu_scale=1.0) -> np.ndarray:
    """Pure-slip F_x (N), CommonRoad's ``formula_longitudinal``.

    Args:
        kappa: longitudinal slip s (1), positive when braking; gamma: camber (rad); fz: vertical load (N, ≠ 0);
            any broadcastable shapes. p: tyre coefficients.
        mu_scale: Pacejka's friction scaling λ_μ (1 in the library): it scales the peak D and leaves the
            slip stiffness K (the slope at zero slip) as it is.
    """
    kappa_x = -np.asarray(kappa, dtype=float) + p.p_hx1
    fz = np.asarray(fz, dtype=float)
    d_x = p.p_dx1 * (1 - p.p_dx3 * np.asarray(gamma, dtype=float) ** 2) * mu_scale * fz
    b_x = fz * p.p_kx1 / (p.p_cx1 * d_x)
    return d_x * np.sin(_magic(b_x, p.p_cx1, p.p_ex1, kappa_x) + fz * p.p_vx1)


def lateral_pure(alpha, gamma, fz, p: TyreParams, mu_scale=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Pure-slip F_y (N) and lateral friction mu_y (1), CommonRoad's ``formula_lateral``.

    Args:
        alpha: slip angle (rad); gamma: camber (rad); fz: vertical load (N, ≠ 0); any broadcastable shapes.
            p: tyre coefficients.
        mu_scale: Pacejka's λ_μ (1 in the library): it scales mu_y, hence the peak, not the cornering stiffness.
    """
    gamma = np.asarray(gamma, dtype=float)
    fz = np.asarray(fz, dtype=float)
    s_hy = np.sign(gamma) * (p.p_hy1 + p.p_hy3 * np.abs(gamma))
    s_vy = np.sign(gamma) * fz * (p.p_vy1 + p.p_vy3 * np.abs(gamma))
    mu_y = p.p_dy1 * (1 - p.p_dy3 * gamma**2) * mu_scale
    d_y = mu_y * fz
    b_y = fz * p.p_ky1 / (p.p_cy1 * d_y)
    f_y = d_y * np.sin(_magic(b_y, p.p_cy1, p.p_ey1, np.asarray(alpha, dtype=float) + s_hy)) + s_vy
    return f_y, mu_y


def longitudinal_combined(kappa, alpha, fx0, p: TyreParams) -> np.ndarray:
    """Combined-slip F_x (N) from the pure-slip ``fx0`` (N), CommonRoad's ``formula_longitudinal_comb``.

    Args:
        kappa: longitudinal slip s (1); alpha: slip angle (rad); fx0: pure-slip F_x (N); any broadcastable shapes.
            p: tyre coefficients.
    """
    b = p.r_bx1 * np.cos(np.arctan(p.r_bx2 * np.asarray(kappa, dtype=float)))
    d = fx0 / np.cos(_magic(b, p.r_cx1, p.r_ex1, p.r_hx1))
    return d * np.cos(_magic(b, p.r_cx1, p.r_ex1, np.asarray(alpha, dtype=float) + p.r_hx1))


def lateral_combined(kappa, alpha, gamma, mu_y, fz, fy0, p: TyreParams) -> np.ndarray:
    """Combined-slip F_y (N) from the pure-slip ``fy0`` and ``mu_y``, CommonRoad's ``formula_lateral_comb``.

    Args:
        kappa: longitudinal slip s (1); alpha: slip angle (rad); gamma: camber (rad); mu_y: lateral friction (1)
            from ``lateral_pure``; fz: vertical load (N); fy0: pure-slip F_y (N); any broadcastable shapes.
            p: tyre coefficients.
    """
    kappa = np.asarray(kappa, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    b = p.r_by1 * np.cos(np.arctan(p.r_by2 * (alpha - p.r_by3)))
    d = fy0 / np.cos(_magic(b, p.r_cy1, p.r_ey1, p.r_hy1))
    d_v = mu_y * np.asarray(fz, dtype=float) * (p.r_vy1 + p.r_vy3 * np.asarray(gamma, dtype=float))
    s_v = d_v * np.cos(np.arctan(p.r_vy4 * alpha)) * np.sin(p.r_vy5 * np.arctan(p.r_vy6 * kappa))
    return d * np.cos(_magic(b, p.r_cy1, p.r_ey1, kappa + p.r_hy1)) + s_v


def combined_forces(kappa, alpha, fz, p: TyreParams, gamma=0.0, mu_scale=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Combined-slip (F_x, F_y) (N, wheel frame), chained as CommonRoad's multi-body model does.

    Args:
        kappa: longitudinal slip s (1), positive when braking; alpha: slip angle (rad); fz: vertical load (N);
            any broadcastable shapes. ``fz ≤ 0`` (an airborne wheel) gives exactly zero forces.
        p: tyre coefficients. gamma: camber (rad), broadcastable.
        mu_scale: road friction relative to the tyre data's dry road (1.0 = as published), broadcastable:
            Pacejka's λ_μ in both directions — it scales the peak forces, not the slip stiffnesses.

    Returns:
        ``(F_x, F_y)``, each of the broadcast shape.
    """
    fz = np.asarray(fz, dtype=float)
    loaded = fz > 0
    fz_safe = np.where(loaded, fz, 1.0)
    fx0 = longitudinal_pure(kappa, gamma, fz_safe, p, mu_scale)
    fy0, mu_y = lateral_pure(alpha, gamma, fz_safe, p, mu_scale)
    f_x = longitudinal_combined(kappa, alpha, fx0, p)
    f_y = lateral_combined(kappa, alpha, gamma, mu_y, fz_safe, fy0, p)
    return np.where(loaded, f_x, 0.0), np.where(loaded, f_y, 0.0)


class MagicFormula:
    """:func:`combined_forces` at zero camber with its constants folded, for the hot loop of the
    MuJoCo car: the six magic-formula curves of combined slip are evaluated in one stacked pass.
    It equals ``combined_forces(kappa, alpha, fz, p, gamma=0, mu_scale)`` to rounding (a test checks
    it against CommonRoad's scalar functions).

    At zero camber the lateral shifts vanish and F_z cancels from the stiffness factors
    (K = p_k·F_z, D = μ·F_z, so B = p_k / (C·μ)).

    Args:
        p: tyre coefficients. mu_scale: Pacejka's λ_μ (see :func:`combined_forces`).
        mirror: None, or ±1 per tyre (the inputs' last axis): −1 makes a tyre the mirror image,
            F_x(κ, −α) and −F_y(κ, −α), by flipping the curve's asymmetric terms at zero camber
            (r_hx1, r_by3, r_vy1; the rest of the curve is even in α for F_x and odd for F_y).

    Attributes:
        peak_x: |s − p_hx1| at the pure-slip F_x peak D = μ_x·F_z (p_vx1's shift of the angle, 8e-6
            rad/N, neglected), at this λ_μ: a road of friction factor g peaks at g·peak_x (B ∝ 1/λ_μ).
    """

    def __init__(self, p: TyreParams, mu_scale: float = 1.0, mirror: np.ndarray | None = None):
        self.p = p
        m = 1.0 if mirror is None else np.asarray(mirror, dtype=float)
        self.r_hx1, self.r_by3, self.r_vy1 = m * p.r_hx1, m * p.r_by3, m * p.r_vy1
        self.mu_x = p.p_dx1 * mu_scale
        self.mu_y = p.p_dy1 * mu_scale
        self.b_x = p.p_kx1 / (p.p_cx1 * self.mu_x)
        self.b_y = p.p_ky1 / (p.p_cy1 * self.mu_y)
        # rows: pure F_x, pure F_y, combined F_x (numerator, denominator), combined F_y (numerator, denominator)
        self.c = np.array([p.p_cx1, p.p_cy1, p.r_cx1, p.r_cx1, p.r_cy1, p.r_cy1])
        self.e = np.array([p.p_ex1, p.p_ey1, p.r_ex1, p.r_ex1, p.r_ey1, p.r_ey1])
        self.peak_x = _peak(p.p_cx1, p.p_ex1) / self.b_x

    def __call__(
        self, kappa: np.ndarray, alpha: np.ndarray, fz: np.ndarray, grip: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(F_x, F_y) (N, wheel frame) for equal-shaped arrays ``kappa`` (CommonRoad's s), ``alpha``
        (rad) and ``fz`` (N, ≥ 0; an unloaded wheel gives zero force); ``grip``: a further λ_μ
        factor per element (a road whose friction varies; None: 1), which scales the peaks and
        leaves the cornering stiffness as it is, as ``mu_scale`` does."""
        p = self.p
        mu_x, mu_y, b_x, b_y = self.mu_x, self.mu_y, self.b_x, self.b_y
        if grip is not None:
            mu_x, mu_y, b_x, b_y = mu_x * grip, mu_y * grip, b_x / grip, b_y / grip
        b_xa = p.r_bx1 * np.cos(np.arctan(p.r_bx2 * kappa))
        b_yk = p.r_by1 * np.cos(np.arctan(p.r_by2 * (alpha - self.r_by3)))
        bx = np.stack(
            (
                b_x * (p.p_hx1 - kappa),
                b_y * alpha,
                b_xa * (alpha + self.r_hx1),
                b_xa * self.r_hx1,
                b_yk * (kappa + p.r_hy1),
                b_yk * p.r_hy1,
            )
        )
        shape = (6,) + (1,) * np.ndim(kappa)
        t = self.c.reshape(shape) * np.arctan(bx - self.e.reshape(shape) * (bx - np.arctan(bx)))
        pure_x = mu_x * fz * np.sin(t[0] + p.p_vx1 * fz)
        pure_y = mu_y * fz * np.sin(t[1])
        weight = np.cos(t[2:])
        s_v = mu_y * fz * self.r_vy1 * np.cos(np.arctan(p.r_vy4 * alpha)) * np.sin(p.r_vy5 * np.arctan(p.r_vy6 * kappa))
        return pure_x * (weight[0] / weight[1]), pure_y * (weight[2] / weight[3]) + s_v
