"""The leak-free H-step error (the plant branched off held-out laps and driven by controls that do
not depend on the lap's δ(t)) is free of the leak that the laps' own closed-loop controls open: a
model that is the bicycle plus a function of the controls — which cannot represent a clock δ(t) —
looks better than the bicycle with the laps' controls and is no better on the branches."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from controllers.models import PredictiveModel
from controllers.transitions import Transitions
from controllers.validation import leak_report
from experiments.configuration.config import load_config
from experiments.learning.branching import COPIES, reference_controls
from experiments.learning.collect import HELD, collect_held_out, training_seed, world_for
from experiments.runner import build_path
from mjx_vehicle.bicycle import clamp_steer
from mjx_vehicle.integrators import rk4_step
from tests.problems import TINY_TRAINING

H = 10


class ControlFunction(PredictiveModel):
    """The bicycle plus a body-frame velocity ``A u`` (m/s, rotated by θ into the world): a
    function of the controls alone, fitted by least squares to one lap's one-step residuals."""

    def __init__(self, vehicle, lap: Transitions):
        super().__init__(vehicle)
        nominal = super().step(torch.as_tensor(lap.x), torch.as_tensor(lap.u), 0.0).numpy()
        world = (lap.x_next - nominal)[:, :2] / vehicle.dt
        c, s = np.cos(lap.x[:, 2]), np.sin(lap.x[:, 2])
        body = np.column_stack((c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1]))
        self.a = torch.as_tensor(np.linalg.lstsq(lap.u, body, rcond=None)[0].T)  # [2, 2]

    def step(self, x, u, t):
        nxt = super().step(x, u, t)
        v = u.to(self.a.dtype) @ self.a.T
        c, s = torch.cos(x[:, 2]), torch.sin(x[:, 2])
        shift = torch.stack((c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]), -1).to(nxt.dtype)
        return torch.cat((nxt[:, :2] + self.vehicle.dt * shift, nxt[:, 2:]), -1)


@pytest.fixture(scope="module")
def laps():
    """Two held-out laps of nominal MPPI on the kinematic plant's paper scenario (δ(t) its only
    mismatch) under the transfer protocol: each at its own phase of δ(t), 40 branch starts each."""
    cfg = load_config(
        "quick",
        overrides=["path.name='sine'", "duration=12.0", "mppi.num_samples=256", "collection.val_laps=2",
                   "collection.val_branches=40"],
    )  # fmt: skip
    return cfg, collect_held_out(cfg, None, 0, H)


def test_a_function_of_the_controls_beats_the_bicycle_only_with_the_laps_own_controls(laps):
    cfg, (fit, judged) = laps
    model = ControlFunction(cfg.vehicle, fit.transitions)
    report = leak_report(model, PredictiveModel(cfg.vehicle), judged.transitions, judged.branches, H)
    closed, branched = report["closed_loop"]["ratio"], report["branched"]["ratio"]
    assert closed < 0.97, report  # the leak: the lap's controls carry its δ(t)
    assert branched >= 1.0, report  # the controls alone hold nothing of a clock δ(t)
    assert report["leak"]["ratio_of_ratios"] == closed / branched
    assert report["branched"]["windows"] == COPIES * report["branched"]["starts"] >= 4 * 30


def test_branches_are_the_lap_s_plant_under_the_reference_s_controls(laps):
    """Known answer: each branch is the lap's own plant (its δ(t), from the lap's state and time)
    integrated under the branch's controls, and those are the reference's feed-forward plus Σ-noise."""
    cfg, (lap, _) = laps
    b, data = lap.branches, lap.transitions
    assert b.u.shape == (len(b), H, 2) and b.truth.shape == (len(b), H, 5)
    assert (b.row + H <= round(cfg.duration / cfg.vehicle.dt)).all() and (np.diff(b.row) >= 0).all()
    ref = reference_controls(build_path(cfg), cfg.vehicle, float(data.t[b.row[0]]), H)
    noise = (b.u[:COPIES] - ref).reshape(-1, 2)
    assert np.all(np.abs(noise.mean(0)) < 3 * np.sqrt(np.asarray(cfg.mppi.noise_cov) / len(noise)) + 0.05)
    plant = world_for(cfg, training_seed(cfg.seed, HELD)).plant
    vehicle = cfg.vehicle
    for k in range(0, len(b), 37):
        x, t = data.x[b.row[k]], float(data.t[b.row[k]])
        for j in range(H):
            u = np.clip(b.u[k, j], vehicle.u_min, vehicle.u_max)
            x = clamp_steer(rk4_step(plant.derivative, x, u, t + j * vehicle.dt, vehicle.dt), vehicle.delta_max)
            np.testing.assert_allclose(b.truth[k, j], x, atol=1e-9)


TINY = (*TINY_TRAINING, "--set", "training.gate=false")


@pytest.mark.parametrize(("validate", "suffix"), [("branched", ""), ("branched-other", "_other")])
def test_early_stopping_judges_the_branches_it_names(cli, tmp_path, validate, suffix):
    """Known answer, without the gate: the weights kept are the best epoch's on the branches that
    ``training.validate`` names (the kinematic plant under the transfer protocol has both), so the
    best validation loss is the final model's H-step MSE ratio on those branches, which
    ``training.json`` reports as an RMSE ratio."""
    out = tmp_path / "train"
    code, _, err = cli("train", "--plant", "kinematic", "--path", "sine", "--residual", "icode", *TINY,
                       "--set", f"training.validate='{validate}'", "--out", out)  # fmt: skip
    assert code == 0, err
    report = json.loads((out / "training.json").read_text())
    last = report["rounds"][-1]
    assert ("under another realisation" in last["criterion"]) == (suffix == "_other"), last["criterion"]
    assert "branches off held-out task laps" in last["criterion"]
    judged = report["held_out"]["D_task"][f"position_rmse_h_branched{suffix}"]
    assert last["best_val_loss"] == pytest.approx(judged["ratio"] ** 2, rel=1e-6), (last, judged)
    assert last["nominal_val_loss"] == 1.0
