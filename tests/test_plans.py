"""Spline plans (MJPC's parameterisation) in MPPI: the knot maps against scipy and polynomials, a
knot at every step equal to per-step controls, the time-shifted warm start, the kept plan,
predictive sampling and annealed iterations; and the physics planner's coarse planning copies
against the fine plant."""

import itertools

import numpy as np
import pytest
import torch
from scipy.interpolate import CubicSpline

from controllers.cost import CostWeights, TrackingCost
from controllers.models import PredictiveModel
from controllers.mppi import MPPI, MPPIConfig
from controllers.physics_mppi import PhysicsMPPIOptions
from controllers.plans import INTERPOLATIONS, SplinePlan, knot_times, spline_matrix
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError
from mjx_vehicle.paths import PATHS

P = VehicleParams()
H = 12


def make(**mppi):
    cfg = MPPIConfig(**{"num_samples": 128, "horizon": H, "dtype": "float64", "smoothing_window": 0, **mppi})
    return MPPI(PredictiveModel(P), TrackingCost(CostWeights()), cfg, P, seed=3)


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_a_knot_at_every_step_is_per_step_control(interpolation):
    plan = SplinePlan(H, H, interpolation)
    np.testing.assert_allclose(plan.basis, np.eye(H), atol=1e-12)
    np.testing.assert_allclose(plan.shift[:-1], np.eye(H)[1:], atol=1e-12)  # one step later …
    np.testing.assert_allclose(plan.shift[-1], np.eye(H)[-1], atol=1e-12)  # … holding the last


def test_the_interpolations_reproduce_what_they_should():
    times = knot_times(H, 5)
    assert times[0] == 0 and times[-1] == H - 1 and np.allclose(np.diff(times), (H - 1) / 4)
    steps = np.arange(H, dtype=float)
    cubic = lambda s: 0.3 - 0.2 * s + 0.05 * s**2 - 0.004 * s**3  # noqa: E731
    np.testing.assert_allclose(spline_matrix(times, steps, "cubic") @ cubic(times), cubic(steps), atol=1e-12)
    line = lambda s: 1.0 - 0.1 * s  # noqa: E731
    np.testing.assert_allclose(spline_matrix(times, steps, "linear") @ line(times), line(steps), atol=1e-12)
    values = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    held = spline_matrix(times, steps, "zero") @ values
    np.testing.assert_array_equal(held, values[np.searchsorted(times, steps, side="right") - 1])
    rng = np.random.default_rng(0)
    knots = rng.normal(size=(5, 2))  # against scipy's spline itself, two channels at once
    np.testing.assert_allclose(SplinePlan(H, 5, "cubic").basis @ knots, CubicSpline(times, knots)(steps), atol=1e-12)
    assert np.allclose(SplinePlan(H, 1, "cubic").basis, 1.0)  # one knot: a constant plan


def test_knots_at_every_step_give_the_per_step_mppi():
    """Same seed, same noise: a zero-order spline with a knot per step is the paper's MPPI."""
    path = PATHS.get("sine")()
    per_step, spline = make(), make(knots=H, interpolation="zero")
    x = path.initial_state(P.wheelbase) + np.array([0.0, 0.5, 0.0, 0.0, 0.0])
    for i in range(3):
        u, v = per_step.act(x, i * P.dt, path), spline.act(x, i * P.dt, path)
        np.testing.assert_allclose(u, v, atol=1e-12)
        assert np.abs(u).max() > 1e-3
        # per-step MPPI starts its new tail at zero, the spline holds its last knot: the rest is equal
        torch.testing.assert_close(per_step.U[:-1], spline.U[:-1], rtol=0, atol=1e-12)
        spline.knots[-1] = 0.0
        spline.U = spline._controls(spline.knots)


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_the_warm_start_is_the_same_spline_one_period_later(interpolation):
    path = PATHS.get("figure8")()
    ctrl = make(knots=4, interpolation=interpolation)
    x = path.initial_state(P.wheelbase)
    ctrl.optimize(ctrl.as_tensor(x), 0.0, ctrl.reference_horizon(0.0, path), ctrl.sample_noise())
    knots = ctrl.knots.numpy().copy()
    assert np.abs(knots).max() > 1e-3
    times = knot_times(H, 4)
    later = spline_matrix(times, times + 1.0, interpolation) @ knots
    if interpolation == "cubic":  # against scipy's spline itself, not the plan's own matrices
        np.testing.assert_allclose(later, CubicSpline(times, knots)(np.minimum(times + 1, H - 1)), atol=1e-12)
    ctrl.sigma_sqrt = torch.zeros_like(ctrl.sigma_sqrt)  # no noise: the optimisation keeps the plan …
    u = ctrl.act(x, 0.0, path)
    np.testing.assert_allclose(u, knots[0], atol=1e-12)  # … act returns its first control …
    np.testing.assert_allclose(ctrl.knots.numpy(), later, atol=1e-12)  # … and shifts it by one period
    torch.testing.assert_close(ctrl.U, ctrl._controls(ctrl.knots))


