"""The vision net of the primitives config with 70 generated parts of the dev/test families (seed 5) added."""

import dataclasses
import glob
import sys

import torch

from wgps.config import WorldConfig, load_config
from wgps.policy.vision import dataset_dir, pretrained_vision

torch.set_num_threads(1)
images, epochs = int(sys.argv[1]), int(sys.argv[2])
cfg = load_config(WorldConfig, "configs/mdgps_primitives.toml", [])
objs = list(cfg.vision.objects) + sorted(glob.glob("scenes/parts/shapes/*.usda"))
cfg = dataclasses.replace(cfg, vision=dataclasses.replace(cfg.vision, objects=objs, images=images, epochs=epochs))
print(dataset_dir(cfg), flush=True)
net, m, s = pretrained_vision(cfg)
print({k: v for k, v in m.items() if k != "train_loss"}, s)
