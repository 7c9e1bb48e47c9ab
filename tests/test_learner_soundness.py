"""The learner cannot make the model worse than the bicycle where it is validated: a fresh residual
is exactly zero, β = 0 is the bicycle, a residual that only hurts on the held-out laps is not kept
(or is gated away), the sources weigh as configured, the body frame rotates with the car, and the
held-out laps are laps (and, under the transfer protocol, phases) that training never saw."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from controllers.checkpoint import load_checkpoint, save_checkpoint
from controllers.models import PredictiveModel, inference_model, learned_model
from controllers.residuals import RESIDUALS, Ensemble, make_residual
from controllers.residuals.inputs import resolve_inputs
from controllers.trainer import (
    RANDOM,
    TASK,
    Trainer,
    TrainingConfig,
    Transitions,
    fit_gate,
    horizon_report,
    source_weights,
    window_starts,
)
from experiments.configuration.config import load_config
from experiments.learning.collect import RAND, ROUNDING, rand_worlds, training_laps, training_seed, world_for
from experiments.learning.collection import PROTOCOLS, protocol_of
from experiments.runner import build_controller, build_world
from mjx_vehicle.bicycle import bicycle_derivative
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError
from mjx_vehicle.integrators import rk4_step
from tests.problems import affine_truth, random_states

P = VehicleParams()


def laps(n: int, length: int, seed: int, residual, source: int = RANDOM, first: int = 0) -> Transitions:
    """``n`` trajectories of ``length`` steps of ẋ = f_nom + residual under smooth random controls."""
    rng = np.random.default_rng(seed)
    parts = []
    for e in range(n):
        x = random_states(rng, 1, speed=(2.0, 4.0), steer=0.2)
        states, controls = [x[0]], []
        u = np.zeros(2)
        for _ in range(length):
            u = np.clip(0.8 * u + 0.2 * rng.uniform(P.u_min, P.u_max), P.u_min, P.u_max)
            x = rk4_step(lambda s, a, t: bicycle_derivative(s, a, P.wheelbase) + residual(s, a), x, u[None], 0.0, P.dt)
            states.append(x[0])
            controls.append(u.copy())
        t = np.arange(length + 1) * P.dt
        parts.append(Transitions.from_trajectory(np.array(states), np.array(controls), t, source, first + e))
    return Transitions.concat(parts)


@pytest.mark.parametrize("members", [1, 3])
@pytest.mark.parametrize("inputs", ["pose", "body"])
@pytest.mark.parametrize("kind", RESIDUALS.names())
def test_a_fresh_residual_predicts_exactly_the_bicycle(kind, inputs, members):
    r = make_residual(kind, RESIDUALS.get(kind).Options(hidden=(16, 16), inputs=inputs, members=members))
    x = torch.as_tensor(random_states(np.random.default_rng(0), 64), dtype=torch.float32)
    u = torch.rand(64, 2) * 4 - 2
    r.fit_normalisation(x, u, torch.randn(64, 5))
    torch.manual_seed(0)
    r.reset_parameters()
    nominal = PredictiveModel(P)
    # held over the step (as trained and rolled out): exactly the bicycle's step, the same RK4
    torch.testing.assert_close(inference_model(P, r, "step").step(x, u, 0.0), nominal.step(x, u, 0.0), atol=0, rtol=0)
    # at every stage (the generic RK4 of f_nom + 0): the bicycle's written-out RK4 to rounding
    stage = inference_model(P, r, "stage").step(x, u, 0.0)
    torch.testing.assert_close(stage, nominal.step(x, u, 0.0), atol=1e-6, rtol=1e-6)
    assert any(p.abs().sum() > 0 for p in r.parameters())  # the hidden layers are not zero: it can learn


def test_beta_zero_gives_the_nominal_rollout_and_beta_scales_the_residual():
    cls = RESIDUALS.get("icode")
    r = cls(cls.Options(hidden=(16, 16), inputs="pose")).double()
    torch.manual_seed(1)
    for p in r.parameters():
        torch.nn.init.normal_(p, std=0.3)  # a residual that is far from zero
    x = torch.as_tensor(random_states(np.random.default_rng(1), 32))
    v = torch.rand(10, 32, 2, dtype=torch.float64) * 2 - 1
    model, nominal = learned_model(P, r), PredictiveModel(P)
    assert (model.step(x, v[0], 0.0) - nominal.step(x, v[0], 0.0)).abs().max() > 1e-3
    with torch.no_grad():
        r.gate.zero_()
    for a, b in zip(model.rollout(x, v, 0.0), nominal.rollout(x, v, 0.0), strict=True):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=1e-12)  # the generic RK4 per stage, to rounding
    held = learned_model(P, r, "step")
    for a, b in zip(held.rollout(x, v, 0.0), nominal.rollout(x, v, 0.0), strict=True):
        torch.testing.assert_close(a, b, atol=0, rtol=0)  # held over the step: the bicycle's own RK4
    with torch.no_grad():
        r.gate.copy_(torch.tensor([0.5, 0.0, 1.0, 0.0, 0.0]))
    full = r(x, v[0])
    torch.testing.assert_close(model.residual_term(x, v[0], 0.0), full * r.gate)


def test_a_body_frame_residual_turns_with_the_car():
    cls = RESIDUALS.get("icode")
    r = cls(cls.Options(hidden=(16, 16), inputs="body")).double()
    torch.manual_seed(2)
    for p in r.parameters():
        torch.nn.init.normal_(p, std=0.3)
    model = learned_model(P, r)
    x = torch.as_tensor(random_states(np.random.default_rng(2), 16))
    u = torch.rand(16, 2, dtype=torch.float64)
    turned = x.clone()
    turned[:, :2] += torch.tensor([5.0, -3.0], dtype=torch.float64)  # moved: the same answer
    turned[:, 2] += 0.7  # turned by 0.7 rad: the world-frame x, y answer turns by 0.7 rad
    a, b = model.residual_term(x, u, 0.0), model.residual_term(turned, u, 0.0)
    c, s = math.cos(0.7), math.sin(0.7)
    torch.testing.assert_close(b[:, 0], c * a[:, 0] - s * a[:, 1])
    torch.testing.assert_close(b[:, 1], s * a[:, 0] + c * a[:, 1])
    torch.testing.assert_close(b[:, 2:], a[:, 2:])


def test_inputs_auto_follow_the_written_rule():
    opts = RESIDUALS.get("icode").Options()
    assert resolve_inputs(opts, draws_phases=True, pose_invariant=True).inputs == "body"
    assert resolve_inputs(opts, draws_phases=True, pose_invariant=False).inputs == "pose"
    paper = resolve_inputs(opts, draws_phases=False, pose_invariant=True)
    assert paper.inputs == "pose" and paper.features == ("xy", "heading")
    assert resolve_inputs(dataclasses.replace(opts, inputs="pose"), True, True).inputs == "pose"
    with pytest.raises(UsageError, match="residual.inputs"):
        dataclasses.replace(opts, inputs="world")


def test_the_sources_weigh_as_configured():
    data = Transitions.concat([laps(5, 40, 0, affine_truth), laps(1, 30, 1, affine_truth, TASK)])
    idx = np.arange(len(data))
    for w in (0.25, 1.0, 4.0):
        weights = source_weights(data, idx, TrainingConfig(task_weight=w))
        rand, task = weights[data.source == RANDOM].sum(), weights[data.source == TASK].sum()
        assert task / rand == pytest.approx(w)  # whatever the sizes: 200 D_rand rows, 30 D_task rows
        pooled = source_weights(data, idx, TrainingConfig(task_weight=w, normalise="pooled"))
        assert pooled[data.source == TASK].sum() / pooled[data.source == RANDOM].sum() == pytest.approx(w * 30 / 200)
    assert (source_weights(data, idx[:10], TrainingConfig())[10:] == 0).all()  # rows outside idx: no weight
    with pytest.raises(UsageError, match="training.normalise"):
        TrainingConfig(normalise="global")


def test_a_residual_that_hurts_on_the_held_out_laps_is_not_kept():
    """Training data from one residual, held-out laps from its opposite: every epoch makes the
    held-out H-step error worse, so the zero residual — the bicycle — is what is kept."""
    train = laps(6, 60, 3, affine_truth)
    holdout = laps(2, 60, 4, lambda x, u: -affine_truth(x, u), TASK, first=20_000)
    r = RESIDUALS.get("icode")(RESIDUALS.get("icode").Options(hidden=(16, 16), inputs="pose"))
    cfg = TrainingConfig(lr=3e-3, epochs=8, patience=8)
    history = Trainer(P, cfg, seed=0, progress=False, horizon=10).fit(r, train, holdout)
    assert history["kept_bicycle"] and history["best_val_loss"] == 1.0
    rep = horizon_report(learned_model(P, r, TrainingConfig().hold), PredictiveModel(P), holdout, 10)
    assert rep["learned"] == rep["nominal"] and rep["windows"] == 2 * 51


def test_an_ensemble_trains_each_member_on_its_own_loss_and_predicts_their_mean(tmp_path):
    """Three ICODEs from three starts, one loss each: after training they differ (their spread is
    not zero but small beside what they learned), the model is their mean — in the fused inference
    too — and a checkpoint gives back the same ensemble."""
    train, holdout = laps(6, 60, 3, affine_truth), laps(2, 60, 4, affine_truth, TASK, first=20_000)
    cls = RESIDUALS.get("icode")
    r = make_residual("icode", cls.Options(hidden=(16, 16), inputs="pose", members=3))
    assert isinstance(r, Ensemble) and len(r.members) == 3 and r.kind == "icode"
    history = Trainer(P, TrainingConfig(lr=1e-2, epochs=40, patience=40, gate=False), seed=0, progress=False,
                      horizon=10).fit(r, train, holdout)  # fmt: skip
    assert not history["kept_bicycle"] and history["best_val_loss"] < 0.5
    x, u = torch.as_tensor(holdout.x, dtype=torch.float32), torch.as_tensor(holdout.u, dtype=torch.float32)
    with torch.no_grad():
        outs = r.member_outputs(x, u)
        mean, spread = r(x, u), r.spread(x, u)
        torch.testing.assert_close(mean, outs.mean(0))
        assert 0 < float(spread[:, :3].pow(2).mean()) < 0.1 * float(mean[:, :3].pow(2).mean())
        torch.testing.assert_close(r.inference()(x, u), mean, atol=1e-5, rtol=1e-4)
    save_checkpoint(tmp_path / "model.pt", r, P, "kinematic", {})
    back, header = load_checkpoint(tmp_path / "model.pt", P, "icode")
    assert isinstance(back, Ensemble) and header["members"] == 3
    with torch.no_grad():
        torch.testing.assert_close(back(x, u), mean, atol=0, rtol=0)


def test_the_gate_scales_away_what_does_not_help_and_never_ends_worse_than_the_bicycle():
    """The held-out laps carry the truth's x, y residual but not its yaw and speed parts: a model of
    the whole truth is helped by β = 1 in x, y and hurt elsewhere."""

    def xy_only(x, u):
        out = affine_truth(x, u)
        out[:, 2:] = 0.0
        return out

    holdout = laps(2, 60, 5, xy_only, TASK)
    r = RESIDUALS.get("node")(RESIDUALS.get("node").Options(hidden=(8,), inputs="pose")).double()
    model = learned_model(P, r)
    # the residual's forward replaced by the truth: a perfect model of all of affine_truth
    r.forward = lambda x, u: torch.as_tensor(affine_truth(x.numpy(), u.numpy()))
    starts = window_starts(holdout, np.arange(len(holdout)), 10)
    before = horizon_report(model, PredictiveModel(P), holdout, 10)
    beta = fit_gate(model, holdout, starts, 10)
    after = horizon_report(model, PredictiveModel(P), holdout, 10)
    assert beta[0] == 1.0 and beta[1] == 1.0 and beta[3] == 0.0  # the speed part only hurts here
    assert after["learned"] < before["learned"] and after["learned"] < after["nominal"]


def _nearest(phases: np.ndarray, others: np.ndarray) -> float:
    """The smallest distance (rad, each component on the circle, the largest of the three) between
    a phase vector of ``phases [n, 3]`` and one of ``others [m, 3]``."""
    d = np.abs(phases[:, None, :] - others[None, :, :]) % (2 * math.pi)
    return float(np.minimum(d, 2 * math.pi - d).max(-1).min())


def test_training_seeds_and_phases_are_never_an_evaluation_s_and_held_out_laps_are_not_training_laps():
    """Every episode `train` drives (D_rand, every round's D_task and held-out laps, the acceptance
    laps: :func:`training_laps`) has a seed of its own ≥ 10⁶ and, under the transfer protocol, a
    phase of δ(t) at least 0.01 rad (in some component) from every evaluation seed's; the same
    measure finds the paper protocol's laps at its one phase (distance 0), so it can fail."""
    cfg = load_config("quick", overrides=["path.name='ellipse'", "collection.val_laps=2", "collection.accept_laps=3"])
    laps = training_laps(cfg)
    rounds = cfg.collection.rounds
    assert [len(laps[k]) for k in ("D_rand", "D_task", "held-out", "acceptance")] == [20, rounds, 2 * (rounds + 1), 3]
    configs = [c for part in laps.values() for c in part]
    seeds = [c.seed for c in configs]
    assert len(set(seeds)) == len(seeds) and min(seeds) >= 1_000_000
    phases = np.array([c.disturbance.realize(c.seed).phase for c in configs])
    evaluation = np.array([dataclasses.replace(cfg.disturbance, random_phase=True).realize(s).phase for s in range(10)])
    assert _nearest(phases, phases[:1]) == 0.0 and _nearest(phases[1:], phases[:1]) > 0.01  # each its own
    assert _nearest(phases, evaluation) > 0.01
    paper = dataclasses.replace(cfg, collection=dataclasses.replace(cfg.collection, protocol="paper"))
    paper_laps = [c for part in training_laps(paper).values() for c in part]
    paper_phases = np.array([c.disturbance.realize(c.seed).phase for c in paper_laps])
    assert _nearest(paper_phases, np.array([cfg.disturbance.realize(0).phase])) == 0.0
    assert np.ptp(paper_phases, axis=0).max() == 0.0  # one realisation
    assert [world_for(cfg, s).disturbance.phase for s in seeds[:3]] == [tuple(p) for p in phases[:3]]
    with pytest.raises(UsageError, match="evaluation seeds must be <"):
        load_config("quick", overrides=["study.seeds=[1000000]"])


