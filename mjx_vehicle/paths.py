"""Time-parameterised reference paths: ellipse, sine-wave, figure-8 (paper Section IV) and CSV files.

A path is a position ``p(t) = (x(t), y(t))`` with its first two time derivatives; heading, speed and
curvature follow from them. The built-in paths are sized so that the car can follow them within the
paper's limits (a_max = 2 m/s², L = 2.5 m): a lap lasts 30 s, the speed stays in 2–5 m/s, the
tangential acceleration below 0.8 m/s² and the tightest radius of curvature is ≥ 5 m (steering
≤ 0.46 rad), gentle enough for the MuJoCo car's tyres as well.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path as FilePath

import numpy as np
from scipy.interpolate import CubicSpline, make_smoothing_spline

from mjx_vehicle.conventions import SPEED
from mjx_vehicle.errors import UsageError
from mjx_vehicle.registry import Registry

Curve = Callable[[np.ndarray], np.ndarray]
"""``t [N] (s) -> [N, 2]``: position, velocity or acceleration."""


class Path:
    """A reference trajectory ``t ↦ (x, y)`` with derivatives.

    Args:
        name: a label for logs and plots.
        position, velocity, acceleration: curves ``t [N] -> [N, 2]`` (m, m/s, m/s²).
        t_end: the last time at which the path is defined (s); queries beyond it hold the end
            point at zero speed. ``None`` for paths defined for all t ≥ 0.
    """

    def __init__(self, name: str, position: Curve, velocity: Curve, acceleration: Curve, t_end: float | None = None):
        self.name = name
        self._position = position
        self._velocity = velocity
        self._acceleration = acceleration
        self.t_end = t_end

    def lap_time(self, duration: float) -> float:
        """How long an evaluation lap of ``duration`` seconds tracks this path: ``duration``, or
        ``t_end`` where the path ends sooner (a CSV path driven faster). A lap stops where its path
        does: beyond ``t_end`` the reference stands still, a stop from full speed in one step that
        no car can follow, and its error would outweigh the whole path's."""
        return duration if self.t_end is None else min(duration, self.t_end)

    def _clip(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float).reshape(-1)
        if self.t_end is None:
            return t, np.ones_like(t)
        inside = (t <= self.t_end).astype(float)
        return np.clip(t, 0.0, self.t_end), inside

    def position(self, t) -> np.ndarray:
        """Reference position ``[N, 2]`` (m) at times ``t [N]`` (s)."""
        tc, _ = self._clip(t)
        return self._position(tc)

    def sample(self, t) -> np.ndarray:
        """Reference ``[N, 4] = (x, y, θ, v)`` (m, m, rad, m/s) at times ``t [N]`` (s).

        θ is the direction of travel in (−π, π], v the speed along the path.
        """
        tc, inside = self._clip(t)
        p = self._position(tc)
        dp = self._velocity(tc)
        yaw = np.arctan2(dp[:, 1], dp[:, 0])
        speed = np.hypot(dp[:, 0], dp[:, 1]) * inside
        return np.column_stack((p, yaw, speed))

    def curvature(self, t) -> np.ndarray:
        """Signed curvature κ [N] (1/m), positive when turning left."""
        tc, _ = self._clip(t)
        d1, d2 = self._velocity(tc), self._acceleration(tc)
        speed = np.maximum(np.hypot(d1[:, 0], d1[:, 1]), 1e-9)
        return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3

    def initial_state(self, wheelbase: float) -> np.ndarray:
        """The state ``[5]`` that starts exactly on the path: position, heading, speed, and the
        steering angle ``atan(L κ)`` that matches the path's curvature at t = 0."""
        ref = self.sample(np.zeros(1))[0]
        steer = math.atan(wheelbase * float(self.curvature(np.zeros(1))[0]))
        return np.array([*ref[: SPEED + 1], steer])  # (x, y, θ, v) are the state's first four

    def faster(self, scale: float) -> Path:
        """The same curve driven ``scale`` times faster: p(scale·t), speeds × scale, lateral and
        tangential accelerations × scale² (1 returns this path)."""
        if scale == 1.0:
            return self
        s = float(scale)
        return Path(
            self.name,
            lambda t: self._position(s * t),
            lambda t: s * self._velocity(s * t),
            lambda t: s * s * self._acceleration(s * t),
            t_end=None if self.t_end is None else self.t_end / s,
        )

    def shifted(self, t0: float) -> Path:
        """The same path started ``t0`` seconds in: p(t0 + t) (0 returns this path)."""
        if t0 == 0.0:
            return self
        d = float(t0)
        return Path(
            self.name,
            lambda t: self._position(d + t),
            lambda t: self._velocity(d + t),
            lambda t: self._acceleration(d + t),
            t_end=None if self.t_end is None else max(self.t_end - d, 0.0),
        )

    def polyline(self, t0: float, t1: float, step: float = 0.01) -> np.ndarray:
        """Dense points ``[M, 2]`` of the path between t0 and t1, for nearest-point projection."""
        if self.t_end is not None:
            t1 = min(t1, self.t_end)
        n = max(2, math.ceil((t1 - t0) / step) + 1)
        return self.position(np.linspace(t0, t1, n))

    def projector(self, t0: float, t1: float) -> Callable[[np.ndarray], np.ndarray]:
        """A function ``points [N, 2] -> distance [N]`` (m) to the nearest point of the path
        between t0 and t1: exact point-to-segment distance against a 0.01 s polyline
        (:func:`segment_distance`)."""
        return segment_distance(self.polyline(t0, t1))

    def cross_track(self, points: np.ndarray, t0: float, t1: float) -> np.ndarray:
        """Distance [N] (m) from each of ``points [N, 2]`` to the path between t0 and t1."""
        return self.projector(t0, t1)(points)


