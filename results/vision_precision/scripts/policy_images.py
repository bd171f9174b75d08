"""Render a policy's own rollout images with true labels (the 6 points), on dev objects in random colours."""

import json
import sys
import time
from pathlib import Path

import numpy as np

from wgps.config import with_object
from wgps.cost import EEF
from wgps.policy.policy import load_policy
from wgps.sampling import sample
from wgps.scene.parts import expand_objects
from wgps.seeds import stream
from wgps.world import World, random_colours, random_conditions

policy_path, out = Path(sys.argv[1]), Path(sys.argv[2])
objects = sys.argv[3].split(",")
per_object = int(sys.argv[4]) if len(sys.argv) > 4 else 4
share = float(sys.argv[5]) if len(sys.argv) > 5 else 1.0
steps = list(range(0, 100, 6)) + [99]
policy, cfg = load_policy(policy_path)
rng = stream(cfg.seed, "vision", 7)
out.mkdir(parents=True, exist_ok=True)
names = expand_objects(objects)
shards = []
t0 = time.time()
for i, name in enumerate(names):
    world = World(with_object(cfg, name), num_worlds=per_object)
    world.set_object_colours(random_colours(per_object, share, rng) if share > 0 else None)
    cond = random_conditions(per_object, 0.05, rng)
    s = sample(world, policy, cond, np.zeros(per_object, int), rng, noisy=False, render=True)
    tgt = world.target_points.reshape(per_object, 1, 9)
    x = s.x[:, steps]
    grip = x[..., EEF] + tgt  # [W, S, 9]
    labels = np.concatenate([grip, np.broadcast_to(tgt, grip.shape)], -1).reshape(-1, 18)
    images = s.obs_image[:, steps].reshape(-1, *s.obs_image.shape[2:])
    p = out / f"{i:03d}_{Path(name).stem}_00000.npz"
    np.savez_compressed(p, images=images, labels=labels.astype(np.float32), step=np.tile(steps, per_object))
    shards.append(p.name)
    print(name, f"{time.time() - t0:.0f}s", flush=True)
(out / "complete.json").write_text(json.dumps({"images": len(shards) * per_object * len(steps), "shards": shards}))
