"""The disturbance observer's filter: its channels, the low-pass it was, the extrapolating α-β
filter that recovers a ramp drift exactly, and the model that rolls the estimate out."""

import dataclasses

import numpy as np
import pytest
import torch

from controllers.models import DriftModel
from controllers.observers import DriftFilter, ObserverConfig
from mjx_vehicle.bicycle import bicycle_derivative
from mjx_vehicle.conventions import STATE_NAMES, VehicleParams
from mjx_vehicle.errors import UsageError
from mjx_vehicle.integrators import rk4_step

P = VehicleParams()
ALL = tuple(STATE_NAMES)


def feed(observer: DriftFilter, drift, steps: int) -> float:
    """Residuals of ``steps`` control periods under the drift ``drift(t) [5]`` (each residual the
    drift's mean over its step, exact for a ramp); returns the time after the last step."""
    for k in range(steps):
        t = k * P.dt
        observer.update(torch.as_tensor(drift(t + 0.5 * P.dt), dtype=torch.float64), t)
    return steps * P.dt


def test_the_held_observer_is_the_low_pass_it_was():
    observer = DriftFilter(ObserverConfig(alpha=0.3, channels=ALL), P.dt)
    r = torch.tensor([1.0, -2.0, 0.5, 0.2, 0.1], dtype=torch.float64)
    observer.update(r, 0.0)
    torch.testing.assert_close(observer.drift, 0.3 * r)
    observer.update(r, P.dt)
    torch.testing.assert_close(observer.drift, (0.3 + 0.7 * 0.3) * r)
    torch.testing.assert_close(observer.at(10.0), observer.drift)  # held over any horizon


def test_only_the_chosen_channels_are_estimated():
    observer = DriftFilter(ObserverConfig(alpha=1.0), P.dt)  # the default: x, y, yaw
    observer.update(torch.ones(5, dtype=torch.float64), 0.0)
    np.testing.assert_array_equal(observer.drift.numpy(), [1.0, 1.0, 1.0, 0.0, 0.0])


def test_the_extrapolating_observer_recovers_a_ramp_drift_exactly():
    a, b = np.array([0.4, -0.3, 0.05, 0.0, 0.0]), np.array([0.2, 0.1, -0.02, 0.0, 0.0])
    ramp = lambda t: a + b * t  # noqa: E731
    extrapolating = DriftFilter(ObserverConfig(alpha=0.3, beta=0.05, extrapolate=True), P.dt)
    now = feed(extrapolating, ramp, 400)
    for k in range(20):  # over the horizon: the drift over each coming step, at its middle
        t = now + k * P.dt
        np.testing.assert_allclose(extrapolating.at(t).numpy(), ramp(t + 0.5 * P.dt), atol=1e-9)
    held = DriftFilter(ObserverConfig(alpha=0.3), P.dt)  # the low-pass lags a ramp, and holds
    feed(held, ramp, 400)
    lag = ramp(now + 0.5 * P.dt) - held.at(now).numpy()
    np.testing.assert_allclose(lag[:3], b[:3] * P.dt / 0.3, rtol=1e-6)  # b·dt/α behind at the next step


