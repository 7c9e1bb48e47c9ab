"""The tracking cost (controllers/cost.py) against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch

from controllers.cost import CostWeights, TrackingCost
from mjx_vehicle.errors import UsageError


def test_the_running_cost_is_the_weighted_sum_of_squared_errors_by_hand():
    cost = TrackingCost(CostWeights(position=2.0, yaw=0.5, speed=0.1, terminal=5.0))
    ref = torch.tensor([1.0, 2.0, 0.3, 4.0], dtype=torch.float64)
    x = torch.tensor(
        [
            [1.0, 2.0, 0.3, 4.0, 0.7],  # on the reference (the steering angle is not penalised)
            [4.0, 6.0, 0.3, 4.0, 0.0],  # 3-4-5 off in position: 2 · 25 = 50
            [1.0, 2.0, 0.8, 4.0, 0.0],  # 0.5 rad off in yaw: 0.5 · 0.25 = 0.125
            [1.0, 2.0, 0.3, 1.0, 0.0],  # 3 m/s slow: 0.1 · 9 = 0.9
            [0.0, 0.0, -1.0, 6.0, 0.0],  # all three: 2 · (1 + 4) + 0.5 · 1.3² + 0.1 · 2² = 11.245
        ],
        dtype=torch.float64,
    )
    q = cost.running(x, ref)
    torch.testing.assert_close(q, torch.tensor([0.0, 50.0, 0.125, 0.9, 11.245], dtype=torch.float64))
    torch.testing.assert_close(cost.terminal(x, ref), 5.0 * q)


def test_the_yaw_error_is_wrapped_so_a_full_turn_costs_nothing():
    cost = TrackingCost(CostWeights(position=0.0, yaw=1.0, speed=0.0))
    ref = torch.tensor([0.0, 0.0, math.pi - 0.1, 0.0], dtype=torch.float64)
    x = torch.tensor(
        [[0.0, 0.0, -math.pi + 0.1, 0.0, 0.0], [0.0, 0.0, math.pi - 0.1 + 2 * math.pi, 0.0, 0.0]],
        dtype=torch.float64,
    )
    # 0.2 rad the short way round across ±π, and exactly one full turn
    torch.testing.assert_close(cost.running(x, ref), torch.tensor([0.04, 0.0], dtype=torch.float64))


def test_weights_of_zero_switch_terms_off_and_negative_weights_are_refused():
    x = torch.tensor([[3.0, 4.0, 1.0, 2.0, 0.0]], dtype=torch.float64)
    ref = torch.zeros(4, dtype=torch.float64)
    only_speed = TrackingCost(CostWeights(position=0.0, yaw=0.0, speed=1.0, terminal=0.0))
    torch.testing.assert_close(only_speed.running(x, ref), torch.tensor([4.0], dtype=torch.float64))
    torch.testing.assert_close(only_speed.terminal(x, ref), torch.tensor([0.0], dtype=torch.float64))
    for name in ("position", "yaw", "speed", "terminal"):
        with pytest.raises(UsageError, match=f"cost.{name} must be ≥ 0"):
            CostWeights(**{name: -1.0})
