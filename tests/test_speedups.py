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


@pytest.mark.parametrize("kind", ["icode", "node"])
def test_the_residual_on_the_plan_is_the_held_step_where_the_samples_are_the_plan(kind):
    """hold = "plan" evaluates the residual along the plan (the samples' mean control) and shares it,
    linear in the controls, by every sample. Where every sample is the plan it is exactly the held
    step; with samples spread about the plan it is an approximation whose error grows with the
    spread, and for ICODE (input-affine) it is exact in the controls at the plan's own states."""
    r = fitted_residual(kind)
    x, u = batch(64)
    x0 = x[:1].expand(64, -1)
    plan = u[:1].expand(64, -1)
    v_plan = plan[None].repeat(10, 1, 1) * torch.linspace(0.5, 1.5, 10, dtype=torch.float64)[:, None, None]
    held = torch.stack(list(inference_model(P, r, "step").rollout(x0, v_plan, 1.0)))
    shared = torch.stack(list(inference_model(P, r, "plan").rollout(x0, v_plan, 1.0)))
    torch.testing.assert_close(shared, held, atol=1e-10, rtol=1e-10)
    nominal = torch.stack(list(PredictiveModel(P).double().rollout(x0, v_plan, 1.0)))
    errors = []
    for spread in (0.05, 0.5):
        noise = spread * torch.randn(10, 64, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
        v = v_plan + noise - noise.mean(1, keepdim=True)  # the plan stays the samples' mean
        exact = torch.stack(list(inference_model(P, r, "step").rollout(x0, v, 1.0)))
        approx = torch.stack(list(inference_model(P, r, "plan").rollout(x0, v, 1.0)))
        errors.append((approx - exact).norm(dim=-1).max())
    effect = (held - nominal).norm(dim=-1).max()
    assert 0 < errors[0] < errors[1] and errors[0] < 0.05 * effect
    if kind == "icode":  # exact in u: one step from the shared start state is the held step itself
        first_exact = inference_model(P, r, "step").step(x0, v[0], 1.0)
        first = next(inference_model(P, r, "plan").rollout(x0, v, 1.0))
        torch.testing.assert_close(first, first_exact, atol=1e-10, rtol=1e-10)


def test_the_observer_rides_on_the_plan_as_it_does_on_the_step():
    """icode-dob-mppi's rollout with hold = "plan": the observer's estimate is added after each period
    about the plan, as :meth:`ObservedModel.step` adds it, so where the samples are the plan the
    observed plan rollout is the observed step rollout."""
    from controllers.guard import ObservedModel
    from controllers.observers import ObserverConfig

    r = fitted_residual("icode")
    x, u = batch(64)
    x0, plan = x[:1].expand(64, -1), u[:1].expand(64, -1)
    v = plan[None].repeat(10, 1, 1) * torch.linspace(0.5, 1.5, 10, dtype=torch.float64)[:, None, None]
    models = [
        ObservedModel(inference_model(P, r, hold), ObserverConfig(alpha=0.5)).double() for hold in ("step", "plan")
    ]
    for m in models:
        m.filter.update(torch.tensor([0.3, -0.2, 0.05, 0.1, 0.0], dtype=torch.float64), 0.0)
        assert m.estimate().abs().sum() > 0
    step, shared = (torch.stack(list(m.rollout(x0, v, 1.0))) for m in models)
    torch.testing.assert_close(shared, step, atol=1e-10, rtol=1e-10)
    bare = torch.stack(list(inference_model(P, r, "plan").rollout(x0, v, 1.0)))
    assert (shared - bare).abs().max() > 1e-3  # the estimate is in it


def test_the_training_hold_is_checked_and_holds_the_residual():
    from controllers.models import HeldResidualModel
    from controllers.trainer import TrainingConfig
    from mjx_vehicle.errors import UsageError

    r = fitted_residual("icode")
    assert isinstance(learned_model(P, r, TrainingConfig().hold), HeldResidualModel)
    assert type(learned_model(P, r, "stage")) is PredictiveModel
    with pytest.raises(UsageError, match="training.hold"):
        TrainingConfig(hold="plan")


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_written_out_bicycle_step_is_the_generic_rk4(dtype):
    """:func:`bicycle_rk4` (the rollouts' step of the bicycle plus a held drift) gives
    :func:`rk4_step` of :func:`bicycle_derivative` to rounding, with and without the drift, per
    sample or shared, the steering stop included."""
    from mjx_vehicle.bicycle import bicycle_derivative, bicycle_rk4, clamp_steer
    from mjx_vehicle.integrators import rk4_step

    x, u = (a.to(dtype) for a in batch(300, 4))
    x[:, 4] *= 6.0  # some beyond the steering stop
    drifts = [None, 0.3 * batch(300, 5)[0].to(dtype), torch.tensor([0.2, -0.1, 0.05, 0.3, -0.4], dtype=dtype)]
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    for drift in drifts:
        extra = 0.0 if drift is None else drift

        def f(s, a, _t, extra=extra):
            return bicycle_derivative(s, a, P.wheelbase) + extra

        generic = clamp_steer(rk4_step(f, x, u, 0.0, P.dt), P.delta_max)
        fast = bicycle_rk4(x, u, P.wheelbase, P.dt, drift, P.delta_max)
        torch.testing.assert_close(fast, generic, atol=tol * 100, rtol=tol)
    assert (clamp_steer(x, P.delta_max) != x).any()  # the batch reaches the steering stop
    nominal = PredictiveModel(P).to(dtype)
    torch.testing.assert_close(nominal.step(x, u, 0.0), bicycle_rk4(x, u, P.wheelbase, P.dt, None, P.delta_max))
