"""The steering-gain observer (``sdob-mppi``): its bicycle with the wheels at k·δ is the kinematic
plant's own, its fit recovers the plant's steering gain beside δ(t)'s sinusoids, and in closed
loop it holds on the figure-8 where ``kdob-mppi``'s one gain on the yaw rate cannot."""

import dataclasses

import numpy as np
import torch

from controllers.models import CoupledDriftModel, OracleModel
from controllers.observers import DriftFilter, ObserverConfig
from controllers.steering import SteeredDriftModel, SteeringGainFit, steered_step
from mjx_vehicle.bicycle import clamp_steer, erred_bicycle_derivative
from mjx_vehicle.conventions import STATE_NAMES, VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.integrators import rk4_step

P = VehicleParams()
ALL = tuple(STATE_NAMES)
GAIN = 0.6


def states_and_controls(n: int, seed: int = 3):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 5, generator=gen, dtype=torch.float64) * torch.tensor([3, 3, 1, 1, 0.5])
    x = x + torch.tensor([0, 0, 0, 4, 0])
    u = torch.randn(n, 2, generator=gen, dtype=torch.float64) * torch.tensor([1.0, 0.5])
    return x, u


def test_the_steered_bicycle_is_the_kinematic_plant_with_that_steering_gain():
    """:func:`steered_step` (the fused bicycle in coordinates where the steering is k·δ) against RK4
    of the plant's own derivative with ``steer_gain`` k and a held drift, δ clamped at δ_max."""
    x, u = states_and_controls(256)
    drift = torch.tensor([0.3, -0.2, 0.1, 0.05, 0.02], dtype=torch.float64)
    for k in (0.6, 1.0, 1.7):
        plant = lambda x, u, t, k=k: erred_bicycle_derivative(x, u, P.wheelbase, drift, k)  # noqa: E731
        expected = clamp_steer(rk4_step(plant, x, u, 0.0, P.dt), P.delta_max)
        torch.testing.assert_close(steered_step(x, u, P, k, drift), expected)


def open_loop(steps: int) -> torch.Tensor:
    """Controls that do not depend on any realisation: as tests/test_coupled_observer.py's, but the
    steering swept to ±1.15 rad, where tan(0.6 δ)/tan δ runs from 0.6 to 0.3."""
    t = torch.arange(steps, dtype=torch.float64) * P.dt
    return torch.stack((0.2 * torch.sin(0.21 * t), 1.5 * torch.cos(1.3 * t)), 1)


def test_the_fit_recovers_the_plant_s_steering_gain_and_predicts_the_plant():
    """On the kinematic plant with a steering gain of 0.6 and the paper's δ(t) at a phase it is not
    told, under controls that do not depend on δ(t) and sweep the steering to ±1.15 rad: k is the
    plant's to 0.005, and the fitted model's one-second prediction is several times closer than
    the coupled observer's (``kdob-mppi``'s one gain on the bicycle's yaw rate); a reset is the
    bicycle."""
    plant = OracleModel(P, Disturbance(phase=(0.4, 2.1, -1.0)), steer_gain=GAIN).double()
    config = ObserverConfig(channels=ALL, harmonic=True, harmonics=(0.5,), forgetting=0.995, ridge=1.0)
    fit, coupled = SteeringGainFit(config, P), DriftFilter(config, P.dt, coupled=True)
    nominal = OracleModel(P, Disturbance(enabled=False)).double()
    u = open_loop(1220)
    x = torch.tensor([0.0, 0.0, 0.0, 4.0, 0.0], dtype=torch.float64)
    for k in range(1200):
        t = k * P.dt
        nxt = plant.step(x[None], u[k][None], t)[0]
        fit.update(nxt, x, u[k], t + 0.5 * P.dt)
        predicted = nominal.step(x[None], u[k][None], t)[0]
        coupled.update((nxt - predicted) / P.dt, t, (predicted - x) / P.dt)
        x = nxt
    assert abs(fit.gain - GAIN) < 0.005, fit.gain  # measured: 0.6003
    now, ahead = 1200 * P.dt, u[1200:, None]
    truth = torch.stack(list(plant.rollout(x[None], ahead, now)))[:, 0, :3]
    steered = SteeredDriftModel(P, lambda t: fit.at(t + 0.5 * P.dt), lambda: fit.gain)
    error = float((steered.trajectory(x[None], ahead, now)[:, 0, :3] - truth).norm(dim=1).max())
    gained = CoupledDriftModel(P, coupled.at, coupled.gain)
    other = float((gained.trajectory(x[None], ahead, now)[:, 0, :3] - truth).norm(dim=1).max())
    assert error < 0.25 * other, (error, other)  # measured: 0.012 m against 0.171 m
    chained, y = [], x[None]
    for k in range(len(ahead)):  # the horizon at once is the steps chained
        y = steered.step(y, ahead[k], now + k * P.dt)
        chained.append(y)
    torch.testing.assert_close(steered.trajectory(x[None], ahead, now), torch.stack(chained))
    fit.reset()
    assert fit.gain == 1.0 and not fit.at(now).any()


def test_on_the_steer_clock_figure8_the_steering_gain_holds_where_one_yaw_gain_cannot():
    """Real closed-loop episodes of the kinematic ``steer-clock`` figure-8 on the choice condition
    where ``kdob-mppi`` tracks worse than nominal MPPI (tests/test_coupled_observer.py): ``sdob-mppi``
    ends the lap with k at the plant's 0.6 and tracks at under half nominal MPPI's error."""
    from experiments.configuration.config import load_config
    from experiments.runner import run_config

    result = {}
    for controller in ("mppi", "sdob-mppi"):
        cfg = load_config(
            "quick", overrides=["path.name='figure8'", f"controller.name='{controller}'"],
            plant="kinematic", flags={"scenario": "steer-clock"},
        )  # fmt: skip
        log, metrics = run_config(dataclasses.replace(cfg, seed=5_000_001))[:2]
        result[controller] = metrics, log.extras.get("gain_estimate")
    (steered, gain), (nominal, _) = result["sdob-mppi"], result["mppi"]
    assert not steered["lost"] and steered["rmse_position"] < 0.5 * nominal["rmse_position"]
    assert abs(float(np.median(gain[-100:, 0])) - GAIN) < 0.03
