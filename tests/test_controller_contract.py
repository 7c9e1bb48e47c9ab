"""One contract over every registered controller (dm_control style: the same test for every
registered task), on every plant it applies to: it resets, acts on the plant, returns controls
inside the bounds, fills ``StepInfo``, records its horizon when asked, and is deterministic per
seed (two controllers built alike act alike; ``reset`` replays the same controls)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from controllers.families.learned import residual_kind
from controllers.registry import CONTROLLERS
from controllers.residuals import make_residual
from experiments.configuration.config import load_config
from experiments.runner import build_controller, build_world
from experiments.study.plan import applies
from mjx_vehicle.episode import Controller, StepInfo

PLANTS_TRIED = ("kinematic", "mujoco-car")
STEPS = 6
SMALL = ["mppi.num_samples=32", "mppi.horizon=8", "residual.hidden=[8,8]", "controller.samples=8"]


def pairs() -> list[tuple[str, str]]:
    return [(c, p) for c in CONTROLLERS.names() for p in PLANTS_TRIED if applies(c, p)]


def build(controller: str, plant: str, seed: int):
    """A world on the figure-8 and the controller built for it, small enough for the default suite."""
    overrides = [f"controller.name={controller!r}", f"plant.name={plant!r}", "path.name='figure8'"]
    overrides += [o for o in SMALL if o != "controller.samples=8" or controller == "mujoco-mppi"]
    cfg = load_config("quick", overrides=overrides, plant=plant)
    cfg = dataclasses.replace(cfg, seed=seed)
    world = build_world(cfg)
    kind = residual_kind(controller)
    torch.manual_seed(seed)  # the untrained residual's weights, drawn alike for the same seed
    residual = make_residual(kind, cfg.residual.switch(kind).options) if kind else None
    if residual is not None:
        residual.eval()  # untrained weights: the contract does not ask for a good model
    return world, build_controller(controller, cfg, world, residual=residual)


def drive(world, controller: Controller, record: bool = False) -> tuple[np.ndarray, list[StepInfo]]:
    plant, path = world.plant, world.path
    state = plant.reset(0, path.initial_state(plant.params.wheelbase))
    controller.reset()
    controller.record_horizon = record
    controls, infos = [], []
    for _ in range(STEPS):
        u = np.asarray(controller.act(state, plant.time, path), dtype=float)
        controls.append(u)
        infos.append(controller.last_info)
        state = plant.step(u)
    return np.array(controls), infos


def test_every_controller_applies_to_some_plant():
    names = CONTROLLERS.names()
    assert {"mppi", "dob-mppi", "oracle-mppi", "mujoco-mppi", "icode-mppi", "icode-dob-mppi"} <= set(names)
    assert {c for c, _ in pairs()} == set(names)


@pytest.mark.parametrize(("controller", "plant"), pairs())
def test_the_controller_contract(controller, plant):
    world, ctrl = build(controller, plant, seed=3)
    assert isinstance(ctrl, Controller)
    controls, infos = drive(world, ctrl, record=True)
    vehicle = world.plant.params
    assert controls.shape == (STEPS, 2) and np.isfinite(controls).all()
    assert (controls >= vehicle.u_min - 1e-9).all() and (controls <= vehicle.u_max + 1e-9).all()
    for info in infos:
        assert isinstance(info, StepInfo)
        assert math.isfinite(info.time_ms) and info.time_ms >= 0
        if info.predicted_next is not None:
            assert np.shape(info.predicted_next) == (5,) and np.isfinite(info.predicted_next).all()
        if info.horizon is not None:
            assert info.horizon.ndim == 2 and info.horizon.shape[1] == 5
        for key, value in info.extras.items():
            assert np.isfinite(np.asarray(value, dtype=float)).all(), key
    if controller != "pure-pursuit":  # every sampling controller here predicts and reports its horizon
        assert all(i.predicted_next is not None and i.horizon is not None for i in infos)

    again, _ = drive(*build(controller, plant, seed=3))
    np.testing.assert_array_equal(again, controls)  # same config and seed → the same controls
    replay, _ = drive(world, ctrl)
    np.testing.assert_array_equal(replay, controls)  # reset forgets the episode and re-seeds


def test_a_plugin_factory_gets_a_task_with_the_plants_facts(monkeypatch):
    """A factory registered from outside gets ``(task, settings)``: the task carries the plant's own
    facts (``Plant.facts()``: the kinematic plant's steering gain, drag and δ(t); the MuJoCo car's
    default, not the bicycle, with its sensors and ground map), the cost and ``[mppi]``; the settings
    the seed and vehicle."""
    from controllers.cost import TrackingCost
    from controllers.task import Settings, Task
    from experiments.runner import build_controller
    from mjx_vehicle.facts import PlantFacts
    from mjx_vehicle.registry import Entry

    seen = []
    monkeypatch.setitem(
        CONTROLLERS._entries, "probe", Entry("probe", lambda task, settings: seen.append((task, settings)))
    )
    for plant, overrides in (("kinematic", ["plant.steer_gain=0.6", "plant.drag=0.05"]), ("mujoco-car", [])):
        cfg = load_config("quick", overrides=[f"plant.name={plant!r}", *overrides], plant=plant)
        world = build_world(cfg)
        build_controller("probe", cfg, world, seed=7)
        task, settings = seen[-1]
        assert isinstance(task, Task) and isinstance(settings, Settings) and isinstance(task.cost, TrackingCost)
        assert task.plant == world.plant.facts() and task.mppi is cfg.mppi and task.horizon == cfg.mppi.horizon
        assert (settings.seed, settings.vehicle) == (7, cfg.vehicle)
    kinematic, car = (t.plant for t, _ in seen)
    assert kinematic == PlantFacts(True, 0.6, 0.05, kinematic.disturbance) and kinematic.disturbance is not None
    assert dataclasses.replace(car, sensors=None, ground_map=None) == PlantFacts()  # not the bicycle
    assert set(car.sensors()) == {"grade", "bank", "yaw_rate", "lateral_velocity"} and callable(car.ground_map)
