"""The compiled tyre substep (mjx_vehicle/plants/_tyre_kernel.c) against the numpy form it replaces
(``TyreContact._tyre_wrench_numpy``): two cars driven side by side under the same controls, one on
each, in every tyre branch — flat floor and terrain, road mode and gusts, a grip map, the servo and
torque drives — and K copies at once as the physics planner steps them. Where numpy's sin, cos,
atan, exp and expm1 are libm's (checked here), the kernel must give the same numbers to the bit;
elsewhere to rounding over a short run."""

import math

import numpy as np
import pytest

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.plants import tyre_kernel
from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant

P = VehicleParams()
ROAD = Disturbance(mode="road", amplitude=(0.5, 0.5, 0.15))
GUST = Disturbance(mode="velocity", amplitude=(0.5, 0.5, 0.15))
HILLS = {"terrain": "hills", "terrain_height": 1.0, "terrain_wavelength": 42.4, "terrain_grade": 0.105}
CARS = {
    "flat, road, servo": (ROAD, {}),
    "flat, gust, grip patches": (GUST, {"grip": "patches", "grip_low": 0.4, "friction": 0.8}),
    "hills, road, torque, suspension": (ROAD, {**HILLS, "suspension": 1.5, "drivetrain": "torque", "power": 6e4}),
    "hills, calm, grip patches, servo": (Disturbance(enabled=False), {**HILLS, "grip": "patches"}),
}


def libm_is_numpys() -> bool:
    """Whether numpy's transcendental functions give libm's bits here (they do without AVX-512)."""
    x = np.random.default_rng(0).standard_normal(20_000) * 3.0
    pairs = ((np.sin, math.sin), (np.cos, math.cos), (np.arctan, math.atan), (np.exp, math.exp), (np.expm1, math.expm1))
    return all(np.array_equal(f(x), [g(v) for v in x]) for f, g in pairs)


def controls(steps: int) -> np.ndarray:
    """A drive that speeds up, weaves and brakes: slip of both signs on every wheel."""
    k = np.arange(steps)
    rng = np.random.default_rng(3)
    return np.column_stack(
        (
            1.5 * np.sin(0.07 * k) + 0.3 * rng.standard_normal(steps),
            0.8 * np.sin(0.13 * k) + 0.2 * rng.standard_normal(steps),
        )
    )


def same(a, b, exact: bool) -> bool:
    return np.array_equal(a, b) if exact else np.allclose(a, b, rtol=1e-9, atol=1e-9)


def test_the_kernel_is_built():
    """The package's install builds it (setup.py), so the suite checks the code the study runs."""
    assert tyre_kernel.AVAILABLE


@pytest.mark.parametrize("name", CARS)
def test_the_kernel_drives_the_car_as_the_numpy_form(name):
    disturbance, options = CARS[name]
    cars = [MujocoCarPlant(P, disturbance, MujocoCarOptions(**options)) for _ in range(2)]
    cars[1].physics._compiled = None  # the numpy form
    exact, steps = libm_is_numpys(), 120
    start = np.array([0.0, 0.0, 0.3, 6.0, 0.05])
    for car in cars:
        car.reset(4, start)
    for u in controls(steps if exact else 20):
        states = [car.step(u) for car in cars]
        assert same(*states, exact), name
        for field in ("load", "deflection", "tyre_force", "tyre_contact", "tyre_slip"):
            assert same(*(getattr(car.physics, field) for car in cars), exact), field
    assert cars[0].physics._compiled is not None
    assert np.abs(cars[0].physics.tyre_slip).max() > 0.01  # the run did slip


def test_k_copies_step_as_one_each():
    """The physics planner's K copies: each copy's rollout by the kernel equals one car's by numpy."""
    disturbance, options = CARS["hills, road, torque, suspension"]
    plant = MujocoCarPlant(P, disturbance, MujocoCarOptions(**options))
    plant.reset(2, np.array([5.0, -3.0, 1.0, 5.0, 0.0]))
    many = plant.simulator(3, nthread=1)
    reference = plant.simulator(3, nthread=1)
    reference._one._compiled = None
    u = np.stack([controls(30) * s for s in (1.0, -0.5, 0.2)], 1)  # [H, 3, 2]
    out = many.rollout(u)
    exact = libm_is_numpys()
    for i in range(3):
        assert same(out[:, i : i + 1], reference.rollout(u[:, i : i + 1]), exact)
    assert not np.allclose(out[:, 0], out[:, 1])


def test_a_wrong_array_is_an_error_not_a_crash():
    plant = MujocoCarPlant(P, ROAD, MujocoCarOptions())
    plant.reset(0, np.array([0.0, 0.0, 0.0, 5.0, 0.0]))
    plant.step(np.array([0.1, 0.0]))
    kernel = plant.physics._compiled
    with pytest.raises(ValueError, match="tyre kernel"):
        kernel.wrench, kernel.rolling = np.zeros((1, 4, 6)), np.zeros(1)  # too short for 4 wheels
        kernel(0.0)
    kernel.rolling, kernel.consts = np.zeros((1, 4)), kernel.consts[:20]
    with pytest.raises(ValueError, match="consts"):
        kernel(0.0)
    kernel.consts = kernel.consts.astype(np.float32)
    with pytest.raises(TypeError, match="float64"):
        kernel(0.0)
