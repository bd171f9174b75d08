"""State for the controllers, observation for the policy: a wrong object pose given to the planner
changes what a policy observes, never the true state the cost and the controllers use."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_world

from wgps.controller import Controller
from wgps.cost import EEF
from wgps.sampling import sample


class _Recorder(Controller):
    """Zero torques; remembers the states it was given."""

    def __init__(self, observes: bool):
        self.observes = observes
        self.seen = []

    def act(self, x, t, noise=None, image=None):
        self.seen.append(x.copy())
        return np.zeros((x.shape[0], 7))


@pytest.fixture(scope="module")
def world():
    return make_world(2, "sim.horizon=4", "scene.object=cube")  # a cube's grasping posture turns with its yaw


def test_pose_error_moves_the_observed_target_not_the_true_one(world):
    cond = np.array([[0.0, 0.0, 0.0], [0.02, -0.01, 0.4]])
    x_true = world.reset(cond)
    assert not world.misled and np.array_equal(world.observation(x_true), x_true)
    assert world.observation(x_true) is x_true  # the state computed already is the observation
    np.testing.assert_array_equal(world.observation(), x_true)  # ...and without it, the state again
    error = np.array([[0.03, 0.0, 0.0], [0.0, 0.0, 0.0]])
    x = world.reset(cond, object_pose_error=error, yaw_error=np.array([0.0, 0.3]))
    assert world.misled
    np.testing.assert_array_equal(x, x_true)  # the true state does not depend on what the planner was told
    o = world.observation()
    np.testing.assert_array_equal(o[:, :14], x[:, :14])  # same joints
    shift = (o[:, EEF] - x[:, EEF]).reshape(2, 3, 3)
    # world 0: the believed target is 3 cm further along +x, so the gripper seems 3 cm short of it in x
    np.testing.assert_allclose(shift[0], np.tile([-0.03, 0.0, 0.0], (3, 1)), atol=1e-5)
    # world 1: a yaw error alone turns the believed posture (a cylinder's would not turn): the points
    # across the fingers move, their centre stays
    assert np.abs(shift[1]).max() > 0.005
    np.testing.assert_allclose(shift[1].mean(axis=0), 0.0, atol=1e-3)


def test_a_policy_acts_on_the_observation_a_controller_on_the_state(world):
    cond = np.zeros((2, 3))
    error = np.array([[0.02, 0.02, 0.0], [-0.02, 0.0, 0.0]])
    for observes in (True, False):
        ctrl = _Recorder(observes)
        s = sample(world, ctrl, cond, np.zeros(2, dtype=int), np.random.default_rng(0), object_pose_error=error)
        seen = np.stack(ctrl.seen, axis=1)  # [W, T, dX]
        assert s.obs is not None and not np.array_equal(s.obs, s.x)
        np.testing.assert_array_equal(seen, s.obs if observes else s.x)
        np.testing.assert_array_equal(s.observed(), s.obs)
    plain = sample(world, _Recorder(True), cond, np.zeros(2, dtype=int), np.random.default_rng(0))
    assert plain.obs is None and plain.observed() is plain.x  # no error: nothing extra is kept


def test_a_policy_keeps_the_feature_points_it_acted_on(world):
    """The learner reuses them for the policy's linearisation and a frozen S-step: they must be the very
    numbers its conv layers give on the samples' images in one large batch."""
    import torch

    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy

    torch.manual_seed(0)
    policy = GaussianPolicy(PolicyNet(world.cfg.camera.height))
    s = sample(world, policy, np.zeros((2, 3)), np.zeros(2, dtype=int), np.random.default_rng(0))
    assert s.obs_features.shape == (2, 4, 64) and s.obs_features.dtype == np.float32
    again = policy.features(s.obs_image.reshape(8, *s.obs_image.shape[2:])).numpy().reshape(2, 4, 64)
    np.testing.assert_array_equal(s.obs_features, again)
    assert (
        sample(world, _Recorder(True), np.zeros((2, 3)), np.zeros(2, dtype=int), np.random.default_rng(0)).obs_features
        is None
    )
