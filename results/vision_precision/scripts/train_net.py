"""Train a vision net on a data set folder with the primitives config's recipe (mask_unseen), saving it there."""

import os
import sys
import time
from pathlib import Path

import torch

import wgps.policy.networks as _N

if os.environ.get("HEAD") == "linear":
    _N.points_head = lambda hidden=64: torch.nn.Sequential(torch.nn.Linear(_N.N_FEATURES, 18))
from wgps.config import WorldConfig, load_config
from wgps.policy.vision import label_points_in_view, load_dataset, train_vision

torch.set_num_threads(1)
data, epochs, tag = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
cfg = load_config(WorldConfig, "configs/mdgps_primitives.toml", [])
images, labels = load_dataset(data)
visible = label_points_in_view(cfg, labels)
t = time.perf_counter()
net, m = train_vision(images, labels, epochs, cfg.vision.batch_size, cfg.vision.lr, seed=cfg.seed, visible=visible)
m["train_seconds"] = time.perf_counter() - t
m["images"] = len(images)
torch.save({"net": net.state_dict(), "metrics": m}, data / f"vision_{tag}.pt")
print({k: v for k, v in m.items() if k != "train_loss"})
