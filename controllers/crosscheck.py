"""Our tracking problem set up in pytorch-mppi 0.9.1 (a dev dependency): the reference
implementation that the MPPI cross-check test and ``mjx-vehicle bench`` compare ours with."""

from __future__ import annotations

import torch

from controllers.cost import CostWeights, TrackingCost
from controllers.models import PredictiveModel
from controllers.mppi import DTYPES, MPPIConfig
from mjx_vehicle.conventions import CONTROL_DIM, STATE_DIM, VehicleParams


def make_pytorch_mppi(vehicle: VehicleParams, mppi: MPPIConfig, weights: CostWeights):
    """pytorch-mppi's MPPI set up on our model, cost and bounds; returns (controller, set_reference).

    ``set_reference(t, ref [H, 4])`` gives it the time and the reference horizon before each
    ``command(state)``, as our MPPI reads them from the path. Raises ImportError without pytorch-mppi.
    """
    from pytorch_mppi import MPPI as TorchMPPI

    dtype = DTYPES[mppi.dtype]
    model = PredictiveModel(vehicle).to(dtype=dtype)
    cost = TrackingCost(weights)
    holder = {}

    def dynamics(x, u, k):
        return model.step(x, u, holder["t"] + k * vehicle.dt)

    def running_cost(x, u, k):
        return cost.running(x, holder["ref"][k])

    def terminal_cost(states, actions):
        return cost.terminal(states[0, :, -1], holder["ref"][-1])

    ctrl = TorchMPPI(
        dynamics,
        running_cost,
        STATE_DIM,
        torch.diag(torch.tensor(mppi.noise_cov, dtype=dtype)),
        num_samples=mppi.num_samples,
        horizon=mppi.horizon,
        lambda_=mppi.temperature,
        u_min=torch.tensor(vehicle.u_min, dtype=dtype),
        u_max=torch.tensor(vehicle.u_max, dtype=dtype),
        terminal_state_cost=terminal_cost,
        step_dependent_dynamics=True,
        U_init=torch.zeros(mppi.horizon, CONTROL_DIM, dtype=dtype),
    )

    def set_reference(t: float, ref: torch.Tensor) -> None:
        holder["t"], holder["ref"] = t, ref

    return ctrl, set_reference
