"""How precisely a conv encoder's feature points locate the object: an MLP probe (64 -> 128 -> 128 -> 2) from
feature points to the grasp centre xy, fitted on a data set's training split, measured on held-out and other sets."""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from wgps.config import WorldConfig, load_config
from wgps.policy.networks import VisionNet, images_to_tensor
from wgps.policy.vision import held_out_split, load_dataset, split_stream

torch.set_num_threads(1)
torch.manual_seed(0)
cfg = load_config(WorldConfig, "configs/mdgps_primitives.toml", [])
src, data = Path(sys.argv[1]), Path(sys.argv[2])
others = [Path(p) for p in sys.argv[3].split(",")] if len(sys.argv) > 3 else []
saved = torch.load(src, map_location="cpu", weights_only=False)
if "net" in saved and any(k.startswith("head") for k in saved["net"]):
    enc = VisionNet(150)
    enc.load_state_dict(saved["net"])
    enc = enc.encoder
else:
    from wgps.policy.policy import load_policy

    pol, _ = load_policy(src)
    enc = pol.net.encoder
enc.eval()


def feats(images):
    with torch.no_grad():
        return torch.cat([enc(images_to_tensor(images[i : i + 128])) for i in range(0, len(images), 128)])


def centre(labels):
    return torch.as_tensor(labels.reshape(-1, 6, 3)[:, 3:, :2].mean(1))


images, labels = load_dataset(data)
test, train = held_out_split(len(images), split_stream(cfg.seed))
F = feats(images)
Y = centre(labels)
mu, sd = Y[train].mean(0), Y[train].std(0)
probe = torch.nn.Sequential(
    torch.nn.Linear(64, 128), torch.nn.ELU(), torch.nn.Linear(128, 128), torch.nn.ELU(), torch.nn.Linear(128, 2)
)
opt = torch.optim.Adam(probe.parameters(), 1e-3)
steps = 6000
sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
tr = torch.as_tensor(train)
for _ in range(steps):
    idx = tr[torch.randint(len(tr), (128,))]
    loss = ((probe(F[idx]) - (Y[idx] - mu) / sd) ** 2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()


def err(F, Y):
    with torch.no_grad():
        return 100 * (probe(F) * sd + mu - Y).norm(dim=-1).numpy()


e = err(F[train], Y[train])
print(f"{src.name}: probe centre xy train {e.mean():.2f} cm", end="")
e = err(F[test], Y[test])
print(f", held-out {e.mean():.2f} cm (median {np.median(e):.2f})", end="")
for o in others:
    im, lab = load_dataset(o)
    e = err(feats(im), centre(lab))
    names = json.loads((o / "complete.json").read_text())["shards"]
    obj = np.concatenate([[n.split("_", 1)[1].rsplit("_", 1)[0]] * len(np.load(o / n)["labels"]) for n in names])
    step = np.concatenate([np.load(o / n)["step"] for n in names])
    prim = np.isin(obj, ["cylinder", "cube", "sphere"])
    print(
        f", {o.name} {e.mean():.2f} cm (median {np.median(e):.2f}; primitives {e[prim].mean():.2f},"
        f" parts {e[~prim].mean():.2f}; t<30 {e[step < 30].mean():.2f},"
        f" 30-70 {e[(step >= 30) & (step < 70)].mean():.2f}, t>=70 {e[step >= 70].mean():.2f})",
        end="",
    )
    if len(sys.argv) > 4:
        for name in sorted(set(obj)):
            print(f"\n  {name}: {e[obj == name].mean():.2f}", end="")
print()
