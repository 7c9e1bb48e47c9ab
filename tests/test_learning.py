"""Residual learning: structure, recovery of known residuals, checkpoints, the guard, the
disturbance observer, and `train` → `run --controller icode-mppi` end to end."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from controllers.checkpoint import load_checkpoint, save_checkpoint
from controllers.families.learned import learned_dob_mppi, learned_mppi
from controllers.guard import GuardConfig
from controllers.models import PredictiveModel, learned_model
from controllers.mppi import MPPIConfig
from controllers.residuals import ICODE, RESIDUALS, ICODEOptions, ResidualOptions, make_residual
from controllers.task import Settings, Task
from controllers.trainer import RANDOM, TASK, Trainer, TrainingConfig, Transitions, window_starts
from controllers.transitions import HELD_OUT
from experiments.configuration.config import load_config
from experiments.learning.collect import collect_random
from experiments.runner import World, run_config
from mjx_vehicle.bicycle import bicycle_derivative
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import run_episode
from mjx_vehicle.errors import UsageError
from mjx_vehicle.integrators import rk4_step
from mjx_vehicle.paths import PATHS
from mjx_vehicle.plants.kinematic import KinematicOptions, KinematicPlant
from tests.problems import TINY_TRAINING as TINY
from tests.problems import affine_truth, random_states, synthetic_transitions
from tests.problems import fitted_residual as fitted

P = VehicleParams()
SMALL_MPPI = MPPIConfig(num_samples=128, horizon=10)


def guarded(task, settings, kind, residual):
    """The learned controller of ``kind`` around a residual in memory."""
    return learned_mppi(task, dataclasses.replace(settings, residual=residual), kind)


def test_icode_is_exactly_affine_in_u():
    r = fitted("icode")
    x = torch.randn(50, 5, dtype=torch.float64) * 3
    u1, u2 = torch.randn(50, 2, dtype=torch.float64) * 5, torch.randn(50, 2, dtype=torch.float64) * 5
    for a in (0.3, -1.7, 4.0):  # also far outside the data: u is not clamped
        torch.testing.assert_close(r(x, a * u1 + (1 - a) * u2), a * r(x, u1) + (1 - a) * r(x, u2), atol=1e-10, rtol=0)


def test_node_is_not_affine_in_u_and_yaw_enters_as_sin_cos():
    r = fitted("node")
    x = torch.randn(50, 5, dtype=torch.float64)
    u1, u2 = torch.randn(50, 2, dtype=torch.float64), torch.randn(50, 2, dtype=torch.float64)
    assert (r(x, 0.5 * u1 + 0.5 * u2) - 0.5 * (r(x, u1) + r(x, u2))).abs().max() > 1e-6
    turned = x.clone()
    turned[:, 2] += 2 * math.pi
    torch.testing.assert_close(r(turned, u1), r(x, u1))


def test_bad_residual_settings_are_refused():
    with pytest.raises(UsageError, match="unknown residual kind 'gp'; known: icode, icode-time, mlp, node"):
        make_residual("gp")
    with pytest.raises(UsageError, match="features"):
        ResidualOptions(hidden=(8,), features=("yaw",))
    with pytest.raises(UsageError, match="residual kind node takes ResidualOptions"):
        make_residual("node", ICODEOptions())
    with pytest.raises(UsageError, match="unknown config key residual.shared for residual kind node"):
        load_config("quick", overrides=["residual.kind='node'", "residual.shared=true"])
    with pytest.raises(UsageError, match="residual.features"):
        load_config("quick", overrides=["residual.features=['xy','xy']"])


def held_out_ratio(residual, data, trainer):
    """‖x_{t+1} − learned‖ / ‖x_{t+1} − nominal‖ on the trainer's validation split."""
    val = data.select(trainer.last_val_idx)
    model, nominal = learned_model(P, residual), PredictiveModel(P)
    with torch.no_grad():
        xs, us = torch.tensor(val.x, dtype=torch.float32), torch.tensor(val.u, dtype=torch.float32)
        e_l = val.x_next - model.step(xs, us, 0.0).double().numpy()
        e_n = val.x_next - nominal.step(xs, us, 0.0).double().numpy()
    return np.linalg.norm(e_l) / np.linalg.norm(e_n)


