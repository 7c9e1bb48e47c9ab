"""Every rollout speed-up gives the plain code's rollout: to float rounding (the fused ICODE, the
inference model of every kind), or within a stated bound (holding the residual over a step)."""

import pytest
import torch

from controllers.models import PredictiveModel, inference_model, learned_model
from controllers.residuals import ICODE, RESIDUALS, ICODEOptions
from mjx_vehicle.conventions import VehicleParams
from tests.problems import fitted_residual

P = VehicleParams()


def batch(n=200, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 5, generator=gen, dtype=torch.float64) * torch.tensor(
        [10.0, 10.0, 2.0, 2.0, 0.3], dtype=torch.float64
    )
    x[:, 3] = x[:, 3].abs() + 1.0
    u = torch.randn(n, 2, generator=gen, dtype=torch.float64)
    return x, u


@pytest.mark.parametrize("hidden", [(16,), (16, 16), (32, 24, 16)])
def test_the_fused_icode_is_icode(hidden):
    torch.manual_seed(0)
    r = ICODE(ICODEOptions(hidden=hidden))
    x0, _ = batch(64, 1)
    r.fit_normalisation(x0.float(), torch.randn(64, 2), torch.randn(64, 5))
    r = r.double()
    x, u = batch()
    torch.testing.assert_close(r.inference()(x, u), r(x, u), atol=1e-12, rtol=1e-12)
    r32 = r.float()
    torch.testing.assert_close(r32.inference()(x.float(), u.float()), r32(x.float(), u.float()), atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("kind", RESIDUALS.names())
def test_every_kinds_inference_model_rolls_out_what_it_trained(kind):
    r = fitted_residual(kind)
    x, u = batch()
    v = u[None].repeat(20, 1, 1) * torch.linspace(0.5, 1.5, 20, dtype=torch.float64)[:, None, None]
    plain = torch.stack(list(learned_model(P, r).rollout(x, v, 1.0)))
    fast = torch.stack(list(inference_model(P, r, fused=True).rollout(x, v, 1.0)))
    torch.testing.assert_close(fast, plain, atol=1e-10, rtol=1e-10)


@pytest.mark.parametrize("kind", ["icode", "node"])
def test_holding_the_residual_over_a_step_stays_within_a_twentieth_of_its_effect(kind):
    """hold = "step" evaluates the residual once at (x_t, u_t) instead of at the four RK4 stages;
    over one control period the difference is below 5% of what the residual changes at all."""
    r = fitted_residual(kind)
    x, u = batch()
    nominal = PredictiveModel(P).double().step(x, u, 0.0)
    stage = inference_model(P, r, "stage").step(x, u, 0.0)
    step = inference_model(P, r, "step").step(x, u, 0.0)
    effect = (stage - nominal).norm(dim=1)
    assert ((step - stage).norm(dim=1) <= 0.05 * effect + 1e-12).all()
    assert (step - stage).abs().max() > 0  # it is an approximation, not the same code
