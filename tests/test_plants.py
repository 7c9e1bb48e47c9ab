"""Contract tests over every registered plant, and the kinematic plant against analytic answers."""

import math

import numpy as np
import pytest

from experiments.configuration.config import load_config
from mjx_vehicle.bicycle import bicycle_step
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS, Plant, PlantConfig
from mjx_vehicle.plants.kinematic import KinematicPlant

P = VehicleParams()


@pytest.mark.parametrize("name", PLANTS.names())
def test_plant_contract(name):
    plant = PLANTS.get(name)(P, Disturbance(), PlantConfig(name=name).options)
    x0 = np.array([1.0, 2.0, 0.3, 2.0, 0.05])
    x = plant.reset(0, x0)
    assert x.shape == (5,) and plant.time == 0.0
    np.testing.assert_allclose(x[:2], x0[:2], atol=0.05)
    traj = [x]
    for _ in range(40):
        traj.append(plant.step(np.array([0.2, 0.1])))
    traj = np.array(traj)
    assert np.isfinite(traj).all()
    assert plant.time == pytest.approx(40 * P.dt)
    assert np.all(np.abs(traj[:, 4]) <= P.delta_max + 1e-9)
    # same seed, same trajectory
    again = [plant.reset(0, x0)] + [plant.step(np.array([0.2, 0.1])) for _ in range(40)]
    np.testing.assert_array_equal(np.array(again), traj)


def test_undisturbed_kinematic_plant_is_the_nominal_model():
    plant = KinematicPlant(P, Disturbance(enabled=False))
    x = plant.reset(0, np.array([0.0, 0.0, 0.0, 3.0, 0.1]))
    rng = np.random.default_rng(0)
    for _ in range(50):
        u = rng.normal(size=2)
        x_next = plant.step(u)
        np.testing.assert_allclose(x_next, bicycle_step(x, u, P), atol=1e-12)
        x = x_next


def test_disturbance_drift_integrates_to_its_analytic_displacement():
    # At rest with zero steering the bicycle does not move; only δ(t) does: Δx = A(1 − cos ωT)/ω.
    d = Disturbance(amplitude=(0.8, 0.6, 0.2), omega=(0.5, 0.4, 0.3))
    plant = KinematicPlant(P, d)
    plant.reset(0, np.zeros(5))
    for _ in range(200):
        x = plant.step(np.zeros(2))
    T = 200 * P.dt
    np.testing.assert_allclose(
        x[:3],
        [0.8 * (1 - math.cos(0.5 * T)) / 0.5, 0.6 * math.sin(0.4 * T) / 0.4, 0.2 * (1 - math.cos(0.3 * T)) / 0.3],
        atol=1e-7,
    )


def test_kinematic_plant_refuses_force_mode_and_another_plants_options():
    with pytest.raises(UsageError, match="velocity"):
        KinematicPlant(P, Disturbance(mode="force"))
    with pytest.raises(UsageError, match="unknown config key plant.xml for plant kinematic .its keys: drag"):
        load_config("quick", overrides=["plant.xml='car.xml'"])
    with pytest.raises(UsageError, match="unknown config key plant.drag for plant mujoco-car"):
        load_config("quick", overrides=["plant.name='mujoco-car'", "plant.drag=0.1"])


@pytest.mark.parametrize("name", PLANTS.names())
def test_every_plant_declares_its_options_and_the_optional_surface(name):
    entry = PLANTS.entry(name)
    assert issubclass(entry.factory, Plant) and entry.doc
    plant = entry.factory(P, Disturbance(enabled=False), PlantConfig(name=name).options)
    plant.reset(0, np.zeros(5))
    assert isinstance(plant.record(), dict)
    assert plant.renderable is None or len(plant.renderable) == 2


def test_the_oracle_model_is_the_kinematic_plant_with_its_own_errors_and_delta():
    """oracle-mppi's model steps exactly as the plant does: δ(t), the steering gain and the drag."""
    import torch

    from controllers.models import OracleModel
    from experiments.runner import build_world, controller_task
    from mjx_vehicle.facts import PlantFacts

    cfg = load_config("quick", overrides=["plant.steer_gain=0.6", "plant.drag=0.05"])
    world = build_world(cfg)
    facts = controller_task(cfg, world).plant
    assert facts == PlantFacts(bicycle=True, steer_gain=0.6, drag=0.05, disturbance=world.disturbance)
    oracle, nominal = (
        OracleModel(cfg.vehicle, facts.disturbance, facts.steer_gain, facts.drag),
        OracleModel(cfg.vehicle, world.disturbance),
    )
    x = world.plant.reset(0, np.array([0.0, 0.0, 0.3, 4.0, 0.2]))
    rng = np.random.default_rng(1)
    for _ in range(30):
        u, t = rng.uniform(-1, 1, size=2) * [1.5, 0.3], world.plant.time
        ours = oracle.step(torch.tensor(x[None]), torch.tensor(u[None]), t)[0].numpy()
        plain = nominal.step(torch.tensor(x[None]), torch.tensor(u[None]), t)[0].numpy()
        x = world.plant.step(u)
        np.testing.assert_allclose(ours, x, atol=1e-9)
        assert np.abs(plain - x).max() > 1e-4  # the errors matter: δ(t) alone is not the plant
