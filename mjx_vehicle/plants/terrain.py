"""The ground under a MuJoCo car: flat (the file's floor), or a MuJoCo height field (``hfield``)
that replaces the file's ``floor`` geom — built-in hills, a uniform grade or bank, or a user's map
(a PNG or a ``.npy`` array) — with the same surface's height and normal for the plant's own use:
placing the car on the ground at reset, the tyres' contact frames, the road's moving surface, and
the overlays of a video.

A height field is a grid of heights ``H[r, c]`` at ``x = −R_x + c·Δx``, ``y = −R_y + r·Δy`` (row r
along y), triangulated by MuJoCo with the diagonal from (r, c) to (r + 1, c + 1); :meth:`Terrain.height`
is that triangulated surface (the one MuJoCo's collisions and rays see, checked against ``mj_ray``
in the tests). :meth:`Terrain.normal` is smooth instead: the bilinear interpolant of the grid's
central-difference gradient, so that a tyre's frame does not jump from facet to facet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path as FilePath

import mujoco
import numpy as np

from mjx_vehicle.errors import UsageError

BUILT_IN = ("hills", "plane")
"""``hills``: a random field of plane waves of wavelength λ (:class:`Hills`), its peak at most A
and its steepest grade at most G, drawn from a realisation seed; ``plane``: level; both tilted by
``plant.terrain_slope``. Anything else is a file."""
HILL_WAVES = 4  # plane waves in a realisation of the hills
FIXED = -1  # the realisation seed of the fixed hills (the paper's protocol; plants built outside an episode)
_STREAM = 0x7E22A1  # the hills' own generator stream: [seed, _STREAM], or [_STREAM] for the fixed ones
FLOOR = "floor"
HFIELD = "mjxv_terrain"
BASE_DEPTH = 1.0  # m of solid ground under the lowest point of the height field


@dataclass(frozen=True)
class TerrainSpec:
    """What ``[plant]`` says of the ground (see ``MujocoCarOptions``)."""

    terrain: str = ""
    height: float = 0.5
    wavelength: float = 40.0
    slope: tuple[float, float] = (0.0, 0.0)
    size: float = 200.0
    grid: float = 1.0
    grade: float = 0.0
    seed: int = FIXED


@dataclass(frozen=True)
class Hills:
    """One realisation of the random hills: h(x, y) = a·Σᵢ cos(k dᵢ·(x, y) + φᵢ) over N =
    :data:`HILL_WAVES` plane waves of wavenumber k = 2π/λ, with directions dᵢ spread over the
    half-circle (ψ₀ + iπ/N, each jittered by ±π/4N, ψ₀ uniform) and phases φᵢ uniform, all drawn
    from the realisation seed; a is the largest amplitude at which, over the grid, the peak |h| is
    at most the height A and the steepest grade |∇h| at most G (``grade``; 0: no bound but A's):
    one of the two bounds is attained. (Four waves of one wavelength have a steepest grade near
    0.7·2πA/λ at peak A; the former hills A·cos(2πx/L)·cos(2πy/L) were two waves of wavelength
    L/√2, of steepest grade 2πA/L.)

    Attributes:
        amplitude: a (m); k: the wavenumber (rad/m); directions: ``[N, 2]`` unit vectors; phases: ``[N]`` (rad).
    """

    amplitude: float
    k: float
    directions: np.ndarray
    phases: np.ndarray

    @classmethod
    def draw(cls, spec: TerrainSpec) -> Hills:
        """The hills of ``spec`` (height, wavelength, grade, size, grid) for its realisation ``seed``
        (≥ 0: that seed's; :data:`FIXED`: the one fixed realisation)."""
        if not spec.wavelength > 0:
            raise UsageError(f"plant.terrain_wavelength must be > 0, got {spec.wavelength}")
        if not spec.grade >= 0:
            raise UsageError(f"plant.terrain_grade must be ≥ 0 (0: no bound), got {spec.grade}")
        rng = np.random.default_rng([_STREAM] if spec.seed < 0 else [spec.seed, _STREAM])
        n = HILL_WAVES
        psi = rng.uniform(0.0, math.pi) + math.pi * np.arange(n) / n + rng.uniform(-1.0, 1.0, n) * math.pi / (4 * n)
        unit = cls(1.0, 2 * math.pi / spec.wavelength, np.column_stack((np.cos(psi), np.sin(psi))),
                   rng.uniform(0.0, 2 * math.pi, n))  # fmt: skip
        x, y = _grid(spec.size, spec.grid)
        peak = float(np.abs(unit.height(x, y)).max())
        steepest = float(np.linalg.norm(unit.gradient(x, y), axis=-1).max())
        amplitude = abs(spec.height) / peak if peak > 0 else 0.0
        if spec.grade > 0 and steepest > 0:
            amplitude = min(amplitude, spec.grade / steepest)
        return cls(amplitude, unit.k, unit.directions, unit.phases)

    def _waves(self, x, y):
        """Each wave's argument k dᵢ·(x, y) + φᵢ (one array of the points' shape per wave) and dᵢ."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        for d, phi in zip(self.directions, self.phases, strict=True):
            yield self.k * (x * d[0] + y * d[1]) + phi, d

    def height(self, x, y) -> np.ndarray:
        """h (m) at (x, y) (arrays of one shape)."""
        return self.amplitude * sum(np.cos(arg) for arg, _ in self._waves(x, y))

    def gradient(self, x, y) -> np.ndarray:
        """(∂h/∂x, ∂h/∂y) ``[..., 2]`` at (x, y)."""
        return -self.amplitude * self.k * sum(np.sin(arg)[..., None] * d for arg, d in self._waves(x, y))


class Terrain:
    """A height field ``heights [nrow, ncol]`` (m, row r at y = −half[1] + r·Δy) over
    [−half[0], half[0]] × [−half[1], half[1]] about ``offset`` (the height field geom's x, y)."""

    def __init__(self, heights: np.ndarray, half: tuple[float, float], offset: tuple[float, float] = (0.0, 0.0)):
        heights = np.asarray(heights, dtype=float)
        if heights.ndim != 2 or min(heights.shape) < 2 or not np.isfinite(heights).all():
            raise UsageError(f"a terrain needs a finite 2-D grid of at least 2×2 heights, got shape {heights.shape}")
        self.heights = heights
        self.half = (float(half[0]), float(half[1]))
        self.offset = (float(offset[0]), float(offset[1]))  # where the grid's centre lies
        nrow, ncol = heights.shape
        self.step = (2 * self.half[0] / (ncol - 1), 2 * self.half[1] / (nrow - 1))
        gy, gx = np.gradient(heights, self.step[1], self.step[0])
        self._grad = np.stack((gx, gy), -1)  # [nrow, ncol, 2]

    # ------------------------------------------------------------------------------ building

    @classmethod
    def build(cls, spec: TerrainSpec) -> Terrain | None:
        """The terrain ``spec`` describes, or None for the file's own (flat) floor."""
        sx, sy = spec.slope
        if not spec.terrain and sx == 0 and sy == 0:
            return None
        if spec.terrain in ("", "plane", "hills"):
            x, y = _grid(spec.size, spec.grid)
            heights = np.zeros_like(x)
            if spec.terrain == "hills":
                heights = Hills.draw(spec).height(x, y)
            return cls(heights + sx * x + sy * y, (spec.size, spec.size))
        heights = read_map(FilePath(spec.terrain), spec.height)
        nrow, ncol = heights.shape
        half = _map_half(heights.shape, spec.size)
        xs = np.linspace(-half[0], half[0], ncol)
        ys = np.linspace(-half[1], half[1], nrow)
        return cls(heights + sx * xs[None] + sy * ys[:, None], half)

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> Terrain | None:
        """The terrain of a compiled car whose floor is a height field (the one :meth:`install`
        made, or the file's own), as MuJoCo holds it; None when no geom is a height field."""
        geoms = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_HFIELD)
        if not len(geoms):
            return None
        g = int(geoms[0])
        if not np.allclose(model.geom_quat[g], [1.0, 0.0, 0.0, 0.0]):
            raise UsageError("a height-field floor must not be rotated (its geom's quat must be 1 0 0 0)")
        h = int(model.geom_dataid[g])
        nrow, ncol = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
        size = model.hfield_size[h]
        adr = int(model.hfield_adr[h])
        data = np.asarray(model.hfield_data[adr : adr + nrow * ncol], dtype=float).reshape(nrow, ncol)
        return cls(data * size[2] + model.geom_pos[g, 2], (size[0], size[1]), tuple(model.geom_pos[g, :2]))

    def install(self, spec: mujoco.MjSpec) -> None:
        """Make the spec's ground (the world geom named ``floor``, else its only plane) this height
        field (its material, friction and collision bits kept), as MuJoCo holds heights: normalised
        to [0, 1] over ``size[2]`` above the geom."""
        floors = [g for g in spec.worldbody.geoms if g.name == FLOOR]
        planes = [g for g in spec.worldbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE]
        floors = floors or (planes if len(planes) == 1 else [])
        if not floors:
            raise UsageError(
                f"plant.terrain replaces the ground: the plant xml needs a world geom named {FLOOR!r} or one plane"
            )
        if not np.isfinite(spec.stat.extent):  # the car's own scale: the camera's clipping planes follow it
            spec.stat.extent = spec.compile().stat.extent
        lo, hi = float(self.heights.min()), float(self.heights.max())
        span = max(hi - lo, 1e-6)
        field = spec.add_hfield()
        field.name = HFIELD
        field.nrow, field.ncol = self.heights.shape
        field.size = [self.half[0], self.half[1], span, BASE_DEPTH]
        field.userdata = ((self.heights - lo) / span).ravel().tolist()
        texture = spec.add_texture()
        texture.name, texture.type = HFIELD, mujoco.mjtTexture.mjTEXTURE_2D
        image = self.shaded()
        texture.height, texture.width, texture.nchannel = image.shape
        texture.data = image.tobytes()
        material = spec.add_material()
        material.name, material.texuniform, material.texrepeat = HFIELD, False, [1.0, 1.0]
        material.textures = ["", HFIELD] + [""] * (mujoco.mjtTextureRole.mjNTEXROLE - 2)  # the RGB role
        floor = floors[0]
        floor.type = mujoco.mjtGeom.mjGEOM_HFIELD
        floor.hfieldname, floor.material = HFIELD, HFIELD
        floor.pos = [0.0, 0.0, lo]

    def shaded(self, line: float = 10.0) -> np.ndarray:
        """The ground's picture ``[nrow, ncol, 3]`` uint8, one texel per grid point: a green (low) to
        tan (high) tint of the height, shaded by the slope under a light from the north-west, with
        darker lines every ``line`` m so that motion and scale show. Row 0 is the +y edge."""
        lo, hi = float(self.heights.min()), float(self.heights.max())
        level = (self.heights - lo) / (hi - lo) if hi > lo else np.zeros_like(self.heights)
        low, high = np.array([0.30, 0.42, 0.26]), np.array([0.66, 0.58, 0.42])
        rgb = low + level[..., None] * (high - low)
        g = self._grad
        n = np.concatenate((-g, np.ones((*g.shape[:-1], 1))), -1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        light = np.array([-0.4, 0.4, 0.82]) / np.linalg.norm([-0.4, 0.4, 0.82])
        rgb *= (0.55 + 0.6 * np.clip(n @ light, 0.0, 1.0))[..., None]
        nrow, ncol = self.heights.shape
        xs = np.linspace(-self.half[0], self.half[0], ncol) + self.offset[0]
        ys = np.linspace(-self.half[1], self.half[1], nrow) + self.offset[1]

        def on_line(v: np.ndarray, spacing: float) -> np.ndarray:  # within half a cell of a multiple of line
            return np.abs(v - line * np.round(v / line)) < 0.5 * spacing

        rgb[on_line(ys, self.step[1])[:, None] | on_line(xs, self.step[0])[None, :]] *= 0.7
        return np.ascontiguousarray((np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)[::-1])

    # ------------------------------------------------------------------------------ queries

    def _cells(self, x, y):
        """Each point's cell: the flat index of its (r, c) corner and its fractions (fu along x,
        fv along y) in the cell; points off the grid are clamped onto its edge."""
        nrow, ncol = self.heights.shape
        u = (np.asarray(x, dtype=float) - (self.offset[0] - self.half[0])) * (1.0 / self.step[0])
        v = (np.asarray(y, dtype=float) - (self.offset[1] - self.half[1])) * (1.0 / self.step[1])
        u = np.clip(u, 0.0, ncol - 1 - 1e-9)
        v = np.clip(v, 0.0, nrow - 1 - 1e-9)
        c, r = u.astype(int), v.astype(int)  # floor: u, v ≥ 0
        return r * ncol + c, u - c, v - r

    def height(self, x, y) -> np.ndarray:
        """The ground's height (m) at (x, y) (arrays of one shape), on MuJoCo's triangles; off the
        grid, that of its nearest edge."""
        i, fu, fv = self._cells(x, y)
        H, ncol = self.heights.ravel(), self.heights.shape[1]
        h00, h01, h10, h11 = H[i], H[i + 1], H[i + ncol], H[i + ncol + 1]
        lower = h00 + fu * (h01 - h00) + fv * (h11 - h01)  # the triangle (r, c), (r, c+1), (r+1, c+1)
        upper = h00 + fv * (h10 - h00) + fu * (h11 - h10)
        return np.where(fu >= fv, lower, upper)

    def gradient(self, x, y) -> np.ndarray:
        """(∂h/∂x, ∂h/∂y) ``[..., 2]``: the grid's central differences, interpolated bilinearly."""
        i, fu, fv = self._cells(x, y)
        G, ncol = self._grad.reshape(-1, 2), self.heights.shape[1]
        fu, fv = fu[..., None], fv[..., None]
        low = G[i] + fu * (G[i + 1] - G[i])
        high = G[i + ncol] + fu * (G[i + ncol + 1] - G[i + ncol])
        return low + fv * (high - low)

    def normal(self, x, y) -> np.ndarray:
        """The ground's upward unit normal ``[..., 3]`` at (x, y) (smooth, :meth:`gradient`)."""
        g = self.gradient(x, y)
        n = np.empty((*g.shape[:-1], 3))
        n[..., :2], n[..., 2] = -g, 1.0
        return n / np.sqrt(1.0 + g[..., 0] ** 2 + g[..., 1] ** 2)[..., None]


def grip_map(kind: str, low: float, size: float, grid: float, cell: float = 10.0) -> Terrain | None:
    """The road's friction as a function of position, a λ_μ factor on the tyres' own (a
    :class:`Terrain` read as a scalar field: ``.height(x, y)`` is the factor): "" — none;
    ``patches`` — a checkerboard of ``cell`` m squares at ``low`` and 1 (puddles every path
    crosses); or a map file as for the terrain (a PNG's grey level is the factor, white 1; a
    ``.npy`` array holds the factors), ±``size`` m along x, on a ``grid`` m grid for the built-in."""
    if not kind:
        return None
    if not 0 < low <= 1:
        raise UsageError(f"plant.grip_low must be in (0, 1], got {low}")
    if kind == "patches":
        x, y = _grid(size, grid)
        wet = (np.floor(x / cell) + np.floor(y / cell)) % 2 == 1
        return Terrain(np.where(wet, low, 1.0), (size, size))
    values = read_map(FilePath(kind), 1.0)
    if not (values > 0).all():
        raise UsageError(f"plant.grip {kind}: every friction factor must be > 0 (a PNG: no black)")
    return Terrain(values, _map_half(values.shape, size))


def _grid(size: float, grid: float) -> tuple[np.ndarray, np.ndarray]:
    """x, y ``[n, n]`` of a built-in field: a ``grid`` m grid out to ±``size`` m (rows along y)."""
    if not (size > 0 and grid > 0 and size / grid <= 2000):
        raise UsageError(
            f"plant.terrain_size and plant.terrain_grid must be > 0 with at most 4000 cells a side, got {size}, {grid}"
        )
    axis = np.linspace(-size, size, round(2 * size / grid) + 1)
    return np.meshgrid(axis, axis)


def _map_half(shape: tuple[int, int], size: float) -> tuple[float, float]:
    """A map's half-extents: ±``size`` m along x, square cells."""
    if not size > 0:
        raise UsageError(f"plant.terrain_size must be > 0, got {size}")
    nrow, ncol = shape
    return size, size * (nrow - 1) / (ncol - 1)


def floor_is_terrain(spec: mujoco.MjSpec) -> bool:
    """Whether the file's own ground is a height field."""
    return any(g.type == mujoco.mjtGeom.mjGEOM_HFIELD for g in spec.worldbody.geoms)


def read_map(file: FilePath, height: float) -> np.ndarray:
    """Heights (m) ``[nrow, ncol]``, row 0 along −y, from a map whose first row is its +y edge (the
    top of the picture) and whose first column is its −x edge: a PNG's grey level in [0, 1] times
    ``height`` (black 0, white ``height``), or a ``.npy`` array of heights in metres."""
    if not file.is_file():
        raise UsageError(f"plant.terrain / plant.grip: no built-in of that name and no file {file}")
    suffix = file.suffix.lower()
    try:
        if suffix == ".png":
            import matplotlib.image

            image = np.asarray(matplotlib.image.imread(str(file)), dtype=float)
            grey = image[..., :3].mean(-1) if image.ndim == 3 else image
            heights = grey * height
        elif suffix == ".npy":
            heights = np.load(file, allow_pickle=False)
        else:
            raise UsageError(f"plant.terrain file must be .png or .npy, got {file}")
    except (OSError, ValueError, SyntaxError) as exc:
        raise UsageError(f"cannot read plant.terrain {file}: {' '.join(str(exc).split())}") from None
    heights = np.asarray(heights, dtype=float)
    if heights.ndim != 2:
        raise UsageError(f"plant.terrain {file} must hold a 2-D grid of heights, got shape {heights.shape}")
    return heights[::-1]
