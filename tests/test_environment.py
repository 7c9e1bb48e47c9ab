"""Every plant as a dm_env environment: dm_env's own conformance checks, and the specs against
real steps."""

import numpy as np
import pytest
from absl.testing import absltest
from dm_env import StepType, test_utils

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.environment import load
from mjx_vehicle.paths import PATHS
from mjx_vehicle.plants import PLANTS

P = VehicleParams()


class KinematicConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return load("kinematic", "sine", duration=1.0)

    def make_action_sequence(self):
        rng = np.random.default_rng(0)
        for _ in range(45):  # past the 20-step episode: LAST, then a new FIRST
            yield rng.uniform(P.u_min, P.u_max)


class MujocoCarConformance(KinematicConformance):
    def make_object_under_test(self):
        return load("mujoco-car", "figure8", duration=1.0)


@pytest.mark.parametrize("plant", PLANTS.names())
def test_specs_match_real_steps_and_the_episode_ends_on_time(plant):
    env = load(plant, "ellipse", duration=1.0, preview=5, disturbance=Disturbance(enabled=False))
    action = env.action_spec()
    np.testing.assert_array_equal(action.minimum, P.u_min)
    np.testing.assert_array_equal(action.maximum, P.u_max)
    step = env.reset()
    assert step.first()
    path = PATHS.get("ellipse")()
    steps = [step]
    while not step.last():
        step = env.step(np.array([0.0, 0.0]))
        steps.append(step)
        for key, spec in env.observation_spec().items():
            spec.validate(step.observation[key])
        assert 0.0 <= step.reward <= 1.0
    assert len(steps) == 21 and step.step_type == StepType.LAST and step.discount == 1.0
    t = steps[5].observation["time"]
    np.testing.assert_allclose(steps[5].observation["reference"], path.sample(t + 0.05 * np.arange(1, 6)))
    error = steps[5].observation["state"][:3] - path.sample(np.array([t]))[0, :3]
    np.testing.assert_allclose(steps[5].observation["tracking_error"], error, atol=1e-12)
    assert steps[1].reward > 0.9  # starts on the path


def test_leaving_the_path_terminates_with_discount_zero():
    env = load("kinematic", "sine", duration=30.0, max_deviation=2.0, disturbance=Disturbance(enabled=False))
    step = env.reset()
    while not step.last():
        step = env.step(np.array([0.0, 0.1]))  # steering creeps left: the car curls away from the sine
    assert step.discount == 0.0 and step.observation["time"] < 30.0
    assert env.step(np.zeros(2)).first()  # the next step starts a new episode
