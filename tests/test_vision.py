"""Vision pre-training on a tiny rendered dataset."""

from __future__ import annotations

import numpy as np
import pytest

from wgps.config import WorldConfig, load_config
from wgps.errors import WgpsError
from wgps.policy.vision import generate_dataset, load_dataset, train_vision


def test_dataset_and_training(tmp_path):
    cfg = load_config(WorldConfig)
    shards = generate_dataset(cfg, 12, tmp_path / "data", batch=4, progress=False)
    assert len(shards) == 3  # one per primitive
    images, labels = load_dataset(tmp_path / "data")
    assert images.shape == (12, 150, 150, 3) and images.dtype == np.uint8
    assert labels.shape == (12, 18)
    # Labels are world points near the workspace: gripper above the table, object points at the grasp.
    assert np.all(labels[:, 2::3] > 0.74) and np.all(np.abs(labels[:, 9:] - labels[:, 9:].mean(0)).max() < 0.4)
    assert len({img.tobytes() for img in images}) == 12  # every configuration looks different
    net, metrics = train_vision(images, labels, epochs=2, batch_size=4, progress=False)
    assert np.isfinite(metrics["test_gripper_error_cm"]) and len(metrics["train_loss"]) == 2


def test_conv1_init_checks_shape(tmp_path):
    import torch

    bad = tmp_path / "w.pt"
    torch.save(torch.zeros(16, 3, 3, 3), bad)
    images = np.zeros((4, 150, 150, 3), dtype=np.uint8)
    with pytest.raises(WgpsError, match="expected"):
        train_vision(images, np.zeros((4, 18), dtype=np.float32), epochs=1, conv1_init=bad, progress=False)
    with pytest.raises(WgpsError, match="not found"):
        train_vision(
            images, np.zeros((4, 18), dtype=np.float32), epochs=1, conv1_init=tmp_path / "none.pt", progress=False
        )
