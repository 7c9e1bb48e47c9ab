"""The learned-model guard (controllers/guard.py) on the kinematic plant, where every model's
one-step error is known exactly: the plant is the bicycle plus a drift δ(t) along x, and the
"learned" residuals are ICODE networks whose weights are zero but for an output bias, so they add
a known constant (f) or a known multiple of the control (g). The guard must switch to the nominal
model and back as the truth moves, honour ``guard.margin``, keep a nearly right model, and with
the observer on top fall back to the observer on the nominal model (``dob-mppi``)."""

from __future__ import annotations

import math

import numpy as np
import torch

from controllers.families.learned import learned_dob_mppi, learned_mppi
from controllers.families.observer import dob_mppi
from controllers.guard import GuardConfig
from controllers.mppi import MPPIConfig
from controllers.task import Settings, Task
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import run_episode
from mjx_vehicle.metrics import episode_metrics
from mjx_vehicle.paths import PATHS
from mjx_vehicle.plants.kinematic import KinematicPlant
from tests.problems import fitted_residual

P = VehicleParams()
MPPI_SMALL = MPPIConfig(num_samples=128, horizon=10)


def constant_icode(drift=(0.0, 0.0, 0.0, 0.0, 0.0), gain=None) -> torch.nn.Module:
    """An ICODE whose ẋ_res = drift + gain · u_n exactly (all weights zero, output biases set,
    y_scale 1; u_n is the normalised control)."""
    r = fitted_residual("icode").float()
    with torch.no_grad():
        for p in r.parameters():
            p.zero_()
        r.f_net[-1].bias.copy_(torch.tensor(drift, dtype=torch.float32))
        if gain is not None:
            r.g_net[-1].bias.copy_(torch.tensor(gain, dtype=torch.float32).reshape(-1))
        r.y_scale.fill_(1.0)
    return r


def drift_along_x(amplitude: float, omega: float) -> Disturbance:
    """δ(t) = [A sin(ω t + φ), 0, 0]: constant A for ω = 0 (φ = π/2), else a sine starting at 0."""
    phase = math.pi / 2 if omega == 0 else 0.0
    return Disturbance(amplitude=(amplitude, 0.0, 0.0), omega=(omega, 0.0, 0.0), phase=(phase, 0.0, 0.0))


def episode(disturbance: Disturbance, factory, residual, duration: float, guard: GuardConfig | None = None):
    path = PATHS.get("ellipse")()
    plant = KinematicPlant(P, disturbance)
    guard = guard or GuardConfig()
    task, settings = Task(mppi=MPPI_SMALL), Settings(P, guard=guard, residual=residual)
    controller = factory(task, settings, "icode") if residual is not None else factory(task, settings)
    log = run_episode(plant, controller, path, duration, 0)
    return log, episode_metrics(log, path)


def test_the_guard_switches_to_the_nominal_model_and_back_as_the_truth_moves():
    """δ_x = 0.6 sin(ωt) against a model that adds 0.6 m/s along x: the model is worse than the
    nominal one exactly while sin(ωt) < 0.5, so the guard should fall back there and return."""
    omega = 2 * math.pi / 8.0
    log, m = episode(drift_along_x(0.6, omega), learned_mppi, constant_icode((0.6, 0, 0, 0, 0)), 16.0)
    fallback = log.extras["fallback"].astype(bool)
    worse = np.sin(omega * log.t[:-1]) < 0.5  # where the model's one-step error exceeds the nominal's
    switches_on = int(np.sum(~fallback[:-1] & fallback[1:]))
    switches_off = int(np.sum(fallback[:-1] & ~fallback[1:]))
    assert switches_on >= 2 and switches_off >= 1  # two periods: to the nominal model and back, twice
    agreement = float(np.mean(fallback == worse))
    assert agreement > 0.75, agreement  # measured 0.84; the window of 20 steps lags by ≈ 0.5 s
    assert m["fallback_steps"] == int(fallback.sum()) and not m["failed"]


