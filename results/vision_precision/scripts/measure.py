"""Errors [cm] of vision nets on data sets: train/held-out split of their own set, and other sets (policy images)."""

import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

import wgps.policy.networks as _N

if os.environ.get("HEAD") == "linear":
    _N.points_head = lambda hidden=64: torch.nn.Sequential(torch.nn.Linear(_N.N_FEATURES, 18))
from wgps.config import WorldConfig, load_config
from wgps.policy.networks import VisionNet, images_to_tensor
from wgps.policy.vision import held_out_split, label_points_in_view, load_dataset, point_errors, split_stream

torch.set_num_threads(1)
cfg = load_config(WorldConfig, "configs/mdgps_primitives.toml", [])


def predict(net, images):
    with torch.no_grad():
        return torch.cat(
            [net.predict(images_to_tensor(images[i : i + 128])) for i in range(0, len(images), 128)]
        ).numpy()


def errs(net, images, labels, tag, extra=None):
    pred = predict(net, images).reshape(-1, 6, 3)
    lab = labels.reshape(-1, 6, 3)
    seen = label_points_in_view(cfg, labels)
    err, err_swap, seen_swap, centre = point_errors(pred, lab, seen)
    c3 = np.linalg.norm((pred[:, 3:] - lab[:, 3:]).mean(1), axis=-1)
    row = dict(
        set=tag,
        n=len(err),
        grip=100 * err[:, :3][seen[:, :3]].mean(),
        obj=100 * err[:, 3:][seen[:, 3:]].mean(),
        obj_swap=100 * err_swap[:, 3:][seen_swap[:, 3:]].mean(),
        centre_xy=100 * centre.mean(),
        centre_xy_med=100 * np.median(centre),
        centre_xy_p90=100 * np.percentile(centre, 90),
        centre_3d=100 * c3.mean(),
    )
    if extra is not None:
        for k, m in extra.items():
            row[f"centre_xy_{k}"] = 100 * centre[m].mean()
    print(" ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    return row


nets = [Path(p) for p in sys.argv[1].split(",")]
sets = [Path(p) for p in sys.argv[2].split(",")] if len(sys.argv) > 2 else []
for p in nets:
    saved = torch.load(p, map_location="cpu", weights_only=False)
    net = VisionNet(150)
    net.load_state_dict(saved["net"])
    net.eval()
    print(
        "==",
        p,
        {k: saved["metrics"].get(k) for k in ("test_object_error_cm", "test_gripper_error_cm", "train_seconds")},
    )
    images, labels = load_dataset(p.parent)
    test, train = held_out_split(len(images), split_stream(cfg.seed))
    sub = np.random.default_rng(0).choice(train, min(len(train), 1000), replace=False)
    errs(net, images[sub], labels[sub], "train(1000)")
    errs(net, images[test], labels[test], "held-out")
    for s in sets:
        im, lab = load_dataset(s)
        steps = np.concatenate(
            [np.load(s / n)["step"] for n in json.loads((s / "complete.json").read_text())["shards"]]
        )
        names = json.loads((s / "complete.json").read_text())["shards"]
        obj = np.concatenate([[n.split("_", 1)[1].rsplit("_", 1)[0]] * len(np.load(s / n)["labels"]) for n in names])
        prim = np.isin(obj, ["cylinder", "cube", "sphere"])
        errs(net, im, lab, s.name, {"prim": prim, "parts": ~prim, "t>=70": steps >= 70})
