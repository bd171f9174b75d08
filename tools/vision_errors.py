"""Where a pre-trained vision net errs on its own held-out images: per object, and per direction of
the grasping posture's closing.

    python tools/vision_errors.py runs/vision/dataset_<hash> [--seed 0]

Every net in the folder (``vision_*.pt``) is measured on the held-out tenth of the data set that its
training left out (the split of ``wgps.policy.vision.train_vision`` for the config's seed, which also
made the data set). Errors [cm] are over the points in the stage camera's image, in the label's finger
order and in the order nearer the prediction (``vision.finger_swap``). The closing table bins the
images by the angle between the posture's closing direction and the planner's preferred one: a
cylinder or a sphere closes along it (0 degrees), a box across its narrower faces, so a box's label
swaps its finger points where that angle passes 90 degrees, at a yaw the image cannot tell.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from wgps.config import WorldConfig, load_config
from wgps.grasp.planner import PREFERRED_CLOSING
from wgps.policy.networks import VisionNet, images_to_tensor
from wgps.policy.vision import held_out_split, label_points_in_view, load_dataset, point_errors, shard_object


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", type=Path, help="a data set folder of wgps.policy.vision (runs/vision/dataset_<hash>)")
    p.add_argument("--seed", type=int, default=0, help="the config's seed that made the data set")
    args = p.parse_args()
    images, labels = load_dataset(args.dataset)
    names = json.loads((args.dataset / "complete.json").read_text())["shards"]
    objects = []
    for name in names:  # in load order
        with np.load(args.dataset / name) as z:
            objects += [shard_object(name)] * len(z["labels"])
    test, _ = held_out_split(len(images), np.random.default_rng(args.seed))
    label = labels[test].reshape(-1, 6, 3).astype(np.float64)
    seen = label_points_in_view(load_config(WorldConfig), labels[test])
    objects = np.array(objects)[test]
    closing = label[:, 4, :2] - label[:, 5, :2]
    cos = np.abs(closing @ PREFERRED_CLOSING[:2]) / np.linalg.norm(closing, axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))  # 0-90: the finger order flips past 90
    for path in sorted(args.dataset.glob("vision_*.pt")):
        saved = torch.load(path, map_location="cpu", weights_only=False)
        net = VisionNet(images.shape[1])
        net.load_state_dict(saved["net"])
        with torch.no_grad():
            pred = np.concatenate(
                [net.predict(images_to_tensor(images[test[i : i + 64]])).numpy() for i in range(0, len(test), 64)]
            ).reshape(-1, 6, 3)
        err, err_swap, seen_swapped, centre = point_errors(pred, label, seen)
        err, err_swap, centre = 100 * err, 100 * err_swap, 100 * centre  # [cm]
        own = {k: round(saved["metrics"][k], 2) for k in ("test_gripper_error_cm", "test_object_error_cm")}
        print(f"\n## {path.name} (as trained: {own})\n")
        print(
            "| object | images | object points [cm] | either finger order [cm] | centre, table plane [cm] "
            "| gripper points [cm] |"
        )
        print("|---|---|---|---|---|---|")
        rows = [(o, objects == o) for o in sorted(set(objects))] + [("all", np.ones(len(test), bool))]
        for name, m in rows:
            o, g = seen[m][:, 3:], seen[m][:, :3]
            print(
                f"| {name} | {m.sum()} | {err[m][:, 3:][o].mean():.2f} "
                f"| {err_swap[m][:, 3:][seen_swapped[m][:, 3:]].mean():.2f} | {centre[m].mean():.2f} "
                f"| {err[m][:, :3][g].mean():.2f} |"
            )
        print("\n| closing against the preferred [deg] | images | finger points [cm] | either finger order [cm] |")
        print("|---|---|---|---|")
        for lo in range(0, 90, 15):
            m = (angle >= lo) & (angle < lo + 15) if lo < 75 else angle >= lo
            if m.any():
                print(f"| {lo}-{lo + 15} | {m.sum()} | {err[m][:, 4:].mean():.2f} | {err_swap[m][:, 4:].mean():.2f} |")


if __name__ == "__main__":
    main()