def test_icode_recovers_a_known_input_affine_residual():
    data = synthetic_transitions(4000, 0, affine_truth)
    residual = ICODE(ICODEOptions(hidden=(64, 64), features=("heading", "speed", "steer")))
    trainer = Trainer(P, TrainingConfig(lr=3e-3, epochs=150, batch_size=256, patience=20), seed=0, progress=False)
    trainer.fit(residual, data)
    assert held_out_ratio(residual, data, trainer) < 0.05  # one-step error < 5% of the residual's effect


def test_training_cuts_the_one_step_error_on_a_drag_and_steering_gain_plant():
    cfg = load_config(
        "quick",
        overrides=[
            "disturbance.enabled=false",
            "path.name='ellipse'",
            "collection.rand_episodes=12",
            "collection.rand_duration=8.0",
        ],
    )
    plant = KinematicPlant(cfg.vehicle, cfg.disturbance, KinematicOptions(drag=0.06, steer_gain=0.8))
    tr = cfg.collection
    world = World(PATHS.get("ellipse")(), cfg.disturbance, plant, np.zeros(4))
    data = collect_random(
        lambda seed: world, cfg.vehicle, tr.excitation, tr.rand_episodes, tr.rand_duration, cfg.duration, 0
    )
    assert np.abs(data.u[:, 1]).max() > 1.5 and np.abs(data.x[:, 4]).max() > 0.6  # the envelope MPPI explores
    residual = ICODE(ICODEOptions(hidden=(64, 64), features=("heading", "speed", "steer")))
    trainer = Trainer(P, TrainingConfig(lr=3e-3, epochs=150, batch_size=256, patience=20), seed=0, progress=False)
    trainer.fit(residual, data)
    assert held_out_ratio(residual, data, trainer) < 0.2  # ≥ 80% lower one-step error than the nominal model


def test_training_is_deterministic():
    data = synthetic_transitions(600, 1, lambda x, u: 0.1 * np.ones_like(x))
    outs = []
    for _ in range(2):
        r = ICODE(ICODEOptions(hidden=(16, 16), features=("heading", "speed")))
        Trainer(P, TrainingConfig(epochs=3), seed=5, progress=False).fit(r, data)
        outs.append(r(torch.zeros(3, 5), torch.ones(3, 2)).detach())
    torch.testing.assert_close(outs[0], outs[1], atol=0, rtol=0)


def test_k_step_windows_stay_inside_episodes():
    states = np.cumsum(np.ones((11, 5)), axis=0)
    a = Transitions.from_trajectory(states, np.zeros((10, 2)), np.arange(11.0), RANDOM, 0)
    b = Transitions.from_trajectory(states, np.zeros((10, 2)), np.arange(11.0), RANDOM, 1)
    data = Transitions.concat([a, b])
    starts = window_starts(data, np.arange(20), 3)
    assert list(starts) == [*range(0, 8), *range(10, 18)]


def _episodes(n_episodes: int, length: int, source: int, seed: int, residual=affine_truth) -> Transitions:
    """``n_episodes`` episodes of ``length`` transitions of f_nom + residual, from ``source``."""
    parts = []
    for e in range(n_episodes):
        d = synthetic_transitions(length, seed * 1000 + e, residual)
        parts.append(
            dataclasses.replace(d, source=np.full(length, source), episode=np.full(length, e), step=np.arange(length))
        )
    return Transitions.concat(parts)


def test_the_episode_split_never_shares_an_episode_between_train_and_validation():
    from controllers.transitions import TASK

    data = Transitions.concat([_episodes(10, 30, RANDOM, 0), _episodes(3, 30, TASK, 1)])
    for seed in range(5):
        train, val = Trainer(P, TrainingConfig(), seed=seed, progress=False).split(data)
        assert sorted([*train, *val]) == list(range(len(data)))  # every row exactly once
        key = lambda idx: {(int(data.source[i]), int(data.episode[i])) for i in idx}  # noqa: E731
        assert not key(train) & key(val)
        assert key(val) and {s for s, _ in key(val)} == {RANDOM, TASK}  # a held-out lap of each source
        assert len([e for s, e in key(val) if s == RANDOM]) == 2  # 20% of the 10 D_rand episodes
    train, val = Trainer(P, TrainingConfig(split="transition"), seed=0, progress=False).split(data)
    assert key(train) & key(val)  # the old split shares episodes: neighbours of training steps
    with pytest.raises(UsageError, match="training.split"):
        TrainingConfig(split="lap")


