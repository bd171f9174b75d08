"""The paper's networks: 3 conv layers x 32 filters -> spatial softmax feature points.

- :class:`VisionNet` (pre-training): image -> feature points -> fully connected -> ELU output
  predicting the gripper's and the object's 3 points each (18 numbers).
- :class:`PolicyNet`: image -> feature points (64 = 2 x 32), concatenated with the robot state
  (q, qdot: 14) and the grasping-posture terms (eef point errors and velocities: 18) -> 2 fully
  connected layers of 40 units -> 7 joint torques.
"""

from __future__ import annotations

import torch
from torch import nn

N_FILTERS = 32
N_FEATURES = 2 * N_FILTERS


class SpatialSoftmax(nn.Module):
    """Expected image coordinates (x, y in [-1, 1]) of each channel's softmax: [B, C, H, W] -> [B, 2C]."""

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1.0, 1.0, height), torch.linspace(-1.0, 1.0, width), indexing="ij")
        self.register_buffer("pos_x", xs.reshape(-1))
        self.register_buffer("pos_y", ys.reshape(-1))
        self.temperature = nn.Parameter(torch.ones(1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        B, C, H, W = features.shape
        attention = torch.softmax(features.reshape(B, C, H * W) / self.temperature, dim=-1)
        x = (attention * self.pos_x).sum(dim=-1)
        y = (attention * self.pos_y).sum(dim=-1)
        return torch.stack([x, y], dim=-1).reshape(B, 2 * C)


class ConvEncoder(nn.Module):
    """3 conv layers x 32 filters + spatial softmax: 150 -> 72 -> 34 -> 30 pixels.

    The first two layers are strided (GPS's visuomotor nets stride only the first): on a 2-core CPU
    that cuts the cost per image about 3x (the S-steps and every policy action run these layers).
    """

    def __init__(self, image_size: int = 150):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(3, N_FILTERS, kernel_size=7, stride=2),
            nn.ReLU(),
            nn.Conv2d(N_FILTERS, N_FILTERS, kernel_size=5, stride=2),
            nn.ReLU(),
            nn.Conv2d(N_FILTERS, N_FILTERS, kernel_size=5),
        )
        with torch.no_grad():
            h = self.conv(torch.zeros(1, 3, image_size, image_size)).shape[-1]
        self.softmax = SpatialSoftmax(h, h)

    def forward(self, image: torch.Tensor, bf16: bool = False) -> torch.Tensor:
        """image: [B, 3, H, W] float in [0, 1] -> feature points [B, 64].

        ``bf16`` runs the conv layers in bfloat16 (autocast; on CPUs with AMX or AVX512-BF16 about 2x
        faster to train); the spatial softmax stays in float32, where sub-cell positions are resolved.
        """
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            maps = self.conv(image)
        return self.softmax(maps.float())


def points_head(hidden: int = 64) -> nn.Sequential:
    """Feature points [B, 64] -> FC -> ELU -> 18 (gripper 3 points, object 3 points), scaled into (0, 1)."""
    return nn.Sequential(nn.Linear(N_FEATURES, hidden), nn.ELU(), nn.Linear(hidden, 18), nn.ELU())


class VisionNet(nn.Module):
    """Pre-training network: feature points -> FC -> ELU -> 18 (gripper 3 points, object 3 points) [m]."""

    def __init__(self, image_size: int = 150, hidden: int = 64):
        super().__init__()
        self.encoder = ConvEncoder(image_size)
        self.head = points_head(hidden)
        self.register_buffer("label_mean", torch.zeros(18))
        self.register_buffer("label_std", torch.ones(18))

    def forward(self, image: torch.Tensor, bf16: bool = False) -> torch.Tensor:
        """Predictions scaled by (label_mean, label_std) into (0, 1); ``predict`` gives metres."""
        return self.head(self.encoder(image, bf16))

    def predict(self, image: torch.Tensor) -> torch.Tensor:
        return self.forward(image) * self.label_std + self.label_mean


class PolicyNet(nn.Module):
    """image + robot state (14) + grasping-posture terms (18) -> 2 x 40 FC -> 7 torques [N m]."""

    def __init__(self, image_size: int = 150, state_dim: int = 32, hidden: int = 40, action_dim: int = 7):
        super().__init__()
        self.encoder = ConvEncoder(image_size)
        self.fc = nn.Sequential(
            nn.Linear(N_FEATURES + state_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, action_dim),
        )
        self.register_buffer("obs_mean", torch.zeros(state_dim))
        self.register_buffer("obs_std", torch.ones(state_dim))

    def load_vision(self, vision: VisionNet) -> None:
        """Start from the pre-trained vision net's conv layers."""
        self.encoder.load_state_dict(vision.encoder.state_dict())

    def forward(self, image: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.forward_features(self.encoder(image), state)

    def forward_features(self, features: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The layers after the conv layers, on their feature points [B, 64] (precomputed when frozen)."""
        s = (state - self.obs_mean) / self.obs_std
        return self.fc(torch.cat([features, s], dim=-1))

    def head_parameters(self) -> list[nn.Parameter]:
        """The parameters after the conv layers (what a frozen-conv S-step trains)."""
        return list(self.fc.parameters())


def images_to_tensor(images) -> torch.Tensor:
    """uint8 [B, H, W, 3] -> float [B, 3, H, W] in [0, 1]."""
    t = torch.as_tensor(images)
    return t.permute(0, 3, 1, 2).float() / 255.0
