"""Control plans as splines over a few knots (MJPC's parameterisation): the sampling space of an
MPPI whose rollouts are expensive, where K samples of H per-step controls explore too little.

A plan is P knot values ``[P, 2]`` at times spread evenly over the horizon's H control steps
(knot j at step j·(H − 1)/(P − 1)); the per-step controls are a fixed linear map of them,
``U = B @ knots`` with ``B [H, P]``, because every interpolation here is linear in the knot values.
So sampling, weighting and the MPPI update work on the knots exactly as they do on per-step controls.
With a knot at every step (P = H) B is the identity for every interpolation: per-step controls.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline, interp1d

INTERPOLATIONS = ("zero", "linear", "cubic")
"""zero: each knot's value held until the next (zero-order hold); linear: straight lines between
knots; cubic: scipy's C² cubic spline through the knots (not-a-knot ends)."""


def knot_times(horizon: int, knots: int) -> np.ndarray:
    """The knots' times ``[P]`` in control steps from now: evenly spread over steps 0 … H − 1."""
    if knots == 1:
        return np.zeros(1)
    return np.linspace(0.0, horizon - 1.0, knots)


def spline_matrix(times: np.ndarray, query: np.ndarray, interpolation: str) -> np.ndarray:
    """``M [Q, P]`` with ``M @ values`` the spline through ``(times, values)`` at ``query`` (clipped
    to the knots' span, so that beyond the last knot the plan holds its last value)."""
    times = np.asarray(times, dtype=float)
    query = np.clip(np.asarray(query, dtype=float), times[0], times[-1])
    eye = np.eye(len(times))
    if len(times) == 1:
        return np.ones((len(query), 1))
    if interpolation == "zero":
        return interp1d(times, eye, kind="previous", axis=0)(query)
    if interpolation == "linear":
        return interp1d(times, eye, kind="linear", axis=0)(query)
    if interpolation == "cubic":
        return CubicSpline(times, eye, axis=0)(query)
    raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")


class SplinePlan:
    """The two fixed maps of a spline plan over H steps with P knots.

    Attributes:
        basis: ``[H, P]``, knot values → per-step controls.
        shift: ``[P, P]``, knot values → the knot values one control period later: the same
            spline evaluated at the knots' times + 1 step (the time-shifted warm start).
    """

    def __init__(self, horizon: int, knots: int, interpolation: str):
        times = knot_times(horizon, knots)
        self.horizon, self.knots, self.interpolation = horizon, knots, interpolation
        self.basis = spline_matrix(times, np.arange(horizon, dtype=float), interpolation)
        self.shift = spline_matrix(times, times + 1.0, interpolation)
