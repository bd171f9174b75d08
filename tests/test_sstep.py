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


def _frozen_sstep_config(size: int):
    """A config whose frozen-conv S-step fits the toy targets in 100 steps, on size x size images."""
    from wgps.config import WorldConfig

    cfg = WorldConfig()
    cfg.policy.sstep_iterations, cfg.policy.lr = 100, 1e-2
    cfg.camera.height = cfg.camera.width = size
    return cfg


def _squared_error(policy, images, x, u) -> float:
    """Mean over samples of the squared torque error of the policy's mean action [N^2 m^2]."""
    return float(((policy.mean_actions(images, x) - u) ** 2).sum(axis=1).mean())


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


def test_conv_lr_scale_sets_how_far_the_full_sstep_moves_the_conv_layers(one_torch_thread):
    """Training the whole network, conv_lr_scale 0 keeps the conv layers as they were (the fully
    connected layers still learn) and 0.1 moves them about a tenth as far as 1."""
    from wgps.config import PolicyConfig
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy

    rng = np.random.default_rng(1)
    B, size = 32, 40
    images = rng.integers(0, 255, size=(B, size, size, 3), dtype=np.uint8)
    x = rng.normal(size=(B, 32))
    u = rng.normal(size=(B, 7))
    prc = np.tile(np.eye(7), (B, 1, 1))

    def moved(scale):
        torch.manual_seed(0)
        policy = GaussianPolicy(PolicyNet(size))
        before = {k: v.clone() for k, v in policy.net.state_dict().items()}
        cfg = PolicyConfig(full_sstep_iterations=5, batch_size=16, conv_lr_scale=scale)
        policy.fit(images, x, u, prc, cfg, train_conv=True, rng=np.random.default_rng(0))
        after = policy.net.state_dict()
        conv = sum(float((after[k] - before[k]).abs().sum()) for k in before if k.startswith("encoder.conv"))
        fc = sum(float((after[k] - before[k]).abs().sum()) for k in before if k.startswith("fc."))
        return conv, fc

    conv_0, fc_0 = moved(0.0)
    conv_01, _ = moved(0.1)
    conv_1, fc_1 = moved(1.0)
    assert conv_0 == 0.0 and fc_0 > 0.0
    assert 0.05 * conv_1 < conv_01 < 0.2 * conv_1
    assert fc_0 == pytest.approx(fc_1, rel=0.5)  # the fully connected layers keep their rate


def test_linear_skip_starts_as_the_plain_net_and_learns_a_linear_target(one_torch_thread, tmp_path):
    """policy.linear_skip: zero at the start (the same actions as the plain net of that seed), trained by the
    frozen-conv S-step, and on torques linear in the state it fits them better than the plain net does in
    the same steps; mean_policy and policy.pt keep it."""
    from wgps.config import to_dict
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy, load_policy, mean_policy, save_policy

    B, size = 100, 40
    images, x, u = _linear_targets(np.random.default_rng(3), B, size)
    prc = np.tile(np.eye(7), (B, 1, 1))
    cfg = _frozen_sstep_config(size)
    cfg.policy.linear_skip = True

    fits, untrained = {}, {}
    for skip in (False, True):
        torch.manual_seed(0)
        policy = GaussianPolicy(PolicyNet(size, linear_skip=skip))
        fits[skip], untrained[skip] = policy, policy.mean_actions(images, x)
        policy.fit(images, x, u, prc, cfg.policy, train_conv=False, rng=np.random.default_rng(0))
    assert np.array_equal(untrained[True], untrained[False])
    assert float(fits[True].net.skip.weight.detach().abs().sum()) > 0.0
    # measured: 0.076 against 0.162
    assert _squared_error(fits[True], images, x, u) < 0.75 * _squared_error(fits[False], images, x, u)
    averaged = mean_policy([fits[True].state_dict()] * 2, size)
    assert np.allclose(averaged.mean_actions(images, x), fits[True].mean_actions(images, x), atol=1e-6)
    save_policy(tmp_path / "policy.pt", fits[True], to_dict(cfg), "test")
    loaded, _ = load_policy(tmp_path)
    assert np.array_equal(loaded.mean_actions(images, x), fits[True].mean_actions(images, x))


def test_feature_dropout_hides_whole_points_behind_their_batch_mean(one_torch_thread):
    """policy.feature_dropout: a dropped point loses its x and y together and takes the batch's mean
    there; about a share p of the points go; the S-step with it still fits the toy targets."""
    from wgps.policy.networks import PolicyNet
    from wgps.policy.policy import GaussianPolicy, drop_feature_points

    rng = np.random.default_rng(0)
    f = torch.as_tensor(rng.normal(size=(400, 64)), dtype=torch.float32)
    out = drop_feature_points(f, 0.3, np.random.default_rng(1))
    changed = (out != f).reshape(400, 32, 2)
    assert torch.equal(changed[..., 0], changed[..., 1])
    assert 0.25 < float(changed[..., 0].float().mean()) < 0.35
    mean = f.mean(dim=0).expand(400, 64)
    assert torch.equal(out[out != f], mean[out != f])

    B, size = 100, 40
    images, x, u = _linear_targets(rng, B, size)
    prc = np.tile(np.eye(7), (B, 1, 1))
    cfg = _frozen_sstep_config(size)
    losses = {}
    for p in (0.0, 0.3):
        cfg.policy.feature_dropout = p
        torch.manual_seed(0)
        policy = GaussianPolicy(PolicyNet(size))
        before = _squared_error(policy, images, x, u)
        policy.fit(images, x, u, prc, cfg.policy, train_conv=False, rng=np.random.default_rng(0))
        losses[p] = _squared_error(policy, images, x, u)
    assert losses[0.3] != losses[0.0]
    assert losses[0.3] < 0.5 * before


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