def test_the_task_weight_pulls_the_fit_towards_d_task():
    """D_rand and D_task disagree (two different residuals on the same states): a larger weight on
    D_task fits D_task better and D_rand worse."""
    from controllers.transitions import TASK

    other = lambda x, u: -affine_truth(x, u)  # noqa: E731
    data = Transitions.concat([_episodes(6, 100, RANDOM, 0), _episodes(2, 100, TASK, 1, other)])
    errors = {}
    for w in (1.0, 20.0):
        r = ICODE(ICODEOptions(hidden=(32, 32), features=("heading", "speed", "steer")))
        cfg = TrainingConfig(lr=3e-3, epochs=60, patience=60, task_weight=w, val_fraction=0.0)
        Trainer(P, cfg, seed=0, progress=False).fit(r, data)
        model = learned_model(P, r)
        with torch.no_grad():
            pred = model.step(
                torch.as_tensor(data.x, dtype=torch.float32), torch.as_tensor(data.u, dtype=torch.float32), 0.0
            )
        err = ((pred.double().numpy() - data.x_next) ** 2).sum(1)
        errors[w] = (err[data.source == TASK].mean(), err[data.source == RANDOM].mean())
    assert errors[20.0][0] < 0.5 * errors[1.0][0]
    assert errors[20.0][1] > errors[1.0][1]


@pytest.mark.parametrize("kind", RESIDUALS.names())
def test_every_residual_kind_runs_inside_mppi(kind):
    ctrl = guarded(Task(mppi=SMALL_MPPI), Settings(P), kind, fitted(kind).float())
    path = PATHS.get("sine")()
    log = run_episode(KinematicPlant(P, Disturbance()), ctrl, path, 1.0, 0)
    assert not log.failed and np.isfinite(log.state).all()
    assert np.all(np.abs(log.control) <= P.u_max + 1e-9)
    assert log.extras["fallback"].shape == (20,)


