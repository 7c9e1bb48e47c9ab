"""The mismatch decomposition measured where the answer is known: on the kinematic plant whose only
mismatch is the clock δ(t) a state-only regressor removes (almost) nothing, and where the plant's
own steering gain is the mismatch it removes almost all of it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.regression import ResidualRegressor, features, rollout
from experiments.analysis.decomposition import decompose
from experiments.configuration.config import load_config
from mjx_vehicle.conventions import VehicleParams

PATHS = ("sine", "ellipse", "figure8")


def _at(path: str, scenario: str):
    """The kinematic plant's ``scenario`` on ``path`` at the quick preset (the study's own setting)."""
    cfg = load_config("quick", flags={"scenario": scenario}, plant="kinematic")
    return dataclasses.replace(cfg, path=dataclasses.replace(cfg.path, name=path, file=""))


@pytest.mark.parametrize("path", PATHS)
def test_at_the_study_s_own_setting_the_state_share_is_near_zero_for_the_clock_and_near_one_for_a_steering_gain(path):
    """At the study's own laps (``study.decomposition``: 3 fit, 1 test) and horizon: δ(t) at random
    phases and nothing else (``paper``) leaves a state-only regressor (almost) nothing, a steering gain
    of 0.6 without δ(t) (``steer``) almost all — the branches' start states carry no δ(t) of theirs."""
    fit, test = load_config("quick").study.decomposition
    clock_cfg = _at(path, "paper")
    clock = decompose(clock_cfg, clock_cfg.mppi.horizon, fit, test)
    assert clock["clock_share"] > 0.999 and clock["state_share"] <= 0.1, clock
    assert clock["replicas"] == 3 and len(clock["state_share_per_replica"]) == 3 and clock["state_share_std"] >= 0
    own_cfg = _at(path, "steer")
    own = decompose(own_cfg, own_cfg.mppi.horizon, fit, test)
    assert own["clock_share"] == 0.0 and own["state_share"] >= 0.8, own


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper", "steer"])
def test_mismatch_at_its_defaults_holds_the_known_answers_on_every_path(cli, tmp_path, scenario):
    """``mjx-vehicle mismatch`` at its defaults (6 fit laps, 2 test laps, every path, H = mppi.horizon)."""
    import json

    code, _, err = cli("mismatch", "--plant", "kinematic", "--scenario", scenario, "--out", tmp_path / "mm")
    assert code == 0, err
    decomposition = json.loads((tmp_path / "mm" / "mismatch.json").read_text())["decomposition"]
    assert set(PATHS) <= set(decomposition)
    for path in PATHS:
        d = decomposition[path]
        assert (d["fit_laps"], d["test_laps"]) == (6, 2)
        if scenario == "paper":
            assert d["clock_share"] > 0.999 and d["state_share"] <= 0.1, (path, d)
        else:
            assert d["clock_share"] == 0.0 and d["state_share"] >= 0.8, (path, d)


def test_the_regressor_sees_the_pose_only_where_the_plant_depends_on_it_and_rolls_out_batched_windows():
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(50, 5)), rng.normal(size=(50, 2))
    assert features(x, u, pose=False).shape == (50, 4) and features(x, u, pose=True).shape == (50, 8)
    p = VehicleParams()
    x[:, 3] = np.abs(x[:, 3]) + 1.0
    xn = rollout(x, np.zeros((50, 1, 2)), np.zeros(50), p)  # one bicycle step, unforced
    xn[:, 2] += 0.01  # a constant yaw residual, the same everywhere
    reg = ResidualRegressor(p, pose=False).fit(x, np.zeros((50, 2)), np.zeros(50), xn)
    np.testing.assert_allclose(reg.residual(x, np.zeros((50, 2)))[:, 2], 0.01, atol=1e-4)
    two = rollout(x, np.zeros((50, 2, 2)), np.zeros(50), p, regressor=reg)
    np.testing.assert_allclose(two[:, 2] - rollout(x, np.zeros((50, 2, 2)), np.zeros(50), p)[:, 2], 0.02, atol=2e-4)


@pytest.mark.parametrize("plant", ["kinematic", "mujoco-car"])
def test_a_branch_is_the_plant_itself_driven_by_the_branch_s_controls(plant):
    """The judged truth: a branch from the plant's state now (its copies where it has them, else a
    deep copy) ends exactly where the plant itself ends under the same controls, and leaves the
    plant where it was."""
    from experiments.analysis.decomposition import _Brancher
    from experiments.runner import build_world

    cfg = load_config("quick", plant=plant)
    world = build_world(cfg)
    car = world.plant
    car.reset(0, world.path.initial_state(cfg.vehicle.wheelbase))
    for _ in range(5):
        car.step(np.array([0.5, 0.2]))
    controls = np.random.default_rng(0).uniform(-1.0, 1.0, size=(8, 2))
    brancher = _Brancher(None, car, 8, 1, lambda i: controls, own=True)
    branch = brancher._drive(controls)
    assert (brancher.sim is None) == (plant == "kinematic")
    itself = np.array([car.step(u) for u in controls])
    np.testing.assert_allclose(branch, itself, rtol=0, atol=1e-12)


