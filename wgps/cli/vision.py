"""Render the vision data set and pre-train the conv net; measure it on new parts or per object.

    wgps vision [--config configs/world.toml] [--images 3000] [--epochs 40] [--out DIR] [--seed N]
                [--check duck,nut,path/to/part.stl] [--check-policy POLICY [--rollouts 4] [--check-colours 1]]
                [--errors DATASET] [--section.key VALUE ...]

Without ``--errors``: the data set and the net of the config (``vision.*``), made once and kept under
``vision.dir`` (``--out``), as training makes them; its held-out errors are printed. ``--check``
then measures the net on freshly rendered images of other objects (names, mesh paths, part sets: parts
it may never have seen), ``--check-images`` each. ``--check-policy POLICY`` measures it instead on the
images a policy sees while it acts: ``--rollouts`` noise-free rollouts of that policy per ``--check``
object (default: the dev split's primitives and ``parts-dev``), a ``--check-colours`` share in a random
colour as in training, every 6th step kept; the table adds rows per phase of the rollout (start, reach, at
the grasp), where the arm comes over the object and the fingers in front of it.

``--errors DATASET`` (a data set folder, ``runs/vision/dataset_<hash>``) instead measures where the
nets already trained on it err, on the held-out tenth of the data set their training left out (the
split of the config's seed, ``--seed``, which also made the data set): every ``vision_*.pt`` in the
folder, per object and per direction of the grasping posture's closing. Errors [cm] are over the points
in the stage camera's image, in the label's finger order and in the order nearer the prediction
(``vision.finger_swap``). The closing table bins the images by the angle between the posture's closing
direction and the planner's preferred one: a cylinder or a sphere closes along it (0 degrees), a box
across its narrower faces, so a box's label swaps its finger points where that angle passes 90
degrees, at a yaw the image cannot tell.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from wgps.config import WorldConfig, load_config
from wgps.cores import learner_threads
from wgps.errors import WgpsError
from wgps.files import writable_folder

SHARED = {"config": "configs/world.toml", "seed": None, "out": None}
OVERRIDES = True


def add_arguments(p) -> None:
    p.add_argument("--images", type=int, default=None, help="dataset size (vision.images)")
    p.add_argument("--epochs", type=int, default=None, help="training epochs (vision.epochs)")
    p.add_argument("--conv1-init", type=Path, default=None, help="first-layer weights file (vision.conv1_init)")
    p.add_argument(
        "--check",
        default="",
        help="then measure the net on new images of these objects (names, mesh paths, part sets), e.g. "
        "duck,nut,mechanical_part or your own part",
    )
    p.add_argument("--check-images", type=int, default=50, help="images per checked object")
    p.add_argument(
        "--check-policy",
        type=Path,
        default=None,
        metavar="POLICY",
        help="check on the images of this policy's own rollouts instead (a policy.pt or its run folder), on the "
        "--check objects (default: the dev split's primitives and parts-dev)",
    )
    p.add_argument("--rollouts", type=int, default=4, help="--check-policy: rollouts per object")
    p.add_argument(
        "--check-colours", type=float, default=1.0, help="--check-policy: share of the rollouts in a random colour"
    )
    p.add_argument(
        "--errors",
        type=Path,
        default=None,
        metavar="DATASET",
        help="only measure the nets in this data set folder on its held-out images, per object and closing",
    )
    # --out is vision.dir: the data set and net folder (default: the config's)


def run(args) -> int:
    # deferred: torch loads only when the command runs, not for --help
    import torch

    overrides = list(args.overrides)
    if args.out is not None:
        writable_folder(args.out, "--out")
    for flag, key in (
        (args.images, "images"),
        (args.epochs, "epochs"),
        (args.out, "dir"),
        (args.conv1_init, "conv1_init"),
    ):
        if flag is not None:
            overrides.append(f"vision.{key}={flag}")
    torch.set_num_threads(learner_threads())
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    cfg = load_config(WorldConfig, args.config, overrides)
    if args.errors is not None:
        return dataset_errors(cfg, args.errors)
    # deferred: the simulator (Warp) loads only to render or train
    from wgps.policy.vision import check_objects, pretrained_vision

    net, metrics, seconds = pretrained_vision(cfg)
    every = metrics.get("test_gripper_error_all_cm")
    print(
        f"vision net: held-out error gripper {metrics['test_gripper_error_cm']:.2f} cm"
        + (f" (points in the image; {every:.2f} cm over all)" if every is not None else "")
        + f", object "
        f"{metrics['test_object_error_cm']:.2f} cm"
        + (
            f" ({metrics['test_object_error_swap_cm']:.2f} cm taking the finger points in either order) "
            if "test_object_error_swap_cm" in metrics
            else " "
        )
        + f"({metrics['images']} images; dataset {seconds['dataset']:.0f} s, training "
        f"{metrics['train_seconds']:.0f} s); kept in {cfg.vision.dir}"
    )
    rows = None
    if args.check_policy is not None:
        # deferred: as above
        from wgps.evaluate.splits import SPLITS
        from wgps.policy.policy import load_policy
        from wgps.policy.vision import policy_images, shard_errors

        policy, _ = load_policy(args.check_policy)
        objects = (args.check or SPLITS["dev"].objects).split(",")
        with tempfile.TemporaryDirectory() as tmp:
            shards = policy_images(policy, cfg, objects, args.rollouts, Path(tmp), args.check_colours)
            rows = shard_errors(net, cfg, shards)
    elif args.check:
        with tempfile.TemporaryDirectory() as tmp:
            rows = check_objects(net, cfg, args.check.split(","), args.check_images, Path(tmp))
    if rows:
        print(
            "| object | images | gripper error [cm] | object error [cm] | object error, either finger order [cm] "
            "| object centre, table plane [cm] | its 90th percentile [cm] |"
        )
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['object']} | {r['images']} | {r['gripper_error_cm']:.2f} | {r['object_error_cm']:.2f} "
                f"| {r['object_error_swap_cm']:.2f} | {r['object_centre_xy_cm']:.2f} "
                f"| {r['object_centre_xy_p90_cm']:.2f} |"
            )
    return 0


def dataset_errors(cfg, dataset: Path) -> int:
    """``--errors``: the tables of every net in ``dataset`` on its held-out images."""

    # deferred: torch loads only when the command runs, not for --help
    import torch

    # deferred: as above
    from wgps.grasp.planner import PREFERRED_CLOSING
    from wgps.policy.networks import VisionNet, images_to_tensor
    from wgps.policy.vision import (
        held_out_split,
        label_points_in_view,
        load_dataset,
        point_errors,
        shard_object,
        split_stream,
    )

    if not (dataset / "complete.json").is_file():
        raise WgpsError(f"--errors {dataset}: not a complete vision data set (no complete.json)")
    images, labels = load_dataset(dataset)
    names = json.loads((dataset / "complete.json").read_text())["shards"]
    objects = []
    for name in names:  # in load order
        with np.load(dataset / name) as z:
            objects += [shard_object(name)] * len(z["labels"])
    test, _ = held_out_split(len(images), split_stream(cfg.seed))
    label = labels[test].reshape(-1, 6, 3).astype(np.float64)
    seen = label_points_in_view(cfg, labels[test])
    objects = np.array(objects)[test]
    closing = label[:, 4, :2] - label[:, 5, :2]
    cos = np.abs(closing @ PREFERRED_CLOSING[:2]) / np.linalg.norm(closing, axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))  # 0-90: the finger order flips past 90
    nets = sorted(dataset.glob("vision_*.pt"))
    if not nets:
        raise WgpsError(f"--errors {dataset}: no trained net (vision_*.pt) in the folder")
    for path in nets:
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
    return 0
