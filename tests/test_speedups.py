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
    linear in the states and controls, by every sample. Where every sample is the plan it is the
    held step to a thousandth of the residual's effect (the plan's states are predicted before the
    residual is evaluated along them: 2e-4 of it measured); with samples spread about the plan the
    error grows with the spread; for ICODE (input-affine) the first step is exact."""
    r = fitted_residual(kind)
    x, u = batch(64)
    x0 = x[:1].expand(64, -1)
    plan = u[:1].expand(64, -1)
    v_plan = plan[None].repeat(10, 1, 1) * torch.linspace(0.5, 1.5, 10, dtype=torch.float64)[:, None, None]
    held = torch.stack(list(inference_model(P, r, "step").rollout(x0, v_plan, 1.0)))
    shared = torch.stack(list(inference_model(P, r, "plan").rollout(x0, v_plan, 1.0)))
    nominal = torch.stack(list(PredictiveModel(P).double().rollout(x0, v_plan, 1.0)))
    assert (shared - held).norm(dim=-1).max() < 1e-3 * (held - nominal).norm(dim=-1).max()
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
    """icode-dob-mppi's rollout with hold = "plan": the observer's estimate is added after each period,
    as :meth:`ObservedModel.step` adds it, so where the samples are the plan the observed plan
    rollout is the observed step rollout: exactly over the first step, to a hundredth of the
    estimate's effect over the horizon (the residual's expansion; 0.2% measured)."""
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
    torch.testing.assert_close(shared[0], step[0], atol=1e-10, rtol=1e-10)
    bare = torch.stack(list(inference_model(P, r, "step").rollout(x0, v, 1.0)))
    assert (step - bare).abs().max() > 1e-2  # the estimate is in it
    assert (shared - step).abs().max() < 1e-2 * (step - bare).abs().max()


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


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_bicycles_whole_horizon_at_once_is_its_step_h_times(dtype):
    """:func:`bicycle_trajectory` (MPPI's nominal and observer rollouts, all H steps at once) gives
    H steps of :func:`bicycle_rk4` to rounding: without a drift, with one drift per step shared by
    the samples, and with one per sample and step; the steering stop reached on the way; and with a
    drift added after each step (:func:`bicycle_columns`' ``post``, as the observer adds its
    estimate), the stop clamped again."""
    from mjx_vehicle.bicycle import bicycle_columns, bicycle_rk4, bicycle_trajectory, clamp_steer

    H, lock = 12, VehicleParams(delta_max=0.55)  # the car's lock: tan δ stays well-conditioned
    x, _ = (a.to(dtype) for a in batch(200, 7))
    x[:, 4] = x[:, 4].clamp(-lock.delta_max, lock.delta_max)
    v = torch.stack([batch(200, 100 + k)[1].to(dtype) * torch.tensor([1.0, 4.0], dtype=dtype) for k in range(H)])
    drifts = [None, 0.3 * torch.stack([batch(1, 50 + k)[0][0] for k in range(H)])[:, None].to(dtype)]
    drifts.append(0.3 * torch.stack([batch(200, 70 + k)[0] for k in range(H)]).to(dtype))
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    for drift in drifts:
        s, stepped = x, []
        for k in range(H):
            s = bicycle_rk4(s, v[k], lock.wheelbase, lock.dt, None if drift is None else drift[k], lock.delta_max)
            stepped.append(s)
        stepped = torch.stack(stepped)
        assert (stepped[..., 4].abs() == lock.delta_max).any()  # the steering stop is reached
        torch.testing.assert_close(bicycle_trajectory(x, v, lock.wheelbase, lock.dt, drift, lock.delta_max), stepped,
                                   atol=tol * 100, rtol=tol)  # fmt: skip
    post = 0.3 * torch.stack([batch(200, 90 + k)[0] for k in range(H)]).to(dtype)  # added after each step
    s, stepped = x, []
    for k in range(H):
        s = clamp_steer(bicycle_rk4(s, v[k], lock.wheelbase, lock.dt, drifts[1][k], lock.delta_max) + lock.dt * post[k],
                        lock.delta_max)  # fmt: skip
        stepped.append(s)
    drift, post = drifts[1].movedim(-1, 0), post.movedim(-1, 0)
    columns = bicycle_columns(x, v, lock.wheelbase, lock.dt, drift, lock.delta_max, post)
    torch.testing.assert_close(columns.movedim(0, -1), torch.stack(stepped), atol=tol * 100, rtol=tol)
    held = bicycle_columns(x, v, lock.wheelbase, lock.dt, drift, lock.delta_max, post[:, :1, :1])  # one for all
    spread = bicycle_columns(x, v, lock.wheelbase, lock.dt, drift, lock.delta_max, post[:, :1, :1].expand(-1, H, 200))
    torch.testing.assert_close(held, spread, atol=0, rtol=0)


def test_mppis_horizon_cost_at_once_is_the_sum_of_its_running_costs():
    """:meth:`TrackingCost.total` (the whole horizon at once) is Σ running + terminal, and a model's
    ``trajectory`` is its ``rollout`` stacked: the bare bicycle's, an observer's drift model's, and
    a plan-held learned model's, and the observer's on it."""
    from controllers.cost import CostWeights, TrackingCost
    from controllers.models import DriftModel

    cost = TrackingCost(CostWeights())
    gen = torch.Generator().manual_seed(3)
    states, ref = torch.randn(9, 50, 5, generator=gen, dtype=torch.float64), torch.randn(9, 4, dtype=torch.float64)
    summed = sum(cost.running(s, r) for s, r in zip(states, ref, strict=True)) + cost.terminal(states[-1], ref[-1])
    torch.testing.assert_close(cost.total(states, ref), summed)
    x, _ = batch(40, 8)
    x = x.double()
    v = torch.stack([batch(40, 200 + k)[1] for k in range(9)]).double()
    drift = torch.tensor([0.2, -0.1, 0.05, 0.3, -0.4], dtype=torch.float64)
    from controllers.guard import ObservedModel
    from controllers.observers import ObserverConfig

    observed = ObservedModel(inference_model(P, fitted_residual("icode").double(), "plan"), ObserverConfig(alpha=0.5))
    observed.double().filter.update(drift, 0.0)
    models = [PredictiveModel(P).double(), DriftModel(P, lambda t: drift * (1.0 + t)).double(),
              inference_model(P, fitted_residual("icode").double(), "plan"), observed]  # fmt: skip
    for model in models:
        stacked = torch.stack(list(model.rollout(x, v, 0.5)))
        torch.testing.assert_close(model.trajectory(x, v, 0.5), stacked, atol=1e-10, rtol=1e-10)
