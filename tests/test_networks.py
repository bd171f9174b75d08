from __future__ import annotations

import torch

from wgps.policy.networks import ConvEncoder, PolicyNet, SpatialSoftmax, VisionNet


def test_spatial_softmax_finds_the_peak():
    ss = SpatialSoftmax(5, 5)
    f = torch.full((1, 2, 5, 5), -50.0)
    f[0, 0, 0, 4] = 50.0  # top right
    f[0, 1, 4, 0] = 50.0  # bottom left
    out = ss(f).reshape(2, 2)
    assert torch.allclose(out[0], torch.tensor([1.0, -1.0]), atol=1e-4)
    assert torch.allclose(out[1], torch.tensor([-1.0, 1.0]), atol=1e-4)


def test_shapes():
    img = torch.rand(2, 3, 150, 150)
    enc = ConvEncoder()
    assert enc(img).shape == (2, 64)  # 2 x 32 feature points
    assert sum(isinstance(m, torch.nn.Conv2d) and m.out_channels == 32 for m in enc.modules()) == 3
    pol = PolicyNet()
    assert pol(img, torch.zeros(2, 32)).shape == (2, 7)
    linears = [m for m in pol.fc if isinstance(m, torch.nn.Linear)]
    assert [lin.out_features for lin in linears] == [40, 40, 7]
    assert linears[0].in_features == 64 + 32
    vis = VisionNet()
    assert vis.predict(img).shape == (2, 18)
    assert isinstance(vis.head[-1], torch.nn.ELU)