def test_the_guard_honours_its_margin():
    """A constant drift of 0.5 m/s against a model that adds 1.1: its one-step error is 0.6·dt
    against the nominal's 0.5·dt, a ratio of squared errors of exactly 1.44."""
    truth, model = drift_along_x(0.5, 0.0), constant_icode((1.1, 0, 0, 0, 0))
    strict, _ = episode(truth, learned_mppi, model, 4.0, GuardConfig(margin=0.3))
    lenient, _ = episode(truth, learned_mppi, model, 4.0, GuardConfig(margin=0.6))
    assert strict.extras["fallback"][10:].mean() == 1.0  # 1.44 > 1 + 0.3: falls back once it has scored
    assert lenient.extras["fallback"].sum() == 0  # 1.44 < 1 + 0.6: keeps the model


def test_the_guard_keeps_a_nearly_right_model_and_it_tracks_better_than_nominal():
    truth = drift_along_x(0.5, 0.0)
    log, m = episode(truth, learned_mppi, constant_icode((0.45, 0, 0, 0, 0)), 10.0)
    assert log.extras["fallback"].sum() == 0
    _, nominal = episode(truth, learned_mppi, constant_icode(), 10.0)  # a zero residual: the nominal model
    assert m["rmse_position"] < 0.7 * nominal["rmse_position"], (m["rmse_position"], nominal["rmse_position"])


def test_with_the_observer_on_top_the_guard_falls_back_to_dob_mppi():
    """A model whose yaw rate gains 1.5 rad/s per unit of normalised steering rate: an error that
    moves with the control, which the observer (a filtered constant) cannot cancel. With the
    observer on top the guard must find the learned+observer model worse than nominal+observer
    and use the latter, which is dob-mppi's model; unguarded, the same model tracks worse."""
    truth = drift_along_x(0.5, 0.0)
    gain = np.zeros((5, 2))
    gain[2, 1] = 1.5
    model = constant_icode(gain=gain)
    log, m = episode(truth, learned_dob_mppi, model, 10.0)
    assert log.extras["fallback"].mean() > 0.8 and "drift_estimate" in log.extras
    assert np.allclose(log.extras["drift_estimate"][-40:, 0], 0.5, atol=0.05)  # the observer found the drift
    _, dob = episode(truth, dob_mppi, None, 10.0)
    assert m["rmse_position"] < 1.3 * dob["rmse_position"] and not m["failed"]
    _, unguarded = episode(truth, learned_dob_mppi, model, 10.0, GuardConfig(enabled=False))
    assert unguarded["rmse_position"] > 1.5 * m["rmse_position"], (unguarded["rmse_position"], m["rmse_position"])


def test_the_guard_scores_both_models_on_the_state_they_predicted():
    """One step of bookkeeping: after a step the guard has scored the learned and the nominal
    model on the state reached, with its weights, as the docstring states."""
    truth = drift_along_x(0.5, 0.0)
    controller = learned_mppi(Task(mppi=MPPI_SMALL), Settings(P, residual=constant_icode((1.0, 0, 0, 0, 0))), "icode")
    path, plant = PATHS.get("ellipse")(), KinematicPlant(P, truth)
    state = plant.reset(0, path.initial_state(P.wheelbase))
    controller.reset()
    u = controller.act(state, plant.time, path)
    state = plant.step(u)
    pred_learned, pred_nominal = controller.pending
    # the drift moves x alone, by 0.5·dt; the nominal model misses it, the model adds 1.0·dt (float32)
    np.testing.assert_allclose(state - pred_nominal, [0.5 * P.dt, 0, 0, 0, 0], atol=2e-5)
    np.testing.assert_allclose(state - pred_learned, [-0.5 * P.dt, 0, 0, 0, 0], atol=2e-5)
    controller._score(state)
    w = controller.weights
    assert controller.errors_learned[-1] == float((((state - pred_learned) * w) ** 2).sum())
    assert controller.errors_nominal[-1] == float((((state - pred_nominal) * w) ** 2).sum())
