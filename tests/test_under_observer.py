"""Training under the observer (``collection.under_observer``): the replayed observer is the one
``dob-mppi`` runs, its estimate is removed from the residual's targets, and `train` drives, judges
and accepts the model with its observer."""

import json

import numpy as np
import torch

from controllers.families.observer import dob_mppi
from controllers.mppi import MPPIConfig
from controllers.observers import ObserverConfig, replay_drift
from controllers.residuals import make_residual
from controllers.residuals.icode import ICODEOptions
from controllers.task import Settings, Task
from controllers.trainer import Trainer, TrainingConfig
from controllers.transitions import RANDOM, Transitions
from mjx_vehicle.bicycle import bicycle_derivative
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import run_episode
from mjx_vehicle.integrators import rk4_step
from mjx_vehicle.paths import PATHS
from mjx_vehicle.plants.kinematic import KinematicPlant
from tests.test_learning import TINY

P = VehicleParams()


def test_the_replayed_observer_is_the_one_dob_mppi_ran():
    """Replayed on dob-mppi's own log, the estimate at each step is the one the controller held."""
    for observer in (ObserverConfig(alpha=0.3), ObserverConfig(alpha=0.5, beta=0.1, extrapolate=True)):
        task, settings = Task(mppi=MPPIConfig(num_samples=64, horizon=8)), Settings(P, observer=observer)
        path = PATHS.get("sine")()
        log = run_episode(KinematicPlant(P, Disturbance()), dob_mppi(task, settings), path, 3.0, 0)
        data = Transitions.from_trajectory(log.state, log.control, log.t, RANDOM, 0)
        drift, rate, anchor = replay_drift(data, observer, P)
        held = log.extras["drift_estimate"]  # the filter's drift when each control was chosen
        np.testing.assert_allclose(drift, held, atol=2e-5 * np.abs(held).max())
        assert np.abs(held[10:, :2]).max() > 0.05 and (rate != 0).any() == observer.extrapolate
        np.testing.assert_allclose(anchor[1:], log.t[:-2] + 0.5 * P.dt)


def drifting_episodes(n_episodes: int, steps: int, drift) -> Transitions:
    """Episodes of the bicycle plus a drift ``drift(x)`` under smooth random controls."""
    rng = np.random.default_rng(0)
    parts = []
    for e in range(n_episodes):
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3), 3.0, 0.0])
        states, controls = [x], []
        u = np.zeros(2)
        for _ in range(steps):
            u = np.clip(0.9 * u + 0.1 * rng.normal(0, [1.0, 0.6]), P.u_min, P.u_max)
            x = rk4_step(lambda s, a, t: bicycle_derivative(s, a, P.wheelbase) + drift(s), x[None], u[None], 0.0, P.dt)[
                0
            ]
            states.append(x)
            controls.append(u)
        parts.append(
            Transitions.from_trajectory(np.array(states), np.array(controls), P.dt * np.arange(steps + 1), RANDOM, e)
        )
    return Transitions.concat(parts)


def test_training_under_the_observer_leaves_it_the_drift_it_can_estimate():
    """A drift that changes slowly with the heading: the residual trained alone learns it; trained
    under the observer, which tracks it within a few steps, the residual's targets no longer hold
    it and it learns ≪ that."""

    def drift(s):
        return np.column_stack((0.5 + 0.2 * np.cos(s[:, 2]), -0.3 + 0.2 * np.sin(s[:, 2]), np.full(len(s), 0.1),
                                np.zeros(len(s)), np.zeros(len(s))))  # fmt: skip

    data = drifting_episodes(6, 120, drift)
    mean_drift = np.abs(drift(data.x)[:, :3].mean(0))
    config = TrainingConfig(epochs=40, patience=40, batch_size=128, val_fraction=0.2)
    learned, trainers = {}, {}
    for name, observer in (("alone", None), ("under", ObserverConfig(alpha=0.3))):
        torch.manual_seed(0)
        residual = make_residual("icode", ICODEOptions(hidden=(16, 16))).double()
        trainers[name] = Trainer(P, config, seed=0, progress=False, observer=observer)
        assert trainers[name].previous_fit is None  # the first fit replays the observer on the bicycle
        trainers[name].fit(residual, data)
        with torch.no_grad():
            out = residual(torch.as_tensor(data.x), torch.as_tensor(data.u)).numpy()
        learned[name] = np.abs(out[:, :3].mean(0))
    # x and y (the yaw drift is constant: a residual scaled by its targets' spread barely learns it)
    assert (learned["alone"][:2] > 0.6 * mean_drift[:2]).all(), (learned, mean_drift)  # the drift itself
    assert (learned["under"][:2] < 0.1 * learned["alone"][:2]).all(), learned  # what the observer leaves
    # a later round replays the observer on the last fit's model: on what the learned model leaves,
    # as the observer inside icode-dob-mppi sees it (here the drift the model learned is gone from it)
    observer = ObserverConfig(alpha=0.3)
    on_bicycle = replay_drift(data, observer, P)[0][:, :2]
    on_model = replay_drift(data, observer, P, trainers["alone"].previous_fit)[0][:, :2]
    assert np.abs(on_model).mean() < 0.5 * np.abs(on_bicycle).mean()


def test_train_under_the_observer_drives_judges_and_accepts_with_it(cli, tmp_path):
    out = tmp_path / "train"
    code, _, err = cli(
        "train", "--plant", "kinematic", "--path", "sine", "--residual", "icode", *TINY,
        "--set", "collection.under_observer=true", "--set", "collection.accept_laps=1", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    assert "acceptance: icode-dob-mppi against dob-mppi" in err
    report = json.loads((out / "training.json").read_text())
    assert report["under_observer"] is True and report["acceptance"]["laps"] == 1
    for controller in ("icode-dob-mppi", "icode-adapt-mppi"):  # the trained model, from the command line
        code, _, err = cli(
            "run", "--plant", "kinematic", "--path", "sine", "--controller", controller, "--model", out / "model.pt",
            "--duration", "2.0", "--set", "mppi.num_samples=64", "--out", tmp_path / controller,
        )  # fmt: skip
        assert code == 0, err
        metrics = json.loads((tmp_path / controller / "metrics.json").read_text())
        assert not metrics["failed"] and metrics["rmse_position"] < 1.0