def segment_distance(line: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``points [N, 2] -> [N]``: each point's distance to the nearest of the segments of the
    polyline ``line [M, 2]``. Exact, and the same numbers as taking every segment: a k-d tree
    (scipy's) gives each point's nearest vertex at d₀, an upper bound; the nearest segment's
    closest point lies within half a segment (≤ L/2) of one of its ends, so that end is within
    d₀ + L/2 of the point, and only the segments at the vertices that near are measured (one
    lookup per step of an episode; every segment of a 3 000-segment lap, 0.6 ms a point, was a
    tenth of an episode's time)."""
    from scipy.spatial import cKDTree

    a, ab = line[:-1], np.diff(line, axis=0)
    ab2 = np.maximum((ab**2).sum(-1), 1e-18)
    reach = 0.5 * float(np.sqrt(ab2.max())) * (1.0 + 1e-9) + 1e-12
    tree, last = cKDTree(line), len(a) - 1

    def to_segments(p: np.ndarray, seg: np.ndarray) -> np.ndarray:
        s = np.clip(((p - a[seg]) * ab[seg]).sum(-1) / ab2[seg], 0.0, 1.0)
        return np.sqrt(((p - a[seg] - s[..., None] * ab[seg]) ** 2).sum(-1))

    def distance(points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if not len(points):
            return np.empty(0)
        if not np.isfinite(points).all():  # no tree query for a point that is not one
            return np.array([to_segments(p, np.arange(len(a))).min() for p in points])
        bound, _ = tree.query(points)
        near = tree.query_ball_point(points, bound + reach)
        counts = np.fromiter(map(len, near), int, len(points))
        vertex = np.concatenate(near).astype(int)
        owner = np.repeat(np.arange(len(points)), counts)  # the segments on either side of each such vertex
        before, after = np.clip(vertex - 1, 0, last), np.minimum(vertex, last)
        d = np.minimum(to_segments(points[owner], before), to_segments(points[owner], after))
        out = np.full(len(points), np.inf)
        np.minimum.at(out, owner, d)
        return out

    return distance


PATHS: Registry[Callable[[], Path]] = Registry("path", group="mjx_vehicle.paths")
LAP_TIME = 30.0  # s, one lap of the ellipse and the figure-8; three wavelengths of the sine


@PATHS.register("ellipse", "ellipse, semi-axes 15 m × 10 m, one lap in 30 s (2.1–3.1 m/s, radius ≥ 6.7 m)")
def ellipse(a: float = 15.0, b: float = 10.0, lap_time: float = LAP_TIME) -> Path:
    w = 2.0 * math.pi / lap_time

    def pos(t):
        return np.column_stack((a * np.cos(w * t), b * np.sin(w * t)))

    def vel(t):
        return np.column_stack((-a * w * np.sin(w * t), b * w * np.cos(w * t)))

    def acc(t):
        return np.column_stack((-a * w * w * np.cos(w * t), -b * w * w * np.sin(w * t)))

    return Path("ellipse", pos, vel, acc)


@PATHS.register("sine", "sine wave, amplitude 3 m, wavelength 30 m, 3 m/s forward (radius ≥ 7.6 m)")
def sine(amplitude: float = 3.0, wavelength: float = 30.0, forward_speed: float = 3.0) -> Path:
    k = 2.0 * math.pi / wavelength

    def pos(t):
        x = forward_speed * t
        return np.column_stack((x, amplitude * np.sin(k * x)))

    def vel(t):
        x = forward_speed * t
        return np.column_stack((np.full_like(x, forward_speed), amplitude * k * forward_speed * np.cos(k * x)))

    def acc(t):
        x = forward_speed * t
        return np.column_stack((np.zeros_like(x), -amplitude * (k * forward_speed) ** 2 * np.sin(k * x)))

    return Path("sine", pos, vel, acc)


@PATHS.register("figure8", "figure-8 x=20 sin(ωt), y=6 sin(2ωt), one lap in 30 s (2.4–4.9 m/s, radius ≥ 5 m)")
def figure8(a: float = 20.0, b: float = 6.0, lap_time: float = LAP_TIME) -> Path:
    w = 2.0 * math.pi / lap_time

    def pos(t):
        return np.column_stack((a * np.sin(w * t), b * np.sin(2.0 * w * t)))

    def vel(t):
        return np.column_stack((a * w * np.cos(w * t), 2.0 * b * w * np.cos(2.0 * w * t)))

    def acc(t):
        return np.column_stack((-a * w * w * np.sin(w * t), -4.0 * b * w * w * np.sin(2.0 * w * t)))

    return Path("figure8", pos, vel, acc)


def load_csv_path(file: str | FilePath) -> Path:
    """A path from a CSV file with header ``t,x,y`` (s, m, m).

    Heading and speed come from a smoothing spline through the points (a cubic interpolating
    spline when there are only 4). Raises :class:`UsageError` for a missing file, missing columns,
    fewer than 4 rows, non-finite values or times that do not increase strictly.
    """
    file = FilePath(file)
    if not file.is_file():
        raise UsageError(f"path file not found: {file}")
    try:
        with file.open(encoding="utf-8-sig") as fh:  # a spreadsheet's byte-order mark is not part of "t"
            header = [h.strip() for h in fh.readline().strip().split(",")]
            rows = [line for line in fh if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read path file {file}: {exc}") from None
    missing = [c for c in ("t", "x", "y") if c not in header]
    if missing:
        raise UsageError(f"path file {file}: header must name columns t,x,y; missing {','.join(missing)}")
    cols = [header.index(c) for c in ("t", "x", "y")]
    try:
        data = np.array([[float(line.split(",")[c]) for c in cols] for line in rows], dtype=float)
    except (ValueError, IndexError):
        raise UsageError(f"path file {file}: every row needs numeric t,x,y values") from None
    if len(data) < 4:
        raise UsageError(f"path file {file}: needs at least 4 rows, has {len(data)}")
    if not np.isfinite(data).all():
        raise UsageError(f"path file {file}: contains NaN or infinite values")
    t, xy = data[:, 0], data[:, 1:]
    if not (np.diff(t) > 0).all():
        raise UsageError(f"path file {file}: column t must increase strictly")
    try:
        with np.errstate(all="ignore"):  # a degenerate fit overflows inside scipy: refused here, not warned of
            if len(t) >= 5:
                splines = [make_smoothing_spline(t, xy[:, i]) for i in range(2)]
            else:
                splines = [CubicSpline(t, xy[:, i]) for i in range(2)]
            if not all(np.isfinite(s(t)).all() for s in splines):
                raise ValueError("the fit is not finite")
    except ValueError as exc:  # scipy's "ill-posed" (times 1e-9 s apart), a singular system (LinAlgError)
        raise UsageError(f"path file {file}: no smoothing spline fits these points ({exc})") from None
    d1 = [s.derivative() for s in splines]
    d2 = [s.derivative() for s in d1]
    t0 = float(t[0])

    def curve(fns):
        return lambda q: np.column_stack([f(q + t0) for f in fns])

    return Path(file.stem, curve(splines), curve(d1), curve(d2), t_end=float(t[-1] - t0))
