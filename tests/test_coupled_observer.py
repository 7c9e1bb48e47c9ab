"""The control-coupled harmonic observer (``kdob-mppi``): its fit recovers a steering gain's
mismatch beside δ(t)'s sinusoids, its model predicts what it fitted at each sample's control, and
in closed loop on the kinematic ``steer-clock`` scenario it holds where the harmonic observer is lost."""

import dataclasses

import numpy as np
import pytest
import torch

from controllers.models import CoupledDriftModel, DriftModel, OracleModel, PredictiveModel
from controllers.observers import GAIN_BOUNDS, CoupledFit, DriftFilter, ObserverConfig
from mjx_vehicle.bicycle import bicycle_rk4
from mjx_vehicle.conventions import STATE_NAMES, VehicleParams
from mjx_vehicle.disturbance import Disturbance

P = VehicleParams()
ALL = tuple(STATE_NAMES)
GAIN = 0.6  # the steer-clock plant's: θ̇ = v tan(0.6 δ) / L


def open_loop(steps: int) -> torch.Tensor:
    """Controls that do not depend on any realisation: a steering rate at 1.3 rad/s (not δ(t)'s
    0.5), a small acceleration, so the steering sweeps ±0.25 rad."""
    t = torch.arange(steps, dtype=torch.float64) * P.dt
    return torch.stack((0.2 * torch.sin(0.21 * t), 0.33 * torch.cos(1.3 * t)), 1)


def drive(plant: PredictiveModel, observer: DriftFilter, steps: int):
    """The plant driven by :func:`open_loop` from 4 m/s, the observer fed each step's residual and
    the bicycle's change; returns the states, the controls and the time after the last step."""
    nominal = PredictiveModel(P).double()
    u = open_loop(steps)
    x = torch.tensor([0.0, 0.0, 0.0, 4.0, 0.0], dtype=torch.float64)
    states = [x]
    for k in range(steps):
        t = k * P.dt
        nxt = plant.step(x[None], u[k][None], t)[0]
        predicted = nominal.step(x[None], u[k][None], t)[0]
        observer.update((nxt - predicted) / P.dt, t, (predicted - x) / P.dt)
        x = nxt
        states.append(x)
    return torch.stack(states), u, steps * P.dt


def test_the_coupled_fit_recovers_the_steering_gain_beside_the_sinusoids():
    """On the kinematic plant with a steering gain of 0.6 and the paper's δ(t) at a phase it is not
    told, under controls that do not depend on δ(t): the yaw channel's gain is the plant's own
    mismatch, tan(0.6 δ)/tan δ − 1 ≈ −0.40 over the steering swept, and the fit's one-second
    prediction of the plant is less than half the harmonic observer's error, which has no term
    that follows the steering."""
    disturbance = Disturbance(phase=(0.4, 2.1, -1.0))
    plant = OracleModel(P, disturbance, steer_gain=GAIN).double()
    config = ObserverConfig(channels=ALL, harmonic=True, harmonics=(0.5,), forgetting=0.995, ridge=1.0)
    coupled = DriftFilter(config, P.dt, coupled=True)
    harmonic = DriftFilter(config, P.dt)
    for observer in (coupled, harmonic):
        states, _, now = drive(plant, observer, 1200)  # 60 s: five periods of δ(t), 12 of the steering
    gain = coupled.gain()
    assert -0.44 < float(gain[2]) < -0.37, gain  # tan(0.6·0.25)/tan(0.25) − 1 = −0.41; small δ: −0.40
    assert float(gain[0].abs().max()) < 0.05 and float(gain[1].abs()) < 0.05  # x and y: the bicycle's
    # one horizon (20 steps) ahead of the last state, under the controls that come next
    ahead = open_loop(1220)[1200:, None]
    truth = torch.stack(list(plant.rollout(states[-1][None], ahead, now)))[:, 0, :3]
    errors = {}
    for name, model in (
        ("coupled", CoupledDriftModel(P, coupled.at, coupled.gain).double()),
        ("harmonic", DriftModel(P, harmonic.at).double()),
    ):
        errors[name] = float((model.trajectory(states[-1][None], ahead, now)[:, 0, :3] - truth).norm(dim=1).max())
    assert errors["coupled"] < 0.5 * errors["harmonic"], errors  # measured: 0.035 m against 0.087 m