@pytest.mark.parametrize("plant", ["kinematic", "mujoco-car"])
def test_a_plant_placed_at_a_state_and_time_starts_there_and_the_kinematic_one_goes_on_exactly(plant):
    """What a branch world is driven from: :meth:`Plant.place` at another plant's state and time. The
    kinematic plant's state is all of it, so the placed one continues exactly as the plant does; the
    car starts at that state (its hidden state its own) and time."""
    from experiments.runner import build_world

    cfg = load_config("quick", plant=plant)
    world = build_world(cfg)
    car, other = world.plant, build_world(cfg).plant
    car.reset(0, world.path.initial_state(cfg.vehicle.wheelbase))
    for _ in range(7):
        state = car.step(np.array([0.5, 0.2]))
    start = other.place(state, car.time)
    assert other.time == car.time and car.offers("place")
    np.testing.assert_allclose(start, state, rtol=0, atol=1e-12 if plant == "kinematic" else 2e-2)
    if plant == "kinematic":
        u = np.array([-0.3, 0.4])
        np.testing.assert_allclose([other.step(u) for _ in range(5)], [car.step(u) for _ in range(5)], atol=1e-12)


def test_the_decomposition_is_deterministic_and_judges_every_start_in_each_replica():
    """Same config and seed, same numbers; each branch start is driven once per replica (a test world
    each time), and the pooled shares are those of every replica's branches together."""
    cfg = load_config(
        "quick",
        overrides=["collection.rand_episodes=1", "collection.rand_duration=1.0", "mppi.num_samples=64"],
        flags={"duration": 3.0},
        plant="kinematic",
    )
    first, again = decompose(cfg, 5, 1, 1), decompose(cfg, 5, 1, 1)
    assert first == again
    assert first["replicas"] == 3 and first["branches"] == 3 * first["windows"] > 0
    assert len(first["state_share_per_replica"]) == 3 and first["clock_share"] > 0.999
    own = decompose(cfg, 5, 1, 1, replicas=0)  # the test laps' own realisations, as before
    assert own["replicas"] == 0 and own["branches"] == own["windows"] and own["state_share_std"] is None


def test_at_several_seeds_each_is_its_own_decomposition_and_the_answer_pools_them():
    """``seeds`` = 2: seed k's shares are those of the decomposition at ``cfg.seed + k`` alone (its
    own D_rand, laps, regressor and worlds), the pooled answer judges both seeds' branches, and the
    conditions it drives are both seeds' (each seed's laps at conditions the other's never ran)."""
    from experiments.analysis.decomposition import decomposition_laps
    from experiments.configuration.conditions import condition_of

    cfg = load_config(
        "quick",
        overrides=["collection.rand_episodes=1", "collection.rand_duration=1.0", "mppi.num_samples=64"],
        flags={"duration": 3.0},
        plant="kinematic",
    )
    both = decompose(cfg, 5, 1, 1, seeds=2)
    alone = [decompose(dataclasses.replace(cfg, seed=cfg.seed + k), 5, 1, 1) for k in (0, 1)]
    assert both["seeds"] == 2 and both["branches"] == sum(a["branches"] for a in alone)
    assert both["state_share_per_seed"] == pytest.approx([a["state_share"] for a in alone], abs=1e-12)
    assert both["clock_share_per_seed"] == pytest.approx([a["clock_share"] for a in alone], abs=1e-12)
    assert both["state_share_seed_std"] == pytest.approx(np.std(both["state_share_per_seed"], ddof=1))
    assert len(both["state_share_per_replica"]) == 6 and (both["fit_laps"], both["test_laps"]) == (2, 2)
    assert "seeds" not in alone[0]  # one seed: the answer as before
    laps = decomposition_laps(cfg, 1, 1, seeds=2)
    one = [decomposition_laps(dataclasses.replace(cfg, seed=cfg.seed + k), 1, 1) for k in (0, 1)]
    for part, configs in laps.items():
        assert [condition_of(c).id for c in configs] == [condition_of(c).id for o in one for c in o[part]]
    fit = {condition_of(c).id for c in one[0]["fit laps"]} | {condition_of(c).id for c in one[1]["fit laps"]}
    assert len(fit) == 2


def test_mismatch_draws_the_decomposition_at_several_seeds_and_tabulates_each(cli, tmp_path):
    """``mjx-vehicle mismatch --decomposition-seeds 2``: the answer pools both seeds, and its table
    gives each seed's state share beside the replicas'."""
    import json

    code, _, err = cli("mismatch", "--plant", "kinematic", "--path", "sine", "--duration", "3", "--fit-laps", "1",
                       "--test-laps", "1", "--decomposition-seeds", "2", "--set", "mppi.num_samples=64",
                       "--set", "collection.rand_episodes=1", "--set", "collection.rand_duration=1.0",
                       "--out", tmp_path / "mm")  # fmt: skip
    assert code == 0, err
    d = json.loads((tmp_path / "mm" / "mismatch.json").read_text())["decomposition"]["sine"]
    assert d["seeds"] == 2 and (d["fit_laps"], d["test_laps"]) == (2, 2)
    per_seed = ", ".join(f"{v:.2f}" for v in d["state_share_per_seed"])
    assert f"per seed (2): {per_seed}" in (tmp_path / "mm" / "mismatch.md").read_text()
