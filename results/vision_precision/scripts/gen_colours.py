"""The vision data set with a share of its objects in random colours (a generator of its own), written before
vision.random_colours was back in the code:

    python gen_colours.py IMAGES SHARE OUT [shapes]

``shapes``: the primitives config's objects plus the 70 parts of parts-shapes.
"""

import dataclasses
import glob
import sys
from pathlib import Path

import numpy as np

import wgps.policy.vision as V
from wgps.config import WorldConfig, load_config
from wgps.world import World, random_colours

n, share, out = int(sys.argv[1]), float(sys.argv[2]), Path(sys.argv[3])
cfg = load_config(WorldConfig, "configs/mdgps_primitives.toml", [])
if sys.argv[4:] == ["shapes"]:
    objects = list(cfg.vision.objects) + sorted(glob.glob("scenes/parts/shapes/*.usda"))
    cfg = dataclasses.replace(cfg, vision=dataclasses.replace(cfg.vision, objects=objects))
crng = np.random.default_rng(12345)


class ColourWorld(World):
    def reset(self, *a, **k):
        if hasattr(self, "camera"):  # World.__init__ resets before its camera exists
            self.set_object_colours(random_colours(self.num_worlds, share, crng))
        return super().reset(*a, **k)


V.World = ColourWorld
V.generate_dataset(cfg, n, out, seed=cfg.seed, key=5)