def test_the_protocol_is_told_apart_in_one_place_and_its_d_rand_worlds_follow_it():
    assert [protocol_of(p).draws_conditions for p in PROTOCOLS] == [True, False]  # transfer, paper
    with pytest.raises(UsageError, match="collection.protocol must be one of transfer, paper"):
        load_config("quick", overrides=["collection.protocol='fixed'"])
    cfg = load_config("quick", overrides=["path.name='ellipse'"])
    world = build_world(cfg)
    seed = training_seed(0, RAND)
    assert rand_worlds(cfg, world)(seed).disturbance.phase == world_for(cfg, seed).disturbance.phase
    paper = dataclasses.replace(cfg, collection=dataclasses.replace(cfg.collection, protocol="paper"))
    assert rand_worlds(paper, world)(seed) is world  # the paper's D_rand: the config's own world, built once


def test_the_acceptance_test_scales_away_a_residual_that_tracks_worse_than_nominal_mppi():
    """A residual that pushes the model's car sideways at 2 m/s makes its MPPI track worse than
    nominal MPPI on the acceptance lap: β is halved twice, then set to 0 (the bicycle). (The guard,
    off here, would otherwise fall back to the nominal model within a second.)"""
    from experiments.learning.collect import accept

    cfg = load_config(
        "quick",
        overrides=[
            "duration=3.0",
            "mppi.num_samples=64",
            "mppi.horizon=10",
            "path.name='sine'",
            "guard.enabled=false",
            "disturbance.enabled=false",
        ],
    )
    cls = RESIDUALS.get("icode")
    r = cls(cls.Options(hidden=(8, 8), inputs="pose"))
    r.reset_parameters()
    with torch.no_grad():
        r.f_net[-1].bias.copy_(torch.tensor([0.0, 2.0, 0.0, 0.0, 0.0]))  # ẏ_res = 2 m/s, everywhere
    report = accept(cfg, r)
    assert [t["scale"] for t in report["tries"]] == [1.0, 0.5, 0.25, 0.0]
    assert all(t["rmse_position"] > report["nominal"]["rmse_position"] for t in report["tries"][:3])
    assert report["gate"] == [0.0] * 5 and float(r.gate.abs().sum()) == 0.0
    r.reset_parameters()  # the zero residual is nominal MPPI itself (to rounding): accepted as it is
    (kept,) = accept(cfg, r)["tries"]
    assert kept["scale"] == 1.0 and kept["failed"] == 0
    assert kept["rmse_position"] == pytest.approx(report["nominal"]["rmse_position"], rel=ROUNDING)