def test_the_observer_model_rolls_the_extrapolated_drift_out():
    extrapolating = DriftFilter(ObserverConfig(alpha=0.5, beta=0.1, extrapolate=True, channels=ALL), P.dt)
    b = np.array([0.3, 0.0, 0.1, 0.05, 0.0])
    now = feed(extrapolating, lambda t: b * t, 300)
    model = DriftModel(P, extrapolating.at).double()
    x = torch.tensor([[1.0, 2.0, 0.3, 4.0, 0.05]], dtype=torch.float64)
    u = torch.tensor([0.5, 0.1], dtype=torch.float64)
    states = list(model.rollout(x, u.expand(5, 1, 2), now))
    for k, state in enumerate(states):
        d = torch.as_tensor(b * (now + (k + 0.5) * P.dt), dtype=torch.float64)
        x = rk4_step(lambda s, a, _t, d=d: bicycle_derivative(s, a, P.wheelbase) + d, x, u[None], now, P.dt)
        torch.testing.assert_close(state, x, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"channels": ("x", "z")}, "observer.channels"),
        ({"channels": ()}, "observer.channels"),
        ({"channels": ("x", "x")}, "observer.channels"),
        ({"beta": 0.0}, "observer.beta"),
        ({"alpha": 1.5}, "observer.alpha"),
        ({"forgetting": 1.0}, "observer.forgetting"),
        ({"ridge": -1.0}, "observer.forgetting"),
        ({"harmonics": (0.5, 0.0)}, "observer.harmonics"),
        ({"harmonic": True, "harmonics": ()}, "observer.harmonics"),
    ],
)
def test_bad_observer_keys_are_usage_errors(kwargs, key):
    with pytest.raises(UsageError, match=key):
        ObserverConfig(**kwargs)


def test_the_observer_on_a_learned_model_uses_the_same_filter():
    """``KIND-dob-mppi``'s ObservedModel: what its inner model misses, filtered by the same
    DriftFilter, added after the inner step (here the inner model is the bicycle)."""
    from controllers.guard import ObservedModel
    from controllers.models import PredictiveModel

    config = ObserverConfig(alpha=0.5, beta=0.1, extrapolate=True)
    model = ObservedModel(PredictiveModel(P), config).to(device=torch.device("cpu"), dtype=torch.float64)
    alone = DriftFilter(config, P.dt)
    x = torch.tensor([0.0, 0.0, 0.2, 5.0, 0.02], dtype=torch.float64)
    u = torch.tensor([0.3, -0.1], dtype=torch.float64)
    for k in range(6):
        moved = model.inner.step(x[None], u[None], k * P.dt)[0] + P.dt * torch.tensor([0.1 * k, -0.2, 0.01, 0.3, 0.0])
        model.observe(moved, x, u, k * P.dt)
        alone.update((moved - model.inner.step(x[None], u[None], k * P.dt)[0]) / P.dt, k * P.dt)
        x = moved
    torch.testing.assert_close(model.filter.drift, alone.drift)
    assert model.filter.drift[3] == 0 and model.filter.rate[0] > 0  # speed is not a channel; x ramps
    t = 6 * P.dt + 0.3
    expected = model.inner.step(x[None], u[None], t) + P.dt * alone.at(t)
    torch.testing.assert_close(model.step(x[None], u[None], t), expected)


def test_the_harmonic_observer_fits_a_sinusoid_and_predicts_it_along_the_horizon():
    """δ(t) of one known frequency, a phase and an offset it does not know: after a few periods the
    harmonic fit predicts the drift over the coming horizon to the ridge prior's bias, where the
    low-pass lags it and holds its last value."""
    omega = 0.5
    amp, phase, offset = np.array([0.6, -0.4, 0.1, 0.0, 0.0]), np.array([0.3, 1.2, -0.7, 0, 0]), 0.05
    drift = lambda t: offset + amp * np.sin(omega * t + phase)  # noqa: E731
    harmonic = DriftFilter(ObserverConfig(harmonic=True, harmonics=(omega,), forgetting=0.995, ridge=0.1), P.dt)
    held = DriftFilter(ObserverConfig(alpha=0.3), P.dt)
    for observer in (harmonic, held):
        now = feed(observer, lambda t: drift(t) * (np.arange(5) < 3), 1200)  # 60 s: five periods
    ahead = [now + k * P.dt for k in range(20)]  # one horizon, a second
    truth = np.array([drift(t + 0.5 * P.dt) for t in ahead])[:, :3]
    fitted = np.array([harmonic.at(t).numpy() for t in ahead])
    assert np.abs(fitted[:, :3] - truth).max() < 5e-3 and not fitted[:, 3:].any()  # the other channels: 0
    lagging = np.array([held.at(t).numpy() for t in ahead])[:, :3]
    assert np.abs(lagging - truth).max() > 20 * np.abs(fitted[:, :3] - truth).max()
    harmonic.reset()
    assert not harmonic.at(now).any()  # the prior: no drift