def test_checkpoint_round_trip_and_refusals(tmp_path):
    r = fitted("icode").float()
    f = tmp_path / "model.pt"
    save_checkpoint(f, r, P, "kinematic", {"path": "sine"})
    back, header = load_checkpoint(f, P, kind="icode")
    x, u = torch.randn(7, 5), torch.randn(7, 2)
    torch.testing.assert_close(back(x, u), r(x, u), atol=0, rtol=0)
    assert header["kind"] == "icode" and header["plant"] == "kinematic" and header["features"] == list(r.features)
    with pytest.raises(UsageError, match="holds a 'icode' residual; this controller needs 'node'"):
        load_checkpoint(f, P, kind="node")
    with pytest.raises(UsageError, match="vehicle.dt"):
        load_checkpoint(f, dataclasses.replace(P, dt=0.1), kind="icode")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(UsageError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    (tmp_path / "cut.pt").write_bytes(f.read_bytes()[:200])
    with pytest.raises(UsageError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"header": "{}", "state_dict": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(UsageError, match="cannot read checkpoint"):  # weights_only refuses arbitrary objects
        load_checkpoint(tmp_path / "evil.pt")
    blob = torch.load(f, weights_only=True)
    blob["header"] = json.dumps({**json.loads(blob["header"]), "hidden": [8, 8]})
    torch.save(blob, tmp_path / "mismatch.pt")
    with pytest.raises(UsageError, match="does not match its header"):
        load_checkpoint(tmp_path / "mismatch.pt")


def test_the_guard_falls_back_from_a_wrong_model_and_not_from_a_right_one():
    path = PATHS.get("ellipse")()
    plant = KinematicPlant(P, Disturbance(enabled=False))
    task, settings = Task(mppi=SMALL_MPPI), Settings(P)
    wrong = fitted("icode").float()
    with torch.no_grad():
        for p in wrong.parameters():
            p.zero_()
        f_out = wrong.f_head if wrong.shared else wrong.f_net[-1]
        f_out.bias.copy_(torch.tensor([3.0, -3.0, 2.0, 0.0, 0.0]))  # a large drift that is not there
        wrong.y_scale.fill_(1.0)
    log = run_episode(plant, guarded(task, settings, "icode", wrong), path, 6.0, 0)
    assert log.extras["fallback"].mean() > 0.6
    from mjx_vehicle.metrics import episode_metrics

    m = episode_metrics(log, path)
    assert m["fallback_steps"] == int(log.extras["fallback"].sum()) and m["fallback_fraction"] > 0.6
    unguarded_settings = dataclasses.replace(settings, guard=GuardConfig(enabled=False))
    unguarded = episode_metrics(
        run_episode(plant, guarded(task, unguarded_settings, "icode", wrong), path, 6.0, 0), path
    )
    assert unguarded["fallback_steps"] == 0
    assert m["rmse_position"] < 0.5 * unguarded["rmse_position"]  # the fallback is what kept it near the path

    right = fitted("icode").float()
    with torch.no_grad():
        for p in right.parameters():
            p.zero_()  # a residual of zero: exactly the nominal model, never worse
    log = run_episode(plant, guarded(task, settings, "icode", right), path, 3.0, 0)
    assert log.extras["fallback"].sum() == 0


def test_a_learned_model_with_an_observer_estimates_what_the_model_leaves_over():
    """icode-dob-mppi with a residual of zero is the observer: its drift estimate follows δ(t) and it
    tracks like dob-mppi; with the guard falling back it is dob-mppi's observer on the nominal model."""
    from controllers.families.observer import dob_mppi
    from controllers.registry import CONTROLLERS

    path = PATHS.get("figure8")()
    disturbance = Disturbance()
    plant = KinematicPlant(P, disturbance)
    task, settings = Task(mppi=MPPIConfig(num_samples=256, horizon=15)), Settings(P)
    zero = fitted("icode").float()
    with torch.no_grad():
        for p in zero.parameters():
            p.zero_()
    controller = learned_dob_mppi(task, dataclasses.replace(settings, residual=zero), "icode")
    log = run_episode(plant, controller, path, 12.0, 0)
    estimate = log.extras["drift_estimate"]
    truth = np.array([disturbance.drift(t) for t in log.t[:-1]])
    for c in (0, 1):  # ẋ and ẏ components of δ(t), lagged by the filter
        assert np.corrcoef(estimate[20:, c], truth[20:, c])[0, 1] > 0.9
    from mjx_vehicle.metrics import episode_metrics

    both = episode_metrics(log, path)
    dob = episode_metrics(run_episode(plant, dob_mppi(task, settings), path, 12.0, 0), path)
    assert both["rmse_position"] < 1.3 * dob["rmse_position"] and not both["failed"]
    assert "icode-dob-mppi" in CONTROLLERS and "node-dob-mppi" in CONTROLLERS and "mlp-dob-mppi" in CONTROLLERS


def test_disturbance_observer_beats_nominal_mppi_on_the_kinematic_plant():
    base = ["duration=15.0", "path.name='figure8'"]
    nominal = run_config(load_config("quick", overrides=[*base, "controller.name='mppi'"]))[1]
    dob = run_config(load_config("quick", overrides=[*base, "controller.name='dob-mppi'"]))[1]
    for axis in ("rmse_x", "rmse_y"):
        assert dob[axis] < 0.5 * nominal[axis]


@pytest.mark.parametrize("plant", ["kinematic", "mujoco-car"])
def test_train_then_run_end_to_end(cli, tmp_path, plant):
    out = tmp_path / "train"
    code, _, err = cli("train", "--plant", plant, "--path", "sine", "--residual", "icode", *TINY, "--out", out)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "config.toml",
        "dataset.npz",
        "model.pt",
        "training.json",
        "training.png",
    ]
    report = json.loads((out / "training.json").read_text())
    assert [r["round"] for r in report["rounds"]] == [0, 1] and "D_rand" in report["held_out"]
    assert report["rounds"][1]["task_transitions"] == 60
    environment = report["environment"]  # what its rounding depends on (README, "Determinism")
    assert environment["torch"] == torch.__version__ and environment["torch_cpu_capability"]
    data, meta = Transitions.load(out / "dataset.npz")
    held = data.episode >= HELD_OUT  # the held-out laps, saved beside the training transitions
    assert meta["plant"] == plant and (~held).sum() == report["rounds"][1]["transitions"]
    assert held.sum() == 2 * 60 and set(data.source[held]) == {TASK}  # one lap per round, 1 s each
    assert report["held_out"]["D_task"]["transitions"] == 120
    assert report["held_out"]["D_task"]["position_rmse_h"]["steps"] == 20
    code, _, err = cli(
        "run",
        "--plant",
        plant,
        "--path",
        "sine",
        "--controller",
        "icode-mppi",
        "--model",
        out / "model.pt",
        "--duration",
        "1.0",
        "--set",
        "mppi.num_samples=64",
        "--out",
        tmp_path / "run",
    )
    assert code == 0, err
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "fallback_fraction" in metrics and len(metrics["one_step_rmse"]) == 5
    assert metrics["model_plant"] == plant and "trained on plant" not in err
    other = "kinematic" if plant == "mujoco-car" else "mujoco-car"
    code, _, err = cli(
        "run", "--plant", other, "--path", "sine", "--controller", "icode-mppi", "--model", out / "model.pt",
        "--duration", "0.5", "--set", "mppi.num_samples=32", "--out", tmp_path / "elsewhere",
    )  # fmt: skip
    assert code == 0, err  # allowed, and said: a model of one plant on another
    assert f"was trained on plant {plant}; it now runs on plant {other}" in err
    assert json.loads((tmp_path / "elsewhere" / "metrics.json").read_text())["model_plant"] == plant
    code, _, err = cli(
        "run", "--plant", plant, "--path", "sine", "--controller", "icode-dob-mppi", "--model", out / "model.pt",
        "--duration", "1.0", "--set", "mppi.num_samples=64", "--out", tmp_path / "observed",
    )  # fmt: skip
    assert code == 0, err  # the learned model with the observer on top, on both plants
    observed = np.load(tmp_path / "observed" / "episode.npz")
    assert np.isfinite(observed["extra_drift_estimate"]).all() and len(observed["extra_drift_estimate"]) == 20
    from experiments.cli import main as cli_main
    from experiments.study.summarize import held_out, rounds, sensitivity

    assert f"| {plant} | sine | icode |" in held_out(tmp_path)
    assert f"| {plant} | sine | icode | xy, heading, speed, steer |" in sensitivity(tmp_path)
    m1 = report["rounds"][1]["task_episode"]
    assert f"| {plant} | sine | icode | 0 | {m1['rmse_x']:.2f} / {m1['rmse_y']:.2f} (" in rounds(tmp_path)

    def main(argv):
        return cli_main(["summarize", *argv])

    assert main([]) == main(["--what", "models"]) == main([str(tmp_path / "missing")]) == 2
    assert main([str(tmp_path)]) == 2  # a train directory is no study
    assert main(["--what", "models", str(tmp_path)]) == 0


def test_learned_controllers_need_a_matching_model(cli, tmp_path):
    code, _, err = cli("run", "--controller", "icode-mppi", "--duration", "0.5", "--out", tmp_path / "a")
    assert code == 2 and "needs a trained residual" in err
    (tmp_path / "bad.pt").write_text("garbage")
    code, _, err = cli("run", "--controller", "node-mppi", "--model", tmp_path / "bad.pt", "--out", tmp_path / "b")
    assert code == 2 and "cannot read checkpoint" in err and not (tmp_path / "b").exists()
    for name, text in (("path.csv", "t,x,y\n0,0,0\n"), ("m.json", '{"header": 1}')):  # what a new user tried
        (tmp_path / name).write_text(text)
        code, _, err = cli("run", "--controller", "icode-mppi", "--model", tmp_path / name, "--out", tmp_path / "c")
        assert code == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "c").exists()
        assert "is not an mjx-vehicle checkpoint" in err and "weights_only" not in err and "Error" not in err
    code, _, err = cli("run", "--controller", "icode-mppi", "--model", tmp_path, "--out", tmp_path / "d")
    assert code == 2 and "no model.pt in that folder" in err and not (tmp_path / "d").exists()