def _observed_acceptance():
    """A short, δ-free sine lap with ``collection.accept_observed`` and a zero ICODE residual (the
    guard off): the acceptance tests' set-up."""
    cfg = load_config(
        "quick",
        overrides=["duration=3.0", "mppi.num_samples=64", "mppi.horizon=10", "path.name='sine'",
                   "guard.enabled=false", "disturbance.enabled=false", "collection.accept_observed=true"],
    )  # fmt: skip
    cls = RESIDUALS.get("icode")
    r = cls(cls.Options(hidden=(8, 8), inputs="pose"))
    r.reset_parameters()
    return cfg, r


def test_the_observer_s_acceptance_makes_icode_dob_mppi_the_observer_where_it_tracks_worse(tmp_path):
    """``collection.accept_observed``: the same halving rule, ICODE + observer against ``dob-mppi``
    on the acceptance lap, sets the residual's ``observer_scale``; at 0, ``icode-dob-mppi`` drives
    exactly as ``dob-mppi`` does (while ``icode-mppi`` keeps β), and a checkpoint keeps the scale."""
    from experiments.learning.collect import _halving, accept, closed_loop_laps

    cfg, r = _observed_acceptance()
    report = accept(cfg, r)  # the zero residual: nominal MPPI itself, so β is kept; then the observer's test
    assert report["gate"] == [1.0] * 5 and report["observed"]["against"] == "dob-mppi"
    assert report["observed"]["scale"] in (1.0, 0.0) and report["observed"]["tries"][0]["scale"] == 1.0
    assert report["adapted"]["nominal"] == report["observed"]["nominal"]  # dob-mppi's laps, driven once for both
    r.gate.zero_()  # β = 0: ICODE + observer is dob-mppi already, not tested again
    assert "observed" not in accept(cfg, r)
    r.reset_parameters()
    with torch.no_grad():
        r.f_net[-1].bias.copy_(torch.tensor([0.0, 2.0, 0.0, 0.0, 0.0]))  # ẏ_res = 2 m/s, everywhere
    pair = ("icode-dob-mppi", "dob-mppi")
    halved = _halving(cfg, r, r.observer_scale, pair, scales=(1.0,))  # as accept() tests the observer: 1 or 0
    assert [t["scale"] for t in halved["tries"]] == [1.0, 0.0] and float(r.observer_scale) == 0.0
    assert float(r.gate.min()) == 1.0  # icode-mppi's β untouched
    observed, observer = (closed_loop_laps(cfg, m, 700, 1, 0, pair)[0]["rmse_position"] for m in (r, None))
    assert observed == observer == halved["nominal"]["rmse_position"]
    vehicle = load_config("quick").vehicle
    save_checkpoint(tmp_path / "model.pt", r, vehicle, "kinematic", {})
    assert float(load_checkpoint(tmp_path / "model.pt", vehicle)[0].observer_scale) == 0.0


