"""Vision pre-training: a rendered dataset of primitive shapes with the arm at random or reaching, and the net.

    wgps vision [--config configs/world.toml] [--images 3000] [--epochs 40]
                [--out runs/vision] [--conv1-init PATH] [--seed S]   (or --vision.KEY VALUE)

The dataset: each image shows one object of ``vision.objects`` (by default the three catalogue
primitives and the generated primitives of varied size, ``parts-primitives``, the images split
evenly between them) at a random placement on the table, and the arm either at a random
configuration near its initial pose or, like the policy's own images, part of the way from there
to the object's grasping posture (:data:`REACH_FRACTION` of the images); the label is the gripper's
3 points and the object's 3 grasp-posture points in the world [m] (as the state encodes them); with
``vision.mask_unseen`` the points outside the image (mostly the gripper's) take no part in training.
It is written once as .npz shards under ``<vision.dir>/dataset_<hash>`` and reused; so is the
trained net (see :func:`pretrained_vision`).

The study initialised the first conv layer from an ImageNet-trained Inception-v3; no weights can
be downloaded here, so the layer starts random unless ``--conv1-init`` names a file holding a
[32, 3, k, k] tensor (a ``torch.save`` of a tensor or of a dict with key ``"weight"``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from wgps.config import WorldConfig, resolve_path, to_dict, with_object
from wgps.cost import EEF
from wgps.errors import WgpsError
from wgps.files import atomic_output, atomic_write
from wgps.ik import solve_tool_ik
from wgps.policy.networks import VisionNet, images_to_tensor
from wgps.sampling import sample
from wgps.scene.parts import expand_objects
from wgps.scene.stage import load_task
from wgps.seeds import stream
from wgps.world import World, random_colours, random_conditions

#: Half-ranges [rad] of the random arm configurations around the initial pose.
ARM_SPREAD = np.array([0.25, 0.2, 0.25, 0.3, 0.3, 0.3, 1.0])
#: Share of the images whose arm is on the way to the grasping posture (a uniform fraction of the
#: joint-space path from the initial pose to the IK solution, plus REACH_NOISE x ARM_SPREAD noise).
REACH_FRACTION = 0.5
REACH_NOISE = 0.25
#: The vision streams (:func:`wgps.seeds.stream` keys): the pre-training data set, its held-out split,
#: the images of :func:`check_objects`, and the rollouts of :func:`policy_images`.
DATASET_STREAM, SPLIT_STREAM, CHECK_STREAM, POLICY_STREAM = 0, 1, 2, 3
#: The sub-stream (of a data set's stream) that draws its objects' colours (``vision.random_colours``).
COLOUR_SUBSTREAM = 1
#: Time steps of a policy's rollout whose images :func:`policy_images` keeps: every 6th, and the last.
POLICY_STEPS = (*range(0, 100, 6), 99)
#: Half-range [m] of the random object placements.
PLACE_SPREAD = 0.12
#: The label's 6 points with each triple's finger points swapped (the gripper's 1 and 2, the grasping
#: posture's 4 and 5): the same parallel-gripper grasp turned half a turn about its approach.
FINGER_SWAP = [0, 2, 1, 3, 5, 4]


def generate_dataset(
    cfg: WorldConfig,
    n_images: int,
    out: Path,
    batch: int = 50,
    seed: int = 0,
    progress: bool = True,
    key: int = DATASET_STREAM,
) -> list[Path]:
    """Render ``n_images`` labelled images of ``cfg.vision.objects`` into .npz shards (one per object and
    batch), drawn from the vision stream ``key`` of ``seed`` (:mod:`wgps.seeds`), a ``vision.random_colours``
    share with the object in a random colour (from its sub-stream :data:`COLOUR_SUBSTREAM`); returns the
    shards."""

    out.mkdir(parents=True, exist_ok=True)
    rng = stream(seed, "vision", key)
    share = cfg.vision.random_colours
    colour_rng = stream(seed, "vision", key, COLOUR_SUBSTREAM)
    objects = expand_objects(cfg.vision.objects)
    per_object = [n_images // len(objects) + (i < n_images % len(objects)) for i in range(len(objects))]
    shards = []
    bar = None
    if progress:
        bar = tqdm(total=n_images, desc="rendering dataset", unit="img")
    for i, (name, count) in enumerate(zip(objects, per_object)):
        if count == 0:
            continue
        ocfg = with_object(cfg, name)
        W = min(batch, count)
        world = World(ocfg, num_worlds=W)
        lo, hi = world.joint_limits[:, 0] + 0.05, world.joint_limits[:, 1] - 0.05
        done = 0
        while done < count:
            n = min(W, count - done)
            world.reset(random_conditions(W, PLACE_SPREAD, rng))
            if share > 0:
                world.set_object_colours(random_colours(W, share, colour_rng))
            spread = rng.uniform(-1.0, 1.0, (W, 7)) * ARM_SPREAD
            q = world.initial_q + spread
            reach = rng.uniform(0.0, 1.0, W) < REACH_FRACTION
            if reach.any():
                q_grasp = solve_tool_ik(world, np.stack([g.tool_pose for g in world.grasps]))
                s = rng.uniform(0.0, 1.0, (W, 1))
                q_reach = world.initial_q + s * (q_grasp - world.initial_q) + REACH_NOISE * spread
                q = np.where(reach[:, None], q_reach, q)
            q = np.clip(q, lo, hi)
            world.set_arm(q)
            images = world.render()[:n]
            labels = np.concatenate(
                [world.points_at(world.hand_poses()).reshape(W, 9), world.target_points.reshape(W, 9)], axis=1
            )[:n]
            path = out / f"{i:03d}_{Path(name).stem}_{done:05d}.npz"
            with atomic_output(path) as tmp:
                np.savez_compressed(tmp, images=images, labels=labels.astype(np.float32))
            shards.append(path)
            done += n
            if bar:
                bar.update(n)
    if bar:
        bar.close()
    atomic_write(out / "complete.json", json.dumps({"images": n_images, "shards": [p.name for p in shards]}))
    return shards


def policy_images(
    policy,
    cfg: WorldConfig,
    objects: list[str],
    per_object: int,
    out: Path,
    colour_share: float = 1.0,
    spread: float = 0.05,
    progress: bool = True,
) -> list[Path]:
    """Images of ``policy``'s own noise-free rollouts with their true labels, as .npz shards like
    :func:`generate_dataset`'s (plus ``step`` [N], each image's time step, :data:`POLICY_STEPS`).

    ``per_object`` rollouts of each of ``objects`` at placements like the evaluation's (offsets up to
    ``spread`` m, any yaw), a ``colour_share`` of them in a random colour, all drawn from the vision
    stream :data:`POLICY_STREAM` of ``cfg.seed``. The label is the data set's: the gripper's 3 points at
    that step and the grasping posture's 3 points on the true object [m]. So the images show what the
    policy sees while it acts: its own arm over, beside and around the object, the fingers in front of it.
    """

    out.mkdir(parents=True, exist_ok=True)
    rng = stream(cfg.seed, "vision", POLICY_STREAM)
    steps = np.array(POLICY_STEPS)
    shards = []
    names = expand_objects(objects)
    bar = tqdm(total=len(names), desc="policy rollouts", unit="object") if progress else None
    for i, name in enumerate(names):
        world = World(with_object(cfg, name), num_worlds=per_object)
        world.set_object_colours(random_colours(per_object, colour_share, rng))
        placements = random_conditions(per_object, spread, rng)
        s = sample(world, policy, placements, np.zeros(per_object, dtype=int), rng, noisy=False, render=True)
        targets = world.target_points.reshape(per_object, 1, 9)
        gripper = s.x[:, steps][..., EEF] + targets  # the state's eef terms are gripper minus target points
        labels = np.concatenate([gripper, np.broadcast_to(targets, gripper.shape)], axis=-1).reshape(-1, 18)
        path = out / f"{i:03d}_{Path(name).stem}_00000.npz"
        with atomic_output(path) as tmp:
            np.savez_compressed(
                tmp,
                images=s.obs_image[:, steps].reshape(-1, *s.obs_image.shape[2:]),
                labels=labels.astype(np.float32),
                step=np.tile(steps, per_object),
            )
        shards.append(path)
        if bar:
            bar.update(1)
    if bar:
        bar.close()
    images = per_object * len(steps) * len(shards)
    atomic_write(out / "complete.json", json.dumps({"images": images, "shards": [p.name for p in shards]}))
    return shards


def load_dataset(out: Path) -> tuple[np.ndarray, np.ndarray]:
    manifest = out / "complete.json"
    if not manifest.is_file():
        raise WgpsError(f"no complete dataset in {out}")
    images, labels = [], []
    name = manifest.name
    try:
        for name in json.loads(manifest.read_text())["shards"]:
            with np.load(out / name) as z:
                images.append(z["images"])
                labels.append(z["labels"])
    except Exception as exc:  # noqa: BLE001 -- a damaged file shows as any of numpy's, zipfile's or json's errors
        raise WgpsError(
            f"the vision data set {out} is damaged ({name}: {type(exc).__name__}): delete the folder to render it again"
        ) from None
    return np.concatenate(images), np.concatenate(labels)


def nearer_finger_order(pred: np.ndarray, label: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``label`` [N, 6, 3] and ``seen`` [N, 6] with each triple's finger points in the order nearer ``pred``
    [N, 6, 3] over its points in view (see :data:`FINGER_SWAP`)."""
    label, seen = label.copy(), seen.copy()
    ordered = np.linalg.norm(pred - label, axis=-1) * seen
    swapped = np.linalg.norm(pred - label[:, FINGER_SWAP], axis=-1) * seen[:, FINGER_SWAP]
    for t in (slice(0, 3), slice(3, 6)):
        better = swapped[:, t].sum(1) < ordered[:, t].sum(1)
        label[better, t] = label[:, FINGER_SWAP][better, t]
        seen[better, t] = seen[:, FINGER_SWAP][better, t]
    return label, seen


