import math

import numpy as np
import pytest

from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError

D = Disturbance(amplitude=(1.0, 0.5, 0.3), omega=(0.5, 0.7, 0.9), phase=(0.1, -0.2, 0.3))


def test_drift_is_the_papers_formula():
    for t in (0.0, 1.3, 7.7):
        expected = [math.sin(0.5 * t + 0.1), 0.5 * math.cos(0.7 * t - 0.2), 0.3 * math.sin(0.9 * t + 0.3), 0, 0]
        np.testing.assert_allclose(D.drift(t), expected, atol=1e-15)


def test_disabled_drift_is_zero():
    off = Disturbance(enabled=False, amplitude=(1.0, 1.0, 1.0))
    np.testing.assert_array_equal(off.drift(3.0), np.zeros(5))


def test_rate_is_the_time_derivative():
    h = 1e-6
    for t in (0.0, 2.0, 11.0):
        fd = (D.components(t + h) - D.components(t - h)) / (2 * h)
        np.testing.assert_allclose(D.components_rate(t), fd, atol=1e-8)


def test_bad_mode_and_negative_frequency_are_refused():
    with pytest.raises(UsageError, match="disturbance.mode"):
        Disturbance(mode="wind")
    with pytest.raises(UsageError, match="disturbance.omega"):
        Disturbance(omega=(-1.0, 0.0, 0.0))


def test_random_phase_is_a_seeded_realisation():
    d = Disturbance(random_phase=True, phase=(0.5, 0.0, 0.0))
    a, b, c = d.realize(1), d.realize(1), d.realize(2)
    assert a == b and a != c and not a.random_phase
    assert all(0.5 <= p < 0.5 + 2 * math.pi for p in a.phase[:1])
    assert Disturbance().realize(4) == Disturbance()  # fixed phases by default (the paper's setting)
