"""The compiled tyre substep: :class:`CompiledTyres` packs a :class:`~mjx_vehicle.plants.car_physics.CarPhysics`'s
tyre settings once and calls ``_tyre_kernel.wrench`` (C, built with the package: ``setup.py``) at every
substep in place of :meth:`~mjx_vehicle.plants.car_contact.TyreContact._tyre_wrench_numpy`.

The kernel is the numpy form written out per wheel, each expression in the same order, so that
the two agree to rounding everywhere and to the bit where numpy's transcendental functions are
libm's (x86-64 without AVX-512, this project's machines); ``tests/test_tyre_kernel.py`` checks
both. Why: one car's numpy tyre step is a few hundred calls on 4-element arrays, 93% of a car
step; the kernel makes a car step several times faster (``mjx-vehicle bench``'s plant rows).
Without a built kernel (a source tree that was never installed) the numpy form runs, and
:data:`AVAILABLE` says so.
"""

from __future__ import annotations

import numpy as np

try:
    from mjx_vehicle.plants import _tyre_kernel
except ImportError:  # not built: the numpy form
    _tyre_kernel = None

AVAILABLE = _tyre_kernel is not None

CONSTS = (
    "h", "relaxation", "low_speed", "damp_x", "damp_y", "k_radial", "c_radial", "radial", "road", "grip",
    "d0", "d1", "d2", "p_hx1", "p_vx1", "r_bx1", "r_bx2", "r_by1", "r_by2", "r_hy1", "r_vy4", "r_vy5", "r_vy6",
    "mu_x", "mu_y", "b_x", "b_y", *(f"c{i}" for i in range(6)), *(f"e{i}" for i in range(6)),
    *(f"t_{k}" for k in ("x0", "y0", "inv0", "inv1", "umax", "vmax", "ncol")),
    *(f"g_{k}" for k in ("x0", "y0", "inv0", "inv1", "umax", "vmax", "ncol")),
)  # fmt: skip
"""The layout of the kernel's ``consts`` (its enum ``K_*``)."""
DRIFT = CONSTS.index("d0")
EMPTY = np.zeros(0)


def _grid(terrain) -> tuple[dict[str, float], np.ndarray]:
    """A :class:`~mjx_vehicle.plants.terrain.Terrain`'s lookup constants, as ``Terrain._cells``
    computes them, and its heights (flat); zeros and no heights for None."""
    if terrain is None:
        return {k: 0.0 for k in ("x0", "y0", "inv0", "inv1", "umax", "vmax", "ncol")}, EMPTY
    nrow, ncol = terrain.heights.shape
    consts = {
        "x0": terrain.offset[0] - terrain.half[0],
        "y0": terrain.offset[1] - terrain.half[1],
        "inv0": 1.0 / terrain.step[0],
        "inv1": 1.0 / terrain.step[1],
        "umax": ncol - 1 - 1e-9,
        "vmax": nrow - 1 - 1e-9,
        "ncol": float(ncol),
    }
    return consts, np.ascontiguousarray(terrain.heights, dtype=float).ravel()


class CompiledTyres:
    """``physics``'s tyre wrench by the kernel: calling it at time ``t`` does what
    ``physics._tyre_wrench_numpy(t)`` does (the wrenches ``[nsim, W, 6]``, the deflections advanced,
    on a terrain the loads, and the tyre force, contact, slip, rolling speed and grip it records)."""

    def __init__(self, physics):
        if not AVAILABLE:
            raise RuntimeError("the tyre kernel is not built (pip install -e . builds it)")
        if len(CONSTS) != _tyre_kernel.CONSTS:
            raise RuntimeError(f"the tyre kernel holds {_tyre_kernel.CONSTS} constants, this module {len(CONSTS)}")
        self.physics = physics
        tm, f, w = physics.tyres, physics._formula, physics.geometry.wheels
        p, nw = f.p, len(w.bodies)
        terrain, heights = _grid(physics.terrain if physics.radial else None)
        grip, grips = _grid(physics.grip)
        values = {
            "h": physics.h, "relaxation": tm.relaxation, "low_speed": tm.low_speed,
            "damp_x": tm.damping[0], "damp_y": tm.damping[1],
            "k_radial": tm.radial_stiffness, "c_radial": tm.radial_damping,
            "radial": float(physics.radial), "road": float(physics.road), "grip": float(physics.grip is not None),
            "d0": 0.0, "d1": 0.0, "d2": 0.0,
            **{name: getattr(p, name) for name in ("p_hx1", "p_vx1", "r_bx1", "r_bx2", "r_by1", "r_by2", "r_hy1",
                                                    "r_vy4", "r_vy5", "r_vy6")},
            "mu_x": f.mu_x, "mu_y": f.mu_y, "b_x": f.b_x, "b_y": f.b_y,
            **{f"c{i}": f.c[i] for i in range(6)}, **{f"e{i}": f.e[i] for i in range(6)},
            **{f"t_{k}": v for k, v in terrain.items()}, **{f"g_{k}": v for k, v in grip.items()},
        }  # fmt: skip
        self.consts = np.array([values[name] for name in CONSTS], dtype=float)
        self.wheel = np.ascontiguousarray(
            [np.broadcast_to(np.asarray(v, dtype=float), (nw,)) for v in (w.sign, w.radius, f.r_hx1, f.r_by3, f.r_vy1)]
        )
        self.index = np.array([*w.geoms, *w.joints, *w.bodies, w.root, physics.geometry.rear_axle], dtype=np.int64)
        self.heights, self.grips = heights, grips
        self.fields = tuple(physics.bound(n) for n in ("geom_xpos", "xaxis", "cvel", "subtree_com", "site_xpos"))
        self.xipos = physics.bound("xipos")
        n = physics.nsim
        self.wrench = np.zeros((n, nw, 6))
        self.rolling = np.zeros((n, nw))
        self.grip = np.zeros((n, nw)) if physics.grip is not None else EMPTY

    def __call__(self, t: float) -> np.ndarray:
        ph = self.physics
        if ph.road:
            self.consts[DRIFT : DRIFT + 3] = ph._drift_now(t)
        normal = ph._ground_normal if ph.radial else EMPTY
        _tyre_kernel.wrench(
            self.consts, self.wheel, self.index, *self.fields, self.xipos, normal, self.heights, self.grips,
            ph.deflection, ph.load, self.wrench, ph.tyre_force, ph.tyre_contact, ph.tyre_slip, self.rolling, self.grip,
        )  # fmt: skip
        ph._rolling, ph._grip = self.rolling, (self.grip if ph.grip is not None else None)
        return self.wrench
