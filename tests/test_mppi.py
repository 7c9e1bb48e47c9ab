"""MPPI: the update against pytorch-mppi, Savitzky–Golay against scipy, bounds, batching,
determinism and solution quality."""

import numpy as np
import pytest
import torch
from scipy.signal import savgol_filter

from controllers.cost import CostWeights, TrackingCost
from controllers.crosscheck import make_pytorch_mppi
from controllers.models import PredictiveModel
from controllers.mppi import MPPI, MPPIConfig, savgol_matrix
from experiments.configuration.config import load_config
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError
from mjx_vehicle.paths import PATHS

P = VehicleParams()


def make(**mppi):
    cfg = MPPIConfig(**{"num_samples": 256, "horizon": 15, "dtype": "float64", **mppi})
    return MPPI(PredictiveModel(P), TrackingCost(CostWeights()), cfg, P, seed=3)


@pytest.mark.parametrize(("window", "order"), [(5, 2), (7, 3), (15, 2)])
def test_savgol_matrix_equals_scipy(window, order):
    U = np.random.default_rng(0).normal(size=(15, 2))
    np.testing.assert_allclose(
        savgol_matrix(15, window, order) @ U, savgol_filter(U, window, order, axis=0), atol=1e-12
    )


def test_one_update_agrees_with_pytorch_mppi():
    """Same dynamics, cost, bounds, noise and starting sequence; no smoothing (pytorch-mppi has none)."""
    cfg = load_config("quick", overrides=["mppi.dtype='float64'", "mppi.smoothing_window=0", "mppi.num_samples=500"])
    ours = MPPI(PredictiveModel(cfg.vehicle), TrackingCost(cfg.cost), cfg.mppi, cfg.vehicle, seed=0)
    theirs, set_reference = make_pytorch_mppi(cfg.vehicle, cfg.mppi, cfg.cost)
    path = PATHS.get("figure8")()
    t = 3.0
    ref = path.sample([t])[0]
    x0 = torch.tensor([ref[0] + 0.4, ref[1] - 0.3, ref[2] + 0.1, ref[3], 0.05], dtype=torch.float64)
    U0 = 0.3 * torch.randn(cfg.mppi.horizon, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ours.U = U0.clone()
    theirs.U = U0.clone()
    noise = ours.sample_noise()  # [H, K, 2]
    theirs._sample_noise = lambda shape: noise.transpose(0, 1).clone()  # pytorch-mppi is sample-major [K, H, 2]
    horizon_ref = ours.reference_horizon(t, path)
    set_reference(t, horizon_ref)
    ours.optimize(x0, t, horizon_ref, noise)
    theirs.command(x0, shift_nominal_trajectory=False)
    assert (ours.U - U0).abs().max() > 1e-3  # the update did something
    np.testing.assert_allclose(ours.U.numpy(), theirs.U.numpy(), atol=1e-5)


def test_rollout_is_batched_one_model_call_per_horizon_step():
    """A stepping model is called once per horizon step on all K samples; the bare bicycle once for
    the whole horizon (:func:`~mjx_vehicle.bicycle.bicycle_trajectory`); both once more for the
    logged one-step prediction."""
    from controllers.models import HeldResidualModel
    from tests.problems import fitted_residual

    path = PATHS.get("ellipse")()
    for model, expected in ((HeldResidualModel(P, fitted_residual("icode")), [256] * 15 + [1]), (None, [1])):
        ctrl = make() if model is None else MPPI(model, TrackingCost(CostWeights()), make().config, P, seed=3)
        calls, horizons = [], []
        step, trajectory = ctrl.model.step, ctrl.model.trajectory

        def counting(x, u, t, step=step, calls=calls):
            calls.append(x.shape[0])
            return step(x, u, t)

        def whole(x, v, t, trajectory=trajectory, horizons=horizons):
            horizons.append(tuple(v.shape))
            return trajectory(x, v, t)

        ctrl.model.step, ctrl.model.trajectory = counting, whole
        ctrl.act(path.initial_state(P.wheelbase), 0.0, path)
        assert horizons == [(15, 256, 2)]
        assert calls == expected


def test_controls_stay_within_bounds_and_info_is_reported():
    ctrl = make(noise_cov=(4.0, 9.0))  # wide noise: most samples hit the bounds
    path = PATHS.get("figure8")()
    x = path.initial_state(P.wheelbase)
    for i in range(20):
        u = ctrl.act(x, i * P.dt, path)
        assert np.all(u >= P.u_min - 1e-12) and np.all(u <= P.u_max + 1e-12)
        assert torch.all(ctrl.U >= torch.tensor(P.u_min) - 1e-12) and torch.all(ctrl.U <= torch.tensor(P.u_max) + 1e-12)
    info = ctrl.last_info
    assert 1.0 <= info.ess <= 256
    assert info.cost_min <= info.cost_mean
    assert info.time_ms > 0 and info.predicted_next.shape == (5,)


def test_same_seed_same_controls_and_reset_restarts():
    path = PATHS.get("sine")()
    x = path.initial_state(P.wheelbase)
    a, b = make(), make()
    ua = [a.act(x, i * P.dt, path) for i in range(5)]
    ub = [b.act(x, i * P.dt, path) for i in range(5)]
    np.testing.assert_array_equal(ua, ub)
    a.reset()
    np.testing.assert_array_equal([a.act(x, i * P.dt, path) for i in range(5)], ua)


def test_mppi_drives_an_offset_car_back_to_the_reference():
    """Solution quality on the nominal model itself: start 1 m beside the sine and converge."""
    ctrl = make(num_samples=512, horizon=20)
    path = PATHS.get("sine")()
    x = path.initial_state(P.wheelbase) + np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    from mjx_vehicle.bicycle import bicycle_step

    for i in range(80):
        x = bicycle_step(x, ctrl.act(x, i * P.dt, path), P)
    ref = path.sample([80 * P.dt])[0]
    assert np.hypot(x[0] - ref[0], x[1] - ref[1]) < 0.1


def test_warm_start_shifts_the_sequence():
    ctrl = make(smoothing_window=0)
    path = PATHS.get("ellipse")()
    ctrl.act(path.initial_state(P.wheelbase), 0.0, path)
    assert torch.all(ctrl.U[-1] == 0)  # the new tail starts at zero
    before = ctrl.U.clone()
    noise = torch.zeros(ctrl.H, ctrl.K, 2, dtype=torch.float64)
    ctrl.optimize(torch.tensor(path.initial_state(P.wheelbase)), 0.0, ctrl.reference_horizon(0.0, path), noise)
    torch.testing.assert_close(ctrl.U, before)  # zero noise: nothing to average, U unchanged


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"num_samples": 0}, "num_samples"),
        ({"horizon": 0}, "horizon"),
        ({"temperature": 0.0}, "temperature"),
        ({"noise_cov": (-0.1, 0.5)}, "noise_cov"),
        ({"smoothing_window": 4}, "smoothing_window"),
        ({"dtype": "float16"}, "dtype"),
    ],
)
def test_bad_hyper_parameters_are_refused(kwargs, key):
    with pytest.raises(UsageError, match=f"mppi.{key}"):
        MPPIConfig(**kwargs)