def _vision_points_targets(B: int = 32, size: int = 40):
    """_linear_targets with believed points [B, 9] [m], unit precisions and a vision_points config."""
    rng = np.random.default_rng(0)
    images, x, u = _linear_targets(rng, B, size)
    believed = rng.normal(size=(B, 9)) * 0.05
    cfg = _frozen_sstep_config(size)
    cfg.policy.vision_points = True
    return images, x, u, believed, np.tile(np.eye(7), (B, 1, 1)), cfg


def test_vision_points_head_stays_pre_trained_and_survives_policy_pt(tmp_path, one_torch_thread):
    """The S-step trains the FC layers (and, when asked, the conv layers) around the vision head, never the
    head itself; policy.pt brings the head back, so a loaded policy acts as the trained one did."""
    from wgps.config import PolicyConfig, to_dict
    from wgps.policy.networks import VisionNet
    from wgps.policy.policy import GaussianPolicy, load_policy, policy_net, save_policy

    images, x, u, believed, prc, cfg = _vision_points_targets()
    size = images.shape[1]
    torch.manual_seed(0)
    vision = VisionNet(size)
    policy = GaussianPolicy(policy_net(cfg))
    policy.net.load_vision(vision)
    head = {k: v.clone() for k, v in policy.net.points.state_dict().items()}
    conv = {k: v.clone() for k, v in policy.net.encoder.state_dict().items()}
    step = PolicyConfig(sstep_iterations=20, full_sstep_iterations=5, batch_size=16)
    for train_conv in (False, True):
        policy.fit(images, x, u, prc, step, train_conv, np.random.default_rng(0), believed=believed)
    for k, v in policy.net.points.state_dict().items():
        assert torch.equal(v, head[k]), k
    assert any(not torch.equal(v, conv[k]) for k, v in policy.net.encoder.state_dict().items())
    save_policy(tmp_path / "policy.pt", policy, to_dict(cfg), "test")
    loaded, loaded_cfg = load_policy(tmp_path)
    assert loaded_cfg.policy.vision_points and loaded.net.points is not None
    np.testing.assert_allclose(
        loaded.mean_actions(images, x, believed=believed), policy.mean_actions(images, x, believed=believed), atol=1e-6
    )


def test_vision_points_anchor_holds_the_head_estimate_and_can_train_the_head(one_torch_thread):
    """Training the conv layers for the torques moves the features the frozen head reads, and its estimate
    with them; the anchor holds the estimate to the true points, the head untouched. With
    vision_points_train_head the anchor trains the head too (conv layers frozen: the head alone), and the
    torques' loss never does."""
    from wgps.config import PolicyConfig
    from wgps.policy.networks import VisionNet
    from wgps.policy.policy import GaussianPolicy, policy_net

    images, x, u, believed, prc, cfg = _vision_points_targets()
    B, size = len(x), images.shape[1]
    errors = {}

    def fit(anchor, train_head, train_conv, torques):
        cfg.policy.vision_points_anchor, cfg.policy.vision_points_train_head = anchor, train_head
        torch.manual_seed(0)
        vision = VisionNet(size)
        vision.label_std.fill_(0.2)  # a head reading over a workspace's size [m]
        policy = GaussianPolicy(policy_net(cfg))
        policy.net.load_vision(vision)
        with torch.no_grad():
            read = policy.net.object_points(policy.features(images)).numpy()
        # training conv: the true points are the pre-trained reading; frozen conv: 2 cm from it
        targets = read + (0.0 if train_conv else 0.02 * np.random.default_rng(1).normal(size=(B, 9)))
        step = PolicyConfig(sstep_iterations=200, full_sstep_iterations=60, batch_size=16, lr=1e-2)
        step.vision_points_anchor, step.vision_points_train_head = anchor, train_head
        head = {k: v.clone() for k, v in policy.net.points.state_dict().items()}
        policy.fit(
            images, x, torques, prc, step, train_conv, np.random.default_rng(0), believed=believed, targets=targets
        )
        with torch.no_grad():
            estimate = policy.net.object_points(policy.features(images)).numpy()
        error = np.linalg.norm((estimate - targets).reshape(B, 3, 3), axis=-1)
        errors[anchor, train_head, train_conv] = float(error.mean())
        kept = all(torch.equal(v, head[k]) for k, v in policy.net.points.state_dict().items())
        return policy, kept

    assert fit(0.0, False, True, u)[1] and fit(10.0, False, True, u)[1]  # the head stays as pre-trained
    assert errors[0.0, False, True] > 0.02  # the drift: measured 0.099 m
    assert errors[10.0, False, True] < 0.2 * errors[0.0, False, True]  # measured 0.0021 m
    assert fit(0.0, False, False, u)[1]
    trained, kept = fit(10.0, True, False, u)
    assert not kept and errors[10.0, True, False] < 0.2 * errors[0.0, False, False]  # measured 0.0031 against 0.029 m
    other, _ = fit(10.0, True, False, 2 * u)  # other torques to fit, the same head
    for k, v in other.net.points.state_dict().items():
        assert torch.equal(v, trained.net.points.state_dict()[k]), k