def point_errors(
    pred: np.ndarray, label: np.ndarray, seen: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Errors [m] of ``pred`` against ``label`` [N, 6, 3]: per point in the label's finger order [N, 6], per
    point in the order nearer ``pred`` [N, 6] with its ``seen`` flags [N, 6], and of the grasp centre (the
    mean object point) in the table plane [N]."""
    err = np.linalg.norm(pred - label, axis=-1)
    label_swap, seen_swap = nearer_finger_order(pred, label, seen)
    err_swap = np.linalg.norm(pred - label_swap, axis=-1)
    centre = np.linalg.norm((pred[:, 3:] - label[:, 3:]).mean(axis=1)[:, :2], axis=-1)
    return err, err_swap, seen_swap, centre


def shard_object(name: str) -> str:
    """The object of a data set shard, named ``<object index>_<object>_<first image>[.npz]``."""
    return Path(name).stem.split("_", 1)[1].rsplit("_", 1)[0]


def load_conv1(net, path: Path) -> None:

    if not path.is_file():
        raise WgpsError(f"--conv1-init file not found: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- any unreadable file is the user's to see
        raise WgpsError(f"cannot read first-layer weights {path}: {exc}") from None
    weight = obj["weight"] if isinstance(obj, dict) else obj
    conv1 = net.encoder.conv[0]
    if tuple(weight.shape) != tuple(conv1.weight.shape):
        raise WgpsError(
            f"first-layer weights {path} have shape {tuple(weight.shape)}, expected {tuple(conv1.weight.shape)}"
        )
    with torch.no_grad():
        conv1.weight.copy_(weight)


def split_stream(seed: int) -> np.random.Generator:
    """The stream that draws a vision training's held-out images (:func:`held_out_split`)."""
    return stream(seed, "vision", SPLIT_STREAM)


def held_out_split(n_images: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(held-out, training) image indices: a tenth held out, drawn by ``rng`` (:func:`split_stream`)."""
    order = rng.permutation(n_images)
    n_test = max(1, n_images // 10)
    return order[:n_test], order[n_test:]


def train_vision(
    images: np.ndarray,
    labels: np.ndarray,
    epochs: int,
    batch_size: int = 64,
    lr: float = 1e-3,
    seed: int = 0,
    conv1_init: Path | None = None,
    progress: bool = True,
    bf16: bool = False,
    visible: np.ndarray | None = None,
    finger_swap: bool = False,
):
    """Train :class:`VisionNet` (Adam with a cosine-decayed rate, MSE on normalised labels); returns (net,
    metrics with held-out error [cm], measured in float32 as the policy runs the layers).

    ``bf16`` trains the conv layers in bfloat16 (see :class:`~wgps.policy.networks.ConvEncoder`).
    ``visible`` [N, 6] bool marks the label points the image shows; the others add nothing to the loss or
    to the held-out errors (``test_gripper_error_all_cm`` keeps the error over every gripper point).
    ``finger_swap`` lets the loss take each triple's finger points in either order (see
    :data:`FINGER_SWAP`); the ``*_swap_cm`` errors are measured so, the others in the label's order.
    """

    torch.manual_seed(seed)
    rng = split_stream(seed)
    test, train = held_out_split(len(images), rng)
    n_test = len(test)
    net = VisionNet(images.shape[1])
    if conv1_init is not None:
        load_conv1(net, conv1_init)
    y = torch.as_tensor(labels)
    # Per label coordinate [N, 18]: 1 where its point is in the image (or no mask is given), else 0.
    weight = torch.ones_like(y) if visible is None else torch.as_tensor(np.repeat(visible, 3, axis=1), dtype=y.dtype)
    # The ELU output cannot go below -1: scale labels into (0, 1) rather than to zero mean, unit variance.
    # Over the points in view only, so the points out of view play no part in training at all.
    seen_train = weight[train] > 0
    inf = torch.tensor(float("inf"), dtype=y.dtype)
    lo = torch.where(seen_train, y[train], inf).min(0).values
    hi = torch.where(seen_train, y[train], -inf).max(0).values
    never = ~seen_train.any(0)
    lo[never], hi[never] = y[train][:, never].min(0).values, y[train][:, never].max(0).values
    swap = torch.as_tensor(np.ravel([[3 * k, 3 * k + 1, 3 * k + 2] for k in FINGER_SWAP]))  # [18]
    if finger_swap:  # either finger's label may land on either output: one scale for both
        lo, hi = torch.minimum(lo, lo[swap]), torch.maximum(hi, hi[swap])
    span = (hi - lo) + 1e-3
    net.label_mean.copy_(lo - 0.1 * span)
    net.label_std.copy_(1.2 * span)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    # Cosine decay to zero over the whole run: at a constant rate the loss stalls at several cm.
    steps = max(1, epochs * math.ceil(len(train) / batch_size))
    schedule = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1.0 + math.cos(math.pi * min(k, steps) / steps)))
    losses = []
    epochs_iter = range(epochs)
    if progress:
        epochs_iter = tqdm(epochs_iter, desc="vision pre-training", unit="epoch")
    for _ in epochs_iter:
        rng.shuffle(train)
        total = 0.0
        for i in range(0, len(train), batch_size):
            idx = train[i : i + batch_size]
            pred = net(images_to_tensor(images[idx]), bf16)
            w = weight[idx]
            sq = w * (pred - (y[idx] - net.label_mean) / net.label_std) ** 2  # [B, 18]
            if finger_swap:
                sq_swapped = w[:, swap] * (pred - (y[idx][:, swap] - net.label_mean) / net.label_std) ** 2
                sq = torch.minimum(sq.reshape(-1, 2, 9).sum(-1), sq_swapped.reshape(-1, 2, 9).sum(-1))
            loss = sq.sum() / w.sum().clamp(min=1.0)
            opt.zero_grad()
            loss.backward()
            opt.step()
            schedule.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / len(train))
    with torch.no_grad():
        pred = torch.cat([net.predict(images_to_tensor(images[test[i : i + 64]])) for i in range(0, len(test), 64)])
        err = (pred - y[test]).reshape(-1, 6, 3).norm(dim=-1)  # per point [m]
    seen = weight[test, ::3] > 0  # [n_test, 6]
    label_swap, seen_swap = nearer_finger_order(
        pred.numpy().reshape(-1, 6, 3), y[test].numpy().reshape(-1, 6, 3), seen.numpy()
    )
    err_swap = np.linalg.norm(pred.numpy().reshape(-1, 6, 3) - label_swap, axis=-1)
    metrics = {
        "train_loss": losses,
        "test_images": int(n_test),
        "test_gripper_error_cm": float(100 * err[:, :3][seen[:, :3]].mean()),
        "test_object_error_cm": float(100 * err[:, 3:][seen[:, 3:]].mean()),
        "test_gripper_error_swap_cm": float(100 * err_swap[:, :3][seen_swap[:, :3]].mean()),
        "test_object_error_swap_cm": float(100 * err_swap[:, 3:][seen_swap[:, 3:]].mean()),
        "test_gripper_error_all_cm": float(100 * err[:, :3].mean()),
        "test_gripper_seen_share": float(seen[:, :3].float().mean()),
    }
    return net, metrics


def label_points_in_view(cfg: WorldConfig, labels: np.ndarray, camera=None) -> np.ndarray:
    """[N, 6] bool: which of the 6 points of each label [N, 18] lie inside the image of ``camera`` (a
    :class:`~wgps.scene.stage.CameraSpec`; default: the stage's, read from ``cfg.scene``)."""
    if camera is None:
        camera = load_task(cfg.scene).camera
    return camera.in_view(labels.reshape(len(labels), 6, 3), cfg.camera.width / cfg.camera.height)


def bf16_native() -> bool:
    """Whether this CPU runs bfloat16 natively (AMX or AVX512-BF16); elsewhere it is emulated, and slower."""

    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def _key(*parts) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:10]


def dataset_dir(cfg: WorldConfig) -> Path:
    """``<vision.dir>/dataset_<hash>``: the hash of every setting that makes the dataset's images and labels."""

    v = cfg.vision
    root = resolve_path(v.dir)
    # The stage file's bytes, not only its path: an edited camera, table or light makes other images.
    stage_bytes = resolve_path(cfg.scene.stage).read_bytes()
    scene = {k: to_dict(getattr(cfg, k)) for k in ("sim", "gripper", "camera")} | {
        "stage": cfg.scene.stage,
        "stage_sha1": hashlib.sha1(stage_bytes).hexdigest(),
        "seed": cfg.seed,
        "stream": ("vision", DATASET_STREAM),
    }
    scene["sim"].pop("graph_capture")  # how the substeps are launched changes no number
    dataset = (v.images, scene, ARM_SPREAD.tolist(), PLACE_SPREAD, v.objects, REACH_FRACTION, REACH_NOISE)
    if v.random_colours > 0:  # the own-colour data sets keep their names
        dataset += (("random_colours", v.random_colours),)
    return root / f"dataset_{_key(*dataset)}"


def pretrained_vision(cfg: WorldConfig, progress: bool = True):
    """The pre-trained :class:`VisionNet` for ``cfg.vision``, made (dataset, then training) only once.

    Both are kept under ``cfg.vision.dir``, named by a hash of the settings that make them, so
    every training set of a study reuses them. Returns (net, metrics, seconds spent now).
    """

    v = cfg.vision
    data_dir = dataset_dir(cfg)
    conv1 = Path(v.conv1_init) if v.conv1_init else None
    bf16 = v.precision == "bf16" or (v.precision == "auto" and bf16_native())
    recipe = (v.epochs, v.batch_size, v.lr, str(conv1), "cosine", bf16)
    if v.mask_unseen:  # the nets trained before the mask keep their names
        recipe += ("mask_unseen",)
    if v.finger_swap:
        recipe += ("finger_swap",)
    net_path = data_dir / f"vision_{_key(*recipe)}.pt"
    seconds = {"dataset": 0.0, "vision": 0.0}
    t0 = time.perf_counter()
    if not (data_dir / "complete.json").is_file():
        generate_dataset(cfg, v.images, data_dir, seed=cfg.seed, progress=progress)
        seconds["dataset"] = time.perf_counter() - t0
    if net_path.is_file():
        net = VisionNet(cfg.camera.height)
        try:
            saved = torch.load(net_path, map_location="cpu", weights_only=False)
            net.load_state_dict(saved["net"])
        except Exception as exc:  # noqa: BLE001 -- a damaged or foreign file shows as any of torch's errors
            raise WgpsError(
                f"the vision net {net_path} is damaged or of another version ({type(exc).__name__}): "
                "delete it to train it again"
            ) from None
        return net, saved["metrics"], seconds
    images, labels = load_dataset(data_dir)
    visible = label_points_in_view(cfg, labels) if v.mask_unseen else None
    t1 = time.perf_counter()
    net, metrics = train_vision(
        images,
        labels,
        v.epochs,
        v.batch_size,
        v.lr,
        seed=cfg.seed,
        conv1_init=conv1,
        progress=progress,
        bf16=bf16,
        visible=visible,
        finger_swap=v.finger_swap,
    )
    seconds["vision"] = time.perf_counter() - t1
    metrics.update(images=int(len(images)), train_seconds=seconds["vision"], bf16=bf16)
    buf = io.BytesIO()
    torch.save({"net": net.state_dict(), "metrics": metrics}, buf)
    atomic_write(net_path, buf.getvalue())
    atomic_write(net_path.with_suffix(".json"), json.dumps(metrics, indent=1))
    return net, metrics, seconds


def check_objects(
    net, cfg: WorldConfig, objects: list[str], images: int, out: Path, progress: bool = True
) -> list[dict]:
    """The net's error on freshly rendered images of each of ``objects`` in its own colour (parts it may
    never have seen): :func:`shard_errors` of ``images`` data set images per object."""

    ccfg = dataclasses.replace(cfg, vision=dataclasses.replace(cfg.vision, objects=objects, random_colours=0.0))
    # Another stream than the training set's: other placements and arm configurations.
    n = images * len(expand_objects(objects))
    shards = generate_dataset(ccfg, n, out, seed=cfg.seed, progress=progress, key=CHECK_STREAM)
    return shard_errors(net, cfg, shards)


#: The phases of a rollout :func:`shard_errors` reports apart: (name, first step, step past the last).
PHASES = (("start, t < 30", 0, 30), ("reach, 30 <= t < 70", 30, 70), ("at the grasp, t >= 70", 70, 10**9))


def shard_errors(net, cfg: WorldConfig, shards: list[Path]) -> list[dict]:
    """One row per object of the shards (they come in object order, named ``<object index>_<name>_<first
    image>``), then one over all of them, then, for shards that carry ``step`` (:func:`policy_images`), one
    per :data:`PHASES`: mean gripper and object point errors (over the points in the image when
    ``vision.mask_unseen``), the object points' error taking the finger points in either order, and the
    grasp centre's error in the table plane, mean and 90th percentile [cm]."""

    # One read of the stage for every object's images: they share the camera.
    camera = load_task(cfg.scene).camera if cfg.vision.mask_unseen else None
    net.eval()
    pred, label, index, steps = [], [], [], []
    names = {}  # object index -> its name (two objects may share a file stem)
    for path in shards:
        with np.load(path) as z, torch.no_grad():
            pred.append(net.predict(images_to_tensor(z["images"])).numpy().reshape(-1, 6, 3))
            label.append(z["labels"].reshape(-1, 6, 3))
            steps.append(z["step"] if "step" in z else np.full(len(z["labels"]), -1))
        i = path.stem.split("_", 1)[0]
        names.setdefault(i, shard_object(path.name))
        index += [i] * len(label[-1])
    pred, label, index, steps = np.concatenate(pred), np.concatenate(label), np.array(index), np.concatenate(steps)
    seen = label_points_in_view(cfg, label.reshape(-1, 18), camera) if camera else np.ones(label.shape[:2], bool)
    err, err_swap, seen_swap, centre = point_errors(pred, label, seen)
    groups = [(name, index == i) for i, name in names.items()] + [("all", np.ones(len(err), bool))]
    if (steps >= 0).all():
        groups += [(name, (steps >= lo) & (steps < hi)) for name, lo, hi in PHASES]

    def mean(values: np.ndarray) -> float:  # NaN, without a warning, where a group has no point in view
        return float(100 * values.mean()) if values.size else float("nan")

    rows = []
    for name, m in groups:
        if not m.any():
            continue
        rows.append(
            {
                "object": name,
                "images": int(m.sum()),
                "gripper_error_cm": mean(err[m][:, :3][seen[m][:, :3]]),
                "object_error_cm": mean(err[m][:, 3:][seen[m][:, 3:]]),
                "object_error_swap_cm": mean(err_swap[m][:, 3:][seen_swap[m][:, 3:]]),
                "object_centre_xy_cm": mean(centre[m]),
                "object_centre_xy_p90_cm": float(100 * np.percentile(centre[m], 90)),
            }
        )
    return rows


if __name__ == "__main__":  # python -m wgps.policy.vision: the same as wgps vision
    from wgps.cli import alias

    alias("vision")
