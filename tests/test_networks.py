"""The study's networks: architecture, and that each part computes what it is meant to."""

from __future__ import annotations

import pytest
import torch

from wgps.policy.networks import ConvEncoder, PolicyNet, SpatialSoftmax, VisionNet, images_to_tensor


def test_spatial_softmax_finds_the_peak():
    ss = SpatialSoftmax(5, 5)
    f = torch.full((1, 2, 5, 5), -50.0)
    f[0, 0, 0, 4] = 50.0  # top right
    f[0, 1, 4, 0] = 50.0  # bottom left
    out = ss(f).reshape(2, 2)
    assert torch.allclose(out[0], torch.tensor([1.0, -1.0]), atol=1e-4)
    assert torch.allclose(out[1], torch.tensor([-1.0, 1.0]), atol=1e-4)
    # A flat map has its expectation in the centre; the temperature sharpens or flattens the softmax.
    assert torch.allclose(ss(torch.zeros(1, 1, 5, 5)), torch.zeros(1, 2), atol=1e-6)
    soft = torch.zeros(1, 1, 5, 5)
    soft[0, 0, 0, 4] = 1.0
    with torch.no_grad():
        ss.temperature.fill_(0.01)
    assert torch.allclose(ss(soft), torch.tensor([[1.0, -1.0]]), atol=1e-4)


def test_architecture():
    img = torch.rand(2, 3, 150, 150)
    enc = ConvEncoder()
    assert enc(img).shape == (2, 64)  # 2 x 32 feature points
    assert sum(isinstance(m, torch.nn.Conv2d) and m.out_channels == 32 for m in enc.modules()) == 3
    pol = PolicyNet()
    assert pol(img, torch.zeros(2, 32)).shape == (2, 7)
    linears = [m for m in pol.fc if isinstance(m, torch.nn.Linear)]
    assert [lin.out_features for lin in linears] == [40, 40, 7]
    assert linears[0].in_features == 64 + 32
    assert VisionNet().predict(img).shape == (2, 18)


def test_policy_uses_image_and_normalised_state():
    torch.manual_seed(0)
    pol = PolicyNet(64)
    img = torch.rand(3, 3, 64, 64)
    state = torch.randn(3, 32)
    with torch.no_grad():
        u = pol(img, state)
        # The precomputed-features path is the same network.
        assert torch.allclose(pol.forward_features(pol.encoder(img), state), u, atol=1e-6)
        # The action depends on the state and on the image.
        assert (pol(img, state + 1.0) - u).abs().max() > 1e-3
        assert (pol(torch.flip(img, dims=[3]), state) - u).abs().max() > 1e-4
        # The state is normalised by (obs_mean, obs_std) before the fully connected layers.
        mean, std = torch.randn(32), torch.rand(32) + 0.5
        raw = pol(img, (state - mean) / std)
        pol.obs_mean.copy_(mean)
        pol.obs_std.copy_(std)
        assert torch.allclose(pol(img, state), raw, atol=1e-5)


def test_vision_predictions_are_scaled_to_metres():
    torch.manual_seed(0)
    vis = VisionNet(64)
    img = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        unit = vis(img)
        assert torch.all(unit > -1.0)  # the ELU output
        vis.label_mean.copy_(torch.arange(18.0))
        vis.label_std.copy_(torch.full((18,), 0.5))
        assert torch.allclose(vis.predict(img), unit * 0.5 + torch.arange(18.0), atol=1e-6)


def test_images_to_tensor_is_channels_first_in_unit_range():
    import numpy as np

    images = np.zeros((1, 4, 5, 3), dtype=np.uint8)
    images[0, 1, 2] = [255, 0, 51]
    t = images_to_tensor(images)
    assert t.shape == (1, 3, 4, 5) and t.dtype == torch.float32
    assert torch.allclose(t[0, :, 1, 2], torch.tensor([1.0, 0.0, 0.2])) and float(t.sum()) == pytest.approx(1.2)


def test_policy_net_has_the_parameters_of_the_committed_policies():
    """The state dict of every policy.pt in results/policies (conv layers, spatial softmax, 3 FC layers on the
    64 feature points and the 32 state terms, observation normalisation), key for key and shape for shape."""
    pol = PolicyNet(64)
    assert pol.fc[0].in_features == 64 + 32 and pol.head_parameters() == list(pol.fc.parameters())
    assert list(pol.state_dict()) == [
        "obs_mean",
        "obs_std",
        *(f"encoder.conv.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")),
        "encoder.softmax.temperature",
        "encoder.softmax.pos_x",
        "encoder.softmax.pos_y",
        *(f"fc.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")),
    ]
    from wgps.config import PROJECT_ROOT

    committed = torch.load(PROJECT_ROOT / "results/policies/primitives.pt", weights_only=False)["policy"]["net"]
    full = PolicyNet(150).state_dict()
    assert [(k, tuple(v.shape)) for k, v in committed.items()] == [(k, tuple(v.shape)) for k, v in full.items()]