def test_the_kept_plan_and_predictive_sampling_never_lose_the_best_plan():
    """Predictive sampling with the plan as sample 0: the plan's cost can only fall."""
    path = PATHS.get("figure8")()
    ctrl = make(knots=4, keep_plan=True, update="predictive", noise_cov=(4.0, 4.0))
    x = ctrl.as_tensor(path.initial_state(P.wheelbase) + np.array([0.0, 1.0, 0.3, 0.0, 0.0]))
    ref = ctrl.reference_horizon(0.0, path)

    def cost(U):
        states = list(ctrl.model.rollout(x[None], U[:, None], 0.0))
        return float(
            sum(ctrl.cost.running(s, r) for s, r in zip(states, ref, strict=True))
            + ctrl.cost.terminal(states[-1], ref[-1])
        )

    costs = [cost(ctrl.U)]
    for _ in range(5):
        ctrl.optimize(x, 0.0, ref, ctrl.sample_noise())
        costs.append(cost(ctrl.U))
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(costs))
    assert costs[-1] < 0.9 * costs[0]  # and it improved


def test_iterations_anneal_the_noise():
    path = PATHS.get("sine")()
    x = path.initial_state(P.wheelbase) + np.array([0.0, 0.5, 0.0, 0.0, 0.0])
    twice, once = make(knots=5, iterations=2, anneal=0.5), make(knots=5)
    u = twice.act(x, 0.0, path)
    ref, x0 = once.reference_horizon(0.0, path), once.as_tensor(x)
    once.optimize(x0, 0.0, ref, once.sample_noise())
    once.optimize(x0, 0.0, ref, once.sample_noise() * 0.5)
    np.testing.assert_allclose(u, once.U[0].numpy(), atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"knots": H + 1}, "mppi.knots"),
        ({"knots": -1}, "mppi.knots"),
        ({"interpolation": "quintic"}, "mppi.interpolation"),
        ({"update": "best"}, "mppi.update"),
        ({"iterations": 0}, "mppi.iterations"),
        ({"anneal": 0.0}, "mppi.anneal"),
    ],
)
def test_bad_plan_keys_are_usage_errors(kwargs, key):
    with pytest.raises(UsageError, match=key):
        MPPIConfig(horizon=H, smoothing_window=0, **kwargs)


def test_the_physics_planner_names_its_own_keys():
    base = MPPIConfig(horizon=H, smoothing_window=0)
    config = PhysicsMPPIOptions(samples=64, knots=4, update="predictive", keep_plan=True).mppi(base)
    assert (config.num_samples, config.knots, config.update, config.keep_plan) == (64, 4, "predictive", True)
    with pytest.raises(UsageError, match="controller.knots"):
        PhysicsMPPIOptions(knots=H + 1).mppi(base)
    with pytest.raises(UsageError, match="controller.timestep"):
        PhysicsMPPIOptions(timestep=-0.01)


def test_the_physics_planner_declares_no_plan_key_of_its_own():
    """The six plan keys of ``mujoco-mppi`` are MPPIConfig's (names and types, in the order
    ``mjx-vehicle list`` shows), with this controller's defaults as before."""
    import dataclasses
    import typing

    fields = {f.name: f for f in dataclasses.fields(PhysicsMPPIOptions)}
    assert list(fields) == [
        "samples", "threads", "knots", "interpolation", "keep_plan", "update", "iterations", "anneal", "timestep",
        "horizon",
    ]  # fmt: skip
    mppi, physics = typing.get_type_hints(MPPIConfig), typing.get_type_hints(PhysicsMPPIOptions)
    plan = ("knots", "interpolation", "keep_plan", "update", "iterations", "anneal")
    assert all(physics[key] is mppi[key] for key in plan)
    assert [fields[key].default for key in plan] == [0, "cubic", False, "mppi", 2, 0.5]
    assert (PhysicsMPPIOptions().samples, PhysicsMPPIOptions().timestep, PhysicsMPPIOptions().horizon) == (
        256,
        0.025,
        0,
    )