PINNED_PLANS = {  # recorded from the string-branch update of commit 79ffa7f, before the rules were classes
    ("mppi", 0): ([0.4261038765392763, 0.3832177913815068, 1.1854672720489254, -0.07797418833756162], 4.4265469203274),
    ("mppi", 3): ([0.6800910993543836, -0.6618882607240859, 1.1145736464334375, 1.999999966771599], 9.568702840531405),
    ("predictive", 0): (
        [0.42615247022106423, 0.38341815115056865, 1.1852374124113574, -0.07543088254946936],
        4.4354308818835095,
    ),
    ("predictive", 3): ([0.6964937717707361, -0.6757618977467097, 1.1136705402592257, 2.0], 9.644566227420022),
}


@pytest.mark.parametrize(("update", "knots"), sorted(PINNED_PLANS))
def test_each_update_rule_gives_the_plan_it_gave_before_it_was_a_class(update, knots):
    """Two acts (two annealed iterations each, per-step and spline plans) reproduce the controls and
    the plan that the string-branch update gave: the refactor into rule classes changed no number."""
    cfg = MPPIConfig(
        num_samples=32,
        horizon=6,
        smoothing_window=0 if knots else 3,
        smoothing_order=1,
        dtype="float64",
        update=update,
        knots=knots,
        keep_plan=bool(knots),
        iterations=2,
        anneal=0.5,
    )
    P = VehicleParams()
    ctrl = MPPI(PredictiveModel(P), TrackingCost(CostWeights()), cfg, P, seed=3)
    path, x = PATHS.get("ellipse")(), np.array([0.3, -0.2, 0.1, 2.0, 0.0])
    controls = np.concatenate([ctrl.act(x, 0.0, path), ctrl.act(x + 0.05, 0.05, path)])
    expected, plan_sum = PINNED_PLANS[(update, knots)]
    np.testing.assert_allclose(controls, expected, rtol=1e-12, atol=1e-14)
    assert ctrl.U.sum().item() == pytest.approx(plan_sum, rel=1e-12)


def test_update_rules_are_registered_by_name_and_an_unknown_one_is_refused():
    from controllers.updates import UPDATES, PredictiveSampling, WeightedAverage

    assert UPDATES == {"mppi": WeightedAverage, "predictive": PredictiveSampling}
    with pytest.raises(UsageError, match=r"^mppi.update must be one of mppi, predictive, got 'nope'$"):
        MPPIConfig(update="nope")
