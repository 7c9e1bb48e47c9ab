import math

import numpy as np
import pytest
import torch

from mjx_vehicle.conventions import VehicleParams, wrap_angle
from mjx_vehicle.errors import UsageError


@pytest.mark.parametrize(
    ("angle", "expected"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (2 * math.pi + 0.1, 0.1),
        (-2 * math.pi - 0.1, -0.1),
        (1.5 * math.pi, -0.5 * math.pi),
    ],
)
def test_wrap_angle_float_numpy_torch_agree(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected, abs=1e-12)
    assert wrap_angle(np.array([angle]))[0] == pytest.approx(expected, abs=1e-12)
    assert wrap_angle(torch.tensor([angle], dtype=torch.float64))[0].item() == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_range_on_many_values():
    a = np.linspace(-50, 50, 100001)
    w = wrap_angle(a)
    assert (w > -math.pi).all() and (w <= math.pi).all()
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-9)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-9)


def test_vehicle_defaults_are_table_one():
    p = VehicleParams()
    assert (p.wheelbase, p.a_max, p.delta_max, p.dt) == (2.5, 2.0, 1.571, 0.05)
    np.testing.assert_array_equal(p.u_max, -p.u_min)


@pytest.mark.parametrize("key", ["wheelbase", "a_max", "delta_max", "steer_rate_max", "dt"])
def test_vehicle_rejects_non_positive(key):
    with pytest.raises(UsageError, match=f"vehicle.{key}"):
        VehicleParams(**{key: 0.0})