LOW_PASS_LOST = ["observer.alpha=0.15", "observer.paths=[]", "observer.path_alpha=[]", "observer.path_beta=[]"]
"""The steer-clock low-pass observer as tuned before 2026-12-22 (α 0.15 on every path), which is lost
on the sine at seed 5000001; the retuning's per-path α 0.075 holds there."""


def test_where_the_held_observer_is_lost_the_harmonic_observer_holds():
    """The kinematic ``steer-clock`` scenario (steering gain 0.6 and the paper's δ(t) at a drawn
    phase), on a choice condition: the low-pass observer at α 0.15 (:data:`LOW_PASS_LOST`), whose held
    estimate and the steering feed each other, leaves the path; the harmonic observer, told δ(t)'s
    frequency only, stays on it and tracks closer than nominal MPPI (real closed-loop episodes)."""
    from experiments.configuration.config import load_config
    from experiments.runner import run_config

    metrics = {}
    for controller in ("mppi", "dob-mppi", "hdob-mppi"):
        cfg = load_config(
            "quick", overrides=["path.name='sine'", f"controller.name='{controller}'", *LOW_PASS_LOST],
            plant="kinematic", flags={"scenario": "steer-clock"},
        )  # fmt: skip
        metrics[controller] = run_config(dataclasses.replace(cfg, seed=5_000_001))[1]
    assert metrics["dob-mppi"]["lost"] and not metrics["hdob-mppi"]["lost"] and not metrics["mppi"]["lost"]
    assert metrics["hdob-mppi"]["rmse_position"] < 0.7 * metrics["mppi"]["rmse_position"]


def test_observer_loop_reads_the_steering_loop_off_an_observer_s_log(tmp_path, capsys):
    """``mjx-vehicle observer-loop``: on the steer-clock episode where dob-mppi (α 0.15) is lost its yaw
    estimate follows the bicycle's residual a few steps behind, and the steering swings at its
    rate bound; a file that is not an observer's log is one line and exit 2."""
    from experiments.cli import main

    run = ["run", "--plant", "kinematic", "--scenario", "steer-clock", "--path", "sine", "--seed", "5000001"]
    run += [a for setting in LOW_PASS_LOST for a in ("--set", setting)]
    assert main([*run, "--controller", "dob-mppi", "--out", str(tmp_path / "dob")]) == 0
    assert main(["observer-loop", str(tmp_path / "dob"), "--out", str(tmp_path / "loop.md")]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1].split(" | ")
    assert row[1:3] == ["dob-mppi", "lost"] and 0.0 < float(row[4]) <= 1.0 and float(row[5]) > 0.9
    assert float(row[9].rstrip("%")) > 10  # ω at its bound on more than a tenth of the steps
    assert (tmp_path / "loop.md").read_text().startswith("Written by `mjx-vehicle observer-loop ")
    # a lap lost early (its log cut to 31 steps here) keeps its row, without the measures it is too short for
    log = np.load(tmp_path / "dob" / "episode.npz")
    np.savez(tmp_path / "short.npz", **{k: log[k][:31] if log[k].ndim else log[k] for k in log.files})
    assert main(["observer-loop", str(tmp_path / "short.npz"), str(tmp_path / "dob")]) == 0
    out = capsys.readouterr().out
    short = next(line for line in out.splitlines() if line.startswith("| short |")).split(" | ")
    assert short[1] == "dob-mppi" and short[4:] == ["—"] * 7 + ["— |"]
    assert "too short to measure a lag of up to 40 (lost early): short (31 steps)." in out
    (tmp_path / "x.npz").write_bytes(b"not a log")
    assert main(["observer-loop", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot read" in err