def test_the_coupled_gain_is_clipped_and_masked():
    """A yaw mismatch beyond what :data:`GAIN_BOUNDS` lets a model claim (the car barely steering)
    is clipped there; channels the observer does not estimate keep gain 0; a reset is the bicycle."""
    config = ObserverConfig(channels=("x", "y", "yaw"), harmonic=True, forgetting=0.99, ridge=1.0)
    observer = DriftFilter(config, P.dt, coupled=True)
    plant = OracleModel(P, Disturbance(enabled=False), steer_gain=0.05).double()
    drive(plant, observer, 400)
    gain = observer.gain()
    assert float(gain[2]) == GAIN_BOUNDS[0] and not gain[3:].any()
    observer.reset()
    assert not observer.gain().any() and not observer.at(3.0).any()


def test_the_coupled_model_is_the_regression_it_fits():
    """``CoupledDriftModel``: each step is the bicycle's plus dt·h(t) plus κ times the bicycle's own
    change; the horizon at once equals the steps chained; with h = 0 and κ = 0 it is the bicycle."""
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(64, 5, generator=gen, dtype=torch.float64) * torch.tensor([3, 3, 1, 1, 0.2]) + torch.tensor(
        [0, 0, 0, 4, 0]
    )
    v = 0.5 * torch.randn(20, 64, 2, generator=gen, dtype=torch.float64)
    h = lambda t: torch.tensor([0.3, -0.2, 0.1 * np.sin(t), 0.05, 0.0], dtype=torch.float64)  # noqa: E731
    kappa = torch.tensor([0.1, -0.1, -0.4, 0.2, 0.0], dtype=torch.float64)
    model = CoupledDriftModel(P, h, lambda: kappa)
    bare = bicycle_rk4(x, v[0], P.wheelbase, P.dt, None, P.delta_max)
    expected = bare + P.dt * h(0.7) + kappa * (bare - x)
    expected[:, 4] = expected[:, 4].clamp(-P.delta_max, P.delta_max)
    torch.testing.assert_close(model.step(x, v[0], 0.7), expected)
    chained, y = [], x
    for k in range(len(v)):
        y = model.step(y, v[k], 0.7 + k * P.dt)
        chained.append(y)
    torch.testing.assert_close(model.trajectory(x, v, 0.7), torch.stack(chained))
    bare_model = CoupledDriftModel(P, lambda t: torch.zeros(5, dtype=torch.float64), lambda: torch.zeros(5))
    torch.testing.assert_close(bare_model.trajectory(x, v, 0.7), PredictiveModel(P).double().trajectory(x, v, 0.7))


def test_the_coupled_fit_needs_the_bicycle_s_change():
    fit = CoupledFit(ObserverConfig(harmonic=True))
    with pytest.raises(ValueError, match="change"):
        fit.update(0.0, torch.zeros(5, dtype=torch.float64))


def test_on_the_steer_clock_sine_the_gain_is_the_plant_s_and_on_the_figure8_it_sits_at_its_bound():
    """Real closed-loop episodes of the kinematic ``steer-clock`` scenario on a choice condition: on
    the sine, ``kdob-mppi``'s yaw gain settles near the plant's −0.4 and it tracks closer than
    nominal MPPI; on the figure-8, which drives the steering to its π/2 bound, tan(0.6 δ)/tan δ − 1
    runs from −0.4 to −0.9 over one lap, no one gain fits, the gain sits at its bound −0.75 for most
    of the lap and the controller tracks worse than nominal MPPI — the limit docs/learning.md states."""
    from experiments.configuration.config import load_config
    from experiments.runner import run_config

    result = {}
    for path in ("sine", "figure8"):
        for controller in ("mppi", "kdob-mppi"):
            cfg = load_config(
                "quick", overrides=[f"path.name='{path}'", f"controller.name='{controller}'"],
                plant="kinematic", flags={"scenario": "steer-clock"},
            )  # fmt: skip
            log, metrics = run_config(dataclasses.replace(cfg, seed=5_000_001))[:2]
            result[path, controller] = metrics["rmse_position"], log.extras.get("gain_estimate")
    (sine, gain), (nominal, _) = result["sine", "kdob-mppi"], result["sine", "mppi"]
    assert sine < 0.6 * nominal and -0.45 < np.median(gain[100:, 2]) < -0.3 and (gain[:, 2] > GAIN_BOUNDS[0]).all()
    (figure8, gain), (nominal, _) = result["figure8", "kdob-mppi"], result["figure8", "mppi"]
    assert figure8 > nominal and np.mean(gain[:, 2] == GAIN_BOUNDS[0]) > 0.5
