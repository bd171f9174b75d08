"""The refinement through the differentiable episode (wgps.refine): its gradient against central finite
differences of the same loss on Newton's episode, the truncated windows, and a training that refines and
resumes exactly."""

from __future__ import annotations

import csv
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import make_world, tiny_mdgps

from wgps.config import PROJECT_ROOT
from wgps.controller import Controller
from wgps.cost import GraspCost
from wgps.policy.networks import PolicyNet
from wgps.refine import Refinement, flat_parameters, gradient_spread, policy_gradients, sample_losses
from wgps.samples import Samples

T = 10


class FixedFeatures(Controller):
    """The policy's mean action on given feature points [W, T, 64] (the refinement's loss holds them fixed)
    plus its noise."""

    needs_image = False
    observes = True

    def __init__(self, net: PolicyNet, features: torch.Tensor, var: np.ndarray):
        self.net, self.feats, self.var, self.t = net, features, var, 0

    @property
    def horizon(self) -> int:
        return self.feats.shape[1]

    def act(self, x, t, noise=None, image=None):
        self.t = t
        with torch.no_grad():
            u = self.net.forward_features(self.feats[:, t], torch.as_tensor(x, dtype=torch.float32)).double().numpy()
        return u if noise is None else u + noise * np.sqrt(self.var)

    def last_features(self):
        return self.feats[:, self.t].numpy()


def _nets(x0: np.ndarray) -> tuple[PolicyNet, PolicyNet]:
    """A policy net normalised around the initial state, and a reference 0.05 away in every head weight."""
    torch.manual_seed(0)
    net = PolicyNet(31)
    net.obs_mean.copy_(torch.as_tensor(x0.mean(axis=0), dtype=torch.float32))
    net.obs_std.fill_(0.3)
    reference = PolicyNet(31)
    reference.load_state_dict(net.state_dict())
    with torch.no_grad():
        for p in reference.head_parameters():
            p.add_(0.05 * torch.randn_like(p))
    return net, reference


def _set(net: PolicyNet, theta: torch.Tensor) -> None:
    i = 0
    with torch.no_grad():
        for p in net.head_parameters():
            p.copy_(theta[i : i + p.numel()].reshape(p.shape))
            i += p.numel()


def test_gradient_matches_central_differences_of_the_episode(one_torch_thread):
    """On a 10-step episode of two worlds in free motion (noise held fixed), the gradient along itself and
    along two directions of the output layer agrees with central differences of the loss on Newton's
    episode within 1%; without the step's Jacobians (the policy's own terms alone) it does not."""
    from wgps.dynamics.analytic import StepLinearizer
    from wgps.refine import step_jacobians
    from wgps.sampling import sample

    world = make_world(2, f"sim.horizon={T}")
    placements = np.array([[0.0, 0.0, 0.0], [0.03, -0.02, 0.3]])
    net, reference = _nets(world.reset(placements))
    features = torch.rand(2, T, 64, generator=torch.Generator().manual_seed(1)) * 2 - 1
    var = np.full(7, 0.5)
    cost, refinement = GraspCost(), Refinement(reference.state_dict(), window=T, trust=1.0, final_steps=T)

    def rollout() -> Samples:
        return sample(world, FixedFeatures(net, features, var), placements, np.arange(2), np.random.default_rng(1))

    samples = rollout()
    F = step_jacobians(StepLinearizer(world, T - 1, "tape"), samples)
    grad = policy_gradients(net, reference, samples, F, cost, refinement).per_window.sum(axis=1).mean(axis=0)
    alone = policy_gradients(net, reference, samples, 0 * F, cost, refinement).per_window.sum(axis=1).mean(axis=0)
    theta = flat_parameters(net)
    last = sum(p.numel() for p in net.fc[4].parameters())
    rng = np.random.default_rng(2)
    directions = [torch.as_tensor(grad, dtype=torch.float32)]
    for _ in range(2):
        v = torch.zeros_like(theta)
        v[-last:] = torch.as_tensor(rng.standard_normal(last), dtype=torch.float32)
        directions.append(v)
    eps = 1e-2  # float32 episodes: smaller steps drown in rounding, larger ones in the loss's curvature
    for v in directions:
        v = v / v.norm()
        losses = []
        for sign in (1, -1):
            _set(net, theta + sign * eps * v)
            losses.append(sample_losses(net, reference, rollout(), cost, refinement).mean())
        _set(net, theta)
        fd = (losses[0] - losses[1]) / (2 * eps)
        vd = v.double().numpy()
        assert abs(grad @ vd - fd) < 0.01 * abs(fd), (grad @ vd, fd)
        assert abs(alone @ vd - fd) > 0.01 * abs(fd)  # the episode's Jacobians carry part of it