def test_a_folder_that_train_wrote_is_its_model(cli, tmp_path):
    """``--model DIR`` (``train``'s output folder) reads ``DIR/model.pt``: the same episode."""
    residual = make_residual("icode", RESIDUALS.get("icode").Options(hidden=(4,)))
    (tmp_path / "m").mkdir()
    save_checkpoint(tmp_path / "m" / "model.pt", residual, VehicleParams(), "kinematic", {})
    runs = {}
    for name, model in (("file", tmp_path / "m" / "model.pt"), ("folder", tmp_path / "m")):
        args = ["--controller", "icode-mppi", "--model", model, "--duration", "0.5", "--out", tmp_path / name]
        code, _, err = cli("run", *args)
        assert code == 0, err
        runs[name] = json.loads((tmp_path / name / "metrics.json").read_text())["rmse_position"]
    assert runs["file"] == runs["folder"]


def test_a_time_input_recovers_a_purely_time_varying_drift_that_autonomous_icode_cannot():
    """The core of the study's finding, on synthetic data: δ(t) is not a function of the state."""
    rng = np.random.default_rng(3)
    n = 3000
    x = random_states(rng, n, speed=(0.5, 4.0), steer=0.4)
    u = rng.uniform(P.u_min, P.u_max, size=(n, 2))
    t = rng.uniform(0.0, 20.0, n)

    def f(s, a, tt):
        drift = np.zeros_like(s)
        drift[:, 0], drift[:, 1] = np.sin(0.5 * tt), np.cos(0.5 * tt)
        return bicycle_derivative(s, a, P.wheelbase) + drift

    data = Transitions(x, u, rk4_step(f, x, u, t, P.dt), t, np.full(n, RANDOM), np.arange(n), np.zeros(n, int))
    ratios = {}
    for kind in ("icode", "icode-time"):
        residual = make_residual(kind, ICODEOptions(hidden=(64, 64), features=("heading", "speed", "steer")))
        trainer = Trainer(P, TrainingConfig(lr=3e-3, epochs=100, patience=20), seed=0, progress=False)
        trainer.fit(residual, data)
        val = data.select(trainer.last_val_idx)
        model, nominal = learned_model(P, residual), PredictiveModel(P)
        with torch.no_grad():
            args = (
                torch.tensor(val.x, dtype=torch.float32),
                torch.tensor(val.u, dtype=torch.float32),
                torch.tensor(val.t, dtype=torch.float32),
            )
            e_l = val.x_next - model.step(*args).double().numpy()
            e_n = val.x_next - nominal.step(*args).double().numpy()
        ratios[kind] = np.linalg.norm(e_l) / np.linalg.norm(e_n)
    assert ratios["icode"] > 0.9  # a function of the state cannot represent δ(t)
    assert ratios["icode-time"] < 0.2


def test_input_sensitivity_sees_exactly_the_inputs_a_residual_is_given():
    from experiments.study.summarize import input_sensitivity

    rng = np.random.default_rng(0)
    states = rng.normal(size=(41, 5)) * [10.0, 10.0, 2.0, 2.0, 0.3]
    data = Transitions.from_trajectory(states, rng.normal(size=(40, 2)), np.arange(41) * 0.05, RANDOM, 0)
    full = input_sensitivity(fitted("icode").float(), data, (0.1, 0.5))
    pose = input_sensitivity(fitted("icode", features=("xy", "heading")).float(), data, (0.1, 0.5))
    assert min(full.values()) > 0.01
    assert pose["speed"] == 0.0 and pose["steer"] == 0.0 and pose["control"] > 0.01