def test_icode_hdob_mppi_rides_on_the_harmonic_observer_and_is_it_where_its_model_is_scaled_away():
    """``KIND-hdob-mppi``: the residual under ``hdob-mppi``'s harmonic observer. With a residual
    that predicts a drift (ẏ_res = 2 m/s) it drives its own lap, unlike ``hdob-mppi``; with the
    residual's ``observer_scale`` at 0 it drives exactly as ``hdob-mppi`` does."""
    from experiments.learning.collect import closed_loop_laps

    cfg, r = _observed_acceptance()
    cfg = dataclasses.replace(cfg, disturbance=dataclasses.replace(cfg.disturbance, enabled=True))
    with torch.no_grad():
        r.f_net[-1].bias.copy_(torch.tensor([0.0, 2.0, 0.0, 0.0, 0.0]))
    pair = ("icode-hdob-mppi", "hdob-mppi")
    learned, harmonic = (closed_loop_laps(cfg, m, 700, 1, 0, pair)[0]["rmse_position"] for m in (r, None))
    dob = closed_loop_laps(cfg, None, 700, 1, 0, ("icode-dob-mppi", "dob-mppi"))[0]["rmse_position"]
    assert learned != harmonic and harmonic != dob  # the model is used, and the observer is the harmonic one
    r.observer_scale.fill_(0.0)
    assert closed_loop_laps(cfg, r, 700, 1, 0, pair)[0]["rmse_position"] == harmonic