def _synthetic(N=3, seed=0):
    """Samples of T steps with random states, torques and feature points, and random step Jacobians."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.1, (N, T, 32))
    s = Samples(x, rng.normal(0, 1, (N, T, 7)), placement=np.zeros((N, 3)))
    s.obs_features = rng.uniform(-1, 1, (N, T, 64)).astype(np.float32)
    F = rng.normal(0, 0.2, (N, T - 1, 32, 39))
    return s, F


def test_windows_cut_the_gradient_and_add_up(one_torch_thread):
    """A window of one step is the policy's own terms alone (the Jacobians unused); the windows' gradients
    add up to the sample's; a diverged Jacobian cuts the graph as a window's end does."""
    s, F = _synthetic()
    net, reference = _nets(s.x[:, 0])
    cost = GraspCost()
    one = policy_gradients(net, reference, s, F, cost, Refinement(reference.state_dict(), 1, 1.0, T))
    none = policy_gradients(net, reference, s, 0 * F, cost, Refinement(reference.state_dict(), T, 1.0, T))
    np.testing.assert_allclose(one.per_window.sum(axis=1), none.per_window.sum(axis=1), rtol=1e-4, atol=1e-6)
    whole = policy_gradients(net, reference, s, F, cost, Refinement(reference.state_dict(), T, 1.0, T))
    halves = policy_gradients(net, reference, s, F, cost, Refinement(reference.state_dict(), 5, 1.0, T))
    assert halves.per_window.shape[1] == 2 and whole.per_window.shape[1] == 1
    assert not np.allclose(whole.per_window.sum(axis=1), halves.per_window.sum(axis=1))
    F[:, 4, 0, 0] = np.inf  # step 4 diverged in every sample: the same cut as two windows of 5
    cut = policy_gradients(net, reference, s, F, cost, Refinement(reference.state_dict(), T, 1.0, T))
    np.testing.assert_allclose(cut.per_window.sum(axis=1), halves.per_window.sum(axis=1), rtol=1e-4, atol=1e-6)
    assert cut.cut_steps == 3
    np.testing.assert_allclose(cut.loss, whole.loss)  # the loss is the episode's, however it is cut


def test_gradient_spread_is_zero_for_equal_samples_and_one_for_opposite_noise():
    g = np.ones((4, 2, 5))
    assert np.allclose(gradient_spread(g), 0.0)
    g[:, 1] = np.array([[2.0], [0.0], [2.0], [0.0]]) * np.ones(5)  # mean 1, deviation 1 in every entry
    assert np.allclose(gradient_spread(g), [0.0, 1.0])


def test_one_blown_up_sample_cannot_steer_the_step(one_torch_thread):
    """Each sample's gradient is clipped before the average: one of norm 1e5 weighs as one of norm 1, so
    three calm samples pulling a weight one way outvote it pulling the other."""
    from wgps.config import RefineConfig
    from wgps.refine import Gradients, Refiner

    net, _ = _nets(np.zeros((1, 32)))
    P = flat_parameters(net).numel()
    calm = np.zeros((3, 1, P))
    calm[:, 0, 0] = 0.5
    wild = np.zeros((1, 1, P))
    wild[0, 0, 0] = -1e5  # unclipped, the mean would be -2.5e4
    refiner = Refiner(net, RefineConfig(lr=1e-2, clip=1.0))
    before = flat_parameters(net)
    figures = refiner.step([Gradients(calm, np.zeros(3), 0), Gradients(wild, np.zeros(1), 0)])
    moved = flat_parameters(net) - before
    assert figures["grad_clipped"] == 1 and figures["grad_norm"] > 1e4
    # Adam's first step moves a weight by lr against its gradient's sign: the calm samples' way.
    assert moved[0] == pytest.approx(-1e-2, rel=1e-3)
    assert torch.count_nonzero(moved) == 1


def _train(*args):
    command = [sys.executable, "-m", "wgps", "train", "--workers", "1", *args]
    return subprocess.run(command, cwd=PROJECT_ROOT, capture_output=True, text=True)


def _metrics(out) -> list[dict]:
    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_a_training_refines_after_mdgps_and_resumes_exactly(tmp_path):
    """Two MDGPS and two refinement iterations in one go equal the same run stopped after the first
    refinement iteration and resumed; the refined policy is not MDGPS's."""
    args = tiny_mdgps(tmp_path / "vision") + ["--refine.iterations", "2", "--refine.samples_per_condition", "2"]
    full, split = tmp_path / "full", tmp_path / "split"
    r = _train("--out", str(full), *args)
    assert r.returncode == 0, r.stderr[-2000:]
    r = _train("--out", str(split), *args, "--stop-after", "3")
    assert r.returncode == 0, r.stderr[-2000:]
    r = _train("--out", str(split), *args, "--resume")
    assert r.returncode == 0 and "resuming" in r.stdout, r.stderr[-2000:]
    rows, again = _metrics(full), _metrics(split)
    assert len(rows) == 4 and rows[3]["refine_loss"] and not rows[1]["refine_loss"]
    for key in ("mean_cost", "grasp_offset_cm", "refine_loss", "grad_norm"):
        got = [float(r[key]) for r in again if r[key]]
        assert got == pytest.approx([float(r[key]) for r in rows if r[key]], rel=1e-6), key
    refined = torch.load(full / "policy.pt", weights_only=False)["policy"]["net"]
    with open(full / "checkpoint.pkl", "rb") as f:
        reference = pickle.load(f)["algorithm"]["refiner"]["reference"]
    assert not torch.equal(refined["fc.4.weight"], reference["fc.4.weight"])
    assert torch.equal(refined["encoder.conv.0.weight"], reference["encoder.conv.0.weight"])  # the head alone


def test_refinement_needs_a_policy():
    from wgps.config import ConfigError, WorldConfig, load_config

    with pytest.raises(ConfigError, match="'refine.iterations' = 2 needs algorithm.mode = 'mdgps'"):
        load_config(WorldConfig, "configs/trajopt_cylinder.toml", ["refine.iterations=2"])
