"""The policy side of MDGPS: the precision-weighted S-step loss and fit, and the policy's linear-Gaussian fit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wgps.policy.sstep import fit_policy_linearization, precision_weighted_loss


def test_precision_weighted_loss_equals_its_formula():
    g = torch.Generator().manual_seed(0)
    pred, target = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    A = torch.randn(5, 7, 7, generator=g)
    prc = A @ A.transpose(1, 2) + torch.eye(7)
    expect = sum(float((pred[n] - target[n]) @ prc[n] @ (pred[n] - target[n])) for n in range(5)) / 5
    assert abs(float(precision_weighted_loss(pred, target, prc)) - expect) < 1e-4 * expect


def test_policy_linearization_recovers_a_linear_policy():
    rng = np.random.default_rng(0)
    N, T, dX, dU = 12, 6, 5, 3
    K = rng.normal(size=(T, dU, dX))
    k = rng.normal(size=(T, dU))
    x = rng.normal(size=(N, T, dX))
    u = np.einsum("tij,ntj->nti", K, x) + k
    var = np.array([0.01, 0.04, 0.09])
    lin = fit_policy_linearization(x, u, policy_var=var, prior_strength=1e-3)
    assert np.abs(lin.K - K).max() < 1e-2 and np.abs(lin.k - k).max() < 1e-2
    # Noise-free samples of a linear policy: the covariance is the policy's own variance, nothing added.
    assert np.allclose(lin.pol_covar, np.diag(var), atol=1e-4)


def test_pooled_prior_gives_a_usable_fit_from_fewer_samples_than_dimensions():
    rng = np.random.default_rng(1)
    N, T, dX, dU = 3, 10, 5, 2  # 3 samples per step for 6 unknowns per action dimension
    K = rng.normal(size=(dU, dX))
    k = rng.normal(size=dU)
    x = rng.normal(size=(N, T, dX))
    u = x @ K.T + k
    lin = fit_policy_linearization(x, u, policy_var=np.full(dU, 0.1))  # the default prior strength
    # Time-invariant policy: the pool over all 30 states pins it, and each step keeps to the pool.
    assert np.abs(lin.K - K).max() < 1e-3 and np.abs(lin.k - k).max() < 1e-3
    assert np.allclose(lin.pol_covar, 0.1 * np.eye(dU), atol=1e-4)


def test_policy_linearization_covariance_adds_what_the_linear_fit_misses():
    rng = np.random.default_rng(2)
    N, T, dX = 40, 4, 3
    x = rng.normal(size=(N, T, dX))
    u = np.stack([np.sin(2 * x[..., 0]), x[..., 1] ** 2], axis=-1)  # not linear in x
    var = np.array([0.01, 0.02])
    lin = fit_policy_linearization(x, u, policy_var=var)
    extra = lin.pol_covar - np.diag(var)
    for t in range(T):
        assert np.linalg.eigvalsh(extra[t]).min() > -1e-9  # at least the policy's own variance
        r = u[:, t] - (x[:, t] @ lin.K[t].T + lin.k[t])
        assert np.allclose(extra[t], r.T @ r / N, atol=1e-5)  # plus the residuals of the linear fit
        assert np.trace(extra[t]) > 0.1


def _linear_targets(rng: np.random.Generator, B: int, size: int):
    """Random uint8 images [B, size, size, 3], states x [B, 32] and torques u [B, 7] linear in x."""
    images = rng.integers(0, 255, size=(B, size, size, 3), dtype=np.uint8)
    x = rng.normal(size=(B, 32))
    u = x @ (0.5 * rng.normal(size=(7, 32))).T + 1.0
    return images, x, u


def test_sstep_trains_a_toy_policy_onto_the_targets(one_torch_thread):
    """The S-step regression (fully connected part, conv frozen) fits torques that are a linear
    function of the state far better than the untrained network or the best constant."""
    from wgps.config import PolicyConfig
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy

    rng = np.random.default_rng(0)
    B, size = 100, 40  # small images keep the conv layers cheap
    images, x, u = _linear_targets(rng, B, size)
    A = 0.3 * rng.normal(size=(B, 7, 7))
    prc = A @ A.transpose(0, 2, 1) + np.eye(7)

    def loss(policy, actions=None):
        pred = policy.mean_actions(images, x) if actions is None else actions
        return float(precision_weighted_loss(torch.as_tensor(pred), torch.as_tensor(u), torch.as_tensor(prc)))

    torch.manual_seed(0)
    untrained = GaussianPolicy(PolicyNet(size))
    torch.manual_seed(0)
    policy = GaussianPolicy(PolicyNet(size))
    cfg = PolicyConfig(sstep_iterations=100, batch_size=32, lr=1e-2)
    losses = policy.fit(images, x, u, prc, cfg, train_conv=False, rng=np.random.default_rng(0))
    assert len(losses) == 100 and np.mean(losses[-10:]) < 0.1 * np.mean(losses[:10])
    untrained.net.load_state_dict(
        {**untrained.net.state_dict(), "obs_mean": policy.net.obs_mean, "obs_std": policy.net.obs_std}
    )
    trained = loss(policy)
    assert trained < 0.05 * loss(untrained)  # measured: 0.8 against ~100
    assert trained < 0.05 * loss(policy, np.tile(u.mean(axis=0), (B, 1)))  # and against 106
    # The conv layers were frozen; the policy's variance is the inverse of the mean precision's diagonal.
    for name, p in policy.net.encoder.state_dict().items():
        assert torch.equal(p, untrained.net.encoder.state_dict()[name]), name
    assert np.allclose(policy.var, 1.0 / np.diag(prc.mean(axis=0)))


def test_a_diverging_sstep_is_told_from_a_converging_one(one_torch_thread):
    """``diverged`` (the S-step guard, policy.divergence_ratio): an Adam run blown up by a huge learning rate
    is caught, the same S-step at the default rate is not, and a ratio of 0 turns the guard off."""
    from wgps.config import PolicyConfig
    from wgps.mdgps import diverged
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy

    rng = np.random.default_rng(0)
    B, size = 64, 40
    images, x, u = _linear_targets(rng, B, size)
    prc = np.tile(np.eye(7), (B, 1, 1))
    ratio = PolicyConfig().divergence_ratio

    def losses(lr):
        torch.manual_seed(0)
        policy = GaussianPolicy(PolicyNet(size))
        cfg = PolicyConfig(sstep_iterations=60, batch_size=32, lr=lr)
        return policy.fit(images, x, u, prc, cfg, train_conv=False, rng=np.random.default_rng(0))

    assert not diverged(losses(1e-3), ratio)
    blown = losses(1e3)
    assert diverged(blown, ratio) and not diverged(blown, 0.0)
    assert diverged([1.0] * 9 + [float("nan")], ratio) and not diverged([], ratio)


def test_policy_pt_brings_back_the_policy_and_old_files_load(tmp_path, one_torch_thread):
    """policy.pt round trip: the loaded policy acts as the saved one. A file from before 2026-12-24 holds the
    retired keys at their defaults (e.g. policy.linear_skip = false) and loads; one trained with a retired
    option at another value is refused in one line naming the file, the key and the measurement."""
    from wgps.config import RETIRED_KEYS, ConfigError, WorldConfig, to_dict
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy, load_policy, save_policy

    B, size = 8, 40
    images, x, _ = _linear_targets(np.random.default_rng(3), B, size)
    cfg = WorldConfig()
    cfg.camera.height = cfg.camera.width = size
    torch.manual_seed(0)
    policy = GaussianPolicy(PolicyNet(size), var=np.full(7, 0.5))
    old = to_dict(cfg)
    old["policy"] |= {"linear_skip": False, "vision_points": False, "average_iterations": 1, "conv_lr_scale": 1.0}
    old["grasp"]["free_closing"] = "preferred"
    save_policy(tmp_path / "policy.pt", policy, old, "abc1234")
    loaded, loaded_cfg = load_policy(tmp_path)
    assert loaded_cfg == cfg
    assert np.array_equal(loaded.mean_actions(images, x), policy.mean_actions(images, x))
    assert np.array_equal(loaded.var, policy.var)
    old["policy"]["vision_points"] = True
    save_policy(tmp_path / "vp.pt", policy, old, "abc1234")
    with pytest.raises(ConfigError) as exc:
        load_policy(tmp_path / "vp.pt")
    line = str(exc.value)
    assert "\n" not in line
    assert line.startswith(f"policy {tmp_path / 'vp.pt'} (code abc1234) was trained with a removed option")
    assert "policy.vision_points = true (removed on" in line
    assert RETIRED_KEYS["policy.vision_points"].measured in line