def test_the_head_s_acceptance_makes_icode_adapt_mppi_the_observer_where_it_tracks_worse(tmp_path):
    """``collection.accept_observed`` tests the online head too: ``icode-adapt-mppi`` against
    ``dob-mppi`` on the acceptance lap sets the residual's ``adapt_scale`` (1 or 0, β untouched);
    at 0, ``icode-adapt-mppi`` drives exactly as ``dob-mppi`` does, and a checkpoint keeps it."""
    from controllers.observers import DisturbanceObserverMPPI
    from experiments.learning.collect import _halving, accept, closed_loop_laps

    cfg, r = _observed_acceptance()
    r.gate.zero_()  # β = 0: the observer's test is skipped (it is dob-mppi); the head's is not
    report = accept(cfg, r)
    assert "observed" not in report and report["adapted"]["against"] == "dob-mppi"
    assert report["adapted"]["tries"][0]["scale"] == 1.0 and report["adapted"]["scale"] in (1.0, 0.0)
    r.reset_parameters()
    with torch.no_grad():
        r.f_net[-1].bias.copy_(torch.tensor([0.0, 2.0, 0.0, 0.0, 0.0]))  # ẏ_res = 2 m/s, everywhere
    pair = ("icode-adapt-mppi", "dob-mppi")
    halved = _halving(cfg, r, r.adapt_scale, pair, scales=(1.0,))
    assert [t["scale"] for t in halved["tries"]] == [1.0, 0.0] and float(r.adapt_scale) == 0.0
    assert float(r.gate.min()) == 1.0 and float(r.observer_scale) == 1.0  # the other controllers' settings kept
    world = build_world(cfg)
    assert isinstance(build_controller("icode-adapt-mppi", cfg, world, seed=0, residual=r), DisturbanceObserverMPPI)
    adapted, observer = (closed_loop_laps(cfg, m, 700, 1, 0, pair)[0]["rmse_position"] for m in (r, None))
    assert adapted == observer == halved["nominal"]["rmse_position"]
    vehicle = load_config("quick").vehicle
    save_checkpoint(tmp_path / "model.pt", r, vehicle, "kinematic", {})
    assert float(load_checkpoint(tmp_path / "model.pt", vehicle)[0].adapt_scale) == 0.0


def test_the_learner_sweep_tabulates_its_lines_and_refuses_a_nameless_variant(tmp_path, capsys):
    import json

    from experiments.cli import main as cli_main

    def main(argv):
        return cli_main(["learner-sweep", *argv])

    line = {
        "variant": "base", "settings": [], "plant": "kinematic",
        "test": {"ratio": 0.8}, "test_ungated": {"ratio": 0.9}, "held_out": {"ratio": 0.7},
        "closed_loop": {"ratio": 1.2, "failed": [False, True], "fallback": [0.25, 0.5]},
        "gate": [1.0, 0.5, 0.0, 1.0, 1.0], "epochs": [20, 30],
    }  # fmt: skip
    (tmp_path / "a.jsonl").write_text(json.dumps(line) + "\n")
    assert main(["--table", str(tmp_path / "a.jsonl")]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    assert (
        row
        == "| kinematic | base | defaults | 0.800 / 0.900 | 0.700 | 1.200 (1/2) | 25%, 50% | 1, 0.5, 0, 1, 1 | 20, 30 |"
    )
    assert main([":training.lr=1"]) == 2 and "NAME:section.key=value" in capsys.readouterr().err
