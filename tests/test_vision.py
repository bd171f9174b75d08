"""Vision pre-training: a tiny rendered dataset, and training that learns where things are in an image."""

from __future__ import annotations

import numpy as np
import pytest

from wgps.config import WorldConfig, load_config
from wgps.errors import WgpsError
from wgps.policy.vision import (
    FINGER_SWAP,
    bf16_native,
    check_objects,
    dataset_dir,
    generate_dataset,
    load_dataset,
    nearer_finger_order,
    train_vision,
)


def _squares(n: int, size: int = 40, seed: int = 0):
    """Images of a bright square on grey at random places; 18 labels [m] that are linear in its position."""
    rng = np.random.default_rng(seed)
    pos = rng.integers(4, size - 9, size=(n, 2))
    images = np.full((n, size, size, 3), 60, np.uint8)
    for i, (r, c) in enumerate(pos):
        images[i, r : r + 5, c : c + 5] = 255
    labels = pos @ (0.01 * rng.normal(size=(2, 18))) + 0.1 * rng.normal(size=18)
    return images, labels.astype(np.float32)


@pytest.mark.parametrize("bf16", [False, True], ids=["fp32", "bf16"])
def test_training_learns_where_the_square_is(one_torch_thread, bf16):
    if bf16 and not bf16_native():
        pytest.skip("this CPU has no native bfloat16 (the config's 'auto' trains in float32 here)")
    images, labels = _squares(60)
    _, untrained = train_vision(images, labels, epochs=0, batch_size=16, lr=3e-3, progress=False)
    _, trained = train_vision(images, labels, epochs=30, batch_size=16, lr=3e-3, progress=False, bf16=bf16)
    assert trained["test_images"] == 6 and len(trained["train_loss"]) == 30
    assert trained["train_loss"][-1] < 0.2 * trained["train_loss"][0]
    # Held-out error per point [cm]: far below the untrained net's, and below guessing the mean label,
    # so the net reads the square's position from the image (measured: 2.5 / 50 / 16 cm).
    guess = 100 * np.linalg.norm((labels - labels.mean(axis=0)).reshape(-1, 6, 3), axis=-1).mean()
    for key in ("test_gripper_error_cm", "test_object_error_cm"):
        assert trained[key] < 0.25 * untrained[key], key
        assert trained[key] < 0.5 * guess, key


def test_points_out_of_view_play_no_part_in_training(one_torch_thread):
    """With a mask, whatever the labels of the points out of view say, training makes the same net."""
    import torch

    images, labels = _squares(40)
    rng = np.random.default_rng(1)
    visible = np.ones((40, 6), bool)
    visible[:, :3] = rng.uniform(size=(40, 3)) < 0.5
    garbage = labels.copy()
    garbage[np.repeat(~visible, 3, axis=1)] = rng.normal(scale=100.0, size=int(3 * (~visible).sum()))
    runs = [train_vision(images, y, epochs=3, batch_size=8, progress=False, visible=visible) for y in (labels, garbage)]
    (net_a, m_a), (net_b, m_b) = runs
    for key, value in net_a.state_dict().items():
        assert torch.equal(value, net_b.state_dict()[key]), key
    for key in ("train_loss", "test_gripper_error_cm", "test_object_error_cm", "test_gripper_seen_share"):
        assert m_a[key] == m_b[key], key
    assert 0.3 < m_a["test_gripper_seen_share"] < 0.7
    # Without the mask the same garbage changes the net.
    net_c, _ = train_vision(images, garbage, epochs=3, batch_size=8, progress=False)
    assert not torch.equal(net_c.state_dict()["head.0.weight"], net_a.state_dict()["head.0.weight"])


def test_finger_swap_ignores_which_finger_is_which(one_torch_thread):
    """With ``finger_swap``, labels whose finger points are swapped in a random half of the images (an order
    the image cannot tell) make the same net as the labels as drawn; without it they make another."""
    import torch

    images, labels = _squares(40)
    turned = np.random.default_rng(2).uniform(size=40) < 0.5
    points = labels.reshape(-1, 6, 3).copy()
    points[turned] = points[turned][:, FINGER_SWAP]
    swapped = points.reshape(-1, 18)
    (net_a, m_a), (net_b, m_b) = (
        train_vision(images, y, epochs=3, batch_size=8, progress=False, finger_swap=True) for y in (labels, swapped)
    )
    for key, value in net_a.state_dict().items():
        assert torch.equal(value, net_b.state_dict()[key]), key
    assert m_a["train_loss"] == m_b["train_loss"]
    assert m_a["test_object_error_swap_cm"] == m_b["test_object_error_swap_cm"]
    net_c, _ = train_vision(images, swapped, epochs=3, batch_size=8, progress=False)
    assert not torch.equal(net_c.state_dict()["head.0.weight"], net_a.state_dict()["head.0.weight"])


def test_nearer_finger_order():
    rng = np.random.default_rng(0)
    label = rng.normal(size=(3, 6, 3))
    seen = np.ones((3, 6), bool)
    pred = label.copy()
    pred[1, 3:] = label[1, [3, 5, 4]]  # the object's fingers the other way round
    pred[2, :3] = label[2, [0, 2, 1]] + 0.01  # the gripper's, nearly
    nearer, nearer_seen = nearer_finger_order(pred, label, seen)
    assert np.allclose(nearer[0], label[0]) and np.allclose(nearer[1], pred[1])
    assert np.allclose(nearer[2, :3], label[2, [0, 2, 1]]) and np.allclose(nearer[2, 3:], label[2, 3:])
    # A finger out of view counts for neither order; its flag follows its point.
    seen[0, 1] = False
    pred = label[:, FINGER_SWAP].copy()
    pred[0, 2] += 10.0  # far off, but it is the point of the unseen finger once swapped
    nearer, nearer_seen = nearer_finger_order(pred, label, seen)
    assert np.allclose(nearer[0, :3], label[0, [0, 2, 1]]) and nearer_seen[0, :3].tolist() == [True, True, False]


def test_camera_in_view():
    from wgps.scene.stage import load_task

    cfg = load_config(WorldConfig)
    camera = load_task(cfg.scene).camera
    eye, right, up, forward = (camera.camera_to_world[:3, i] for i in (3, 0, 1, 2))
    forward = -forward  # the camera looks along its local -Z
    half = np.tan(0.5 * camera.vertical_fov)
    points = np.array(
        [
            eye + forward,  # straight ahead
            eye - forward,  # behind
            eye + forward + 0.9 * half * up,  # near the top edge, inside
            eye + forward + 1.1 * half * up,  # just above the image
            eye + forward + 1.5 * half * right,  # right of a square image, inside a 2:1 one
        ]
    )
    assert camera.in_view(points).tolist() == [True, False, True, False, False]
    assert camera.in_view(points, aspect=2.0).tolist() == [True, False, True, False, True]


@pytest.mark.slow
def test_rendered_dataset(tmp_path, one_torch_thread):
    cfg = load_config(WorldConfig, overrides=["vision.objects=cube,parts-primitives:sphere"])
    shards = generate_dataset(cfg, 12, tmp_path / "data", batch=4, progress=False)
    assert len(shards) == 5  # one per object: the cube and the 4 generated spheres
    images, labels = load_dataset(tmp_path / "data")
    assert images.shape == (12, 150, 150, 3) and images.dtype == np.uint8
    assert labels.shape == (12, 18)
    # Labels are world points near the workspace: gripper above the table, object points at the grasp.
    assert np.all(labels[:, 2::3] > 0.74) and np.all(np.abs(labels[:, 9:] - labels[:, 9:].mean(0)).max() < 0.4)
    # The 3 gripper points are rigidly attached to the hand: their distances are the same in every image.
    pts = labels[:, :9].reshape(12, 3, 3)
    spans = np.linalg.norm(pts[:, [0, 0, 1]] - pts[:, [1, 2, 2]], axis=-1)
    assert np.allclose(spans, spans[0], atol=1e-4)
    assert np.ptp(pts[:, 0], axis=0).max() > 0.05  # ... while the arm moved between images
    assert len({img.tobytes() for img in images}) == 12  # every configuration looks different
    # Some images show the arm on its way to the grasp, as the policy's own images do.
    reach = np.linalg.norm(labels[:, :9].reshape(12, 3, 3).mean(1) - labels[:, 9:].reshape(12, 3, 3).mean(1), axis=1)
    assert reach.min() < 0.5 * np.median(reach), reach
    _, untrained = train_vision(images, labels, epochs=0, batch_size=4, progress=False)
    net, trained = train_vision(images, labels, epochs=3, batch_size=4, progress=False)
    assert len(trained["train_loss"]) == 3 and trained["train_loss"][-1] < trained["train_loss"][0]
    # Even a few epochs on 11 images beat the untrained net on the held-out image.
    assert trained["test_gripper_error_cm"] < untrained["test_gripper_error_cm"]
    # --check: the net on new images of objects it never saw, one row per object, batches merged.
    rows = check_objects(net, cfg, ["nut", "sphere"], 3, tmp_path / "check", progress=False)
    assert [(r["object"], r["images"]) for r in rows] == [("nut", 3), ("sphere", 3), ("all", 6)]
    assert all(0 < r["object_centre_xy_cm"] <= r["object_error_cm"] + 1e-6 for r in rows)
    assert rows[2]["object_error_cm"] == pytest.approx((rows[0]["object_error_cm"] + rows[1]["object_error_cm"]) / 2)


@pytest.mark.slow
def test_random_colours_change_the_data_sets_colours_and_nothing_else(tmp_path, one_torch_thread):
    """vision.random_colours draws the colours from a stream of their own: the same placements and arm poses
    (the labels) as the own-colour set, other pixels, and a data set folder of its own."""
    own = load_config(WorldConfig, overrides=["vision.objects=cube"])
    recoloured = load_config(WorldConfig, overrides=["vision.objects=cube", "vision.random_colours=1"])
    generate_dataset(own, 4, tmp_path / "own", batch=4, progress=False)
    generate_dataset(recoloured, 4, tmp_path / "colour", batch=4, progress=False)
    (a, la), (b, lb) = load_dataset(tmp_path / "own"), load_dataset(tmp_path / "colour")
    assert np.array_equal(la, lb)
    assert all(not np.array_equal(x, y) for x, y in zip(a, b))
    assert dataset_dir(own) != dataset_dir(recoloured)
    assert dataset_dir(own) == dataset_dir(load_config(WorldConfig, overrides=["vision.objects=cube"]))


@pytest.mark.slow
def test_policy_images_are_the_rollouts_with_their_true_labels(tmp_path, one_torch_thread):
    """--check-policy: a policy's own images, labelled like the data set (its gripper points at each kept step
    and the posture's points on the true object), measured per object and per phase of the rollout."""
    from wgps.policy.networks import PolicyNet, VisionNet
    from wgps.policy.policy import GaussianPolicy
    from wgps.policy.vision import PHASES, POLICY_STEPS, policy_images, shard_errors
    from wgps.world import World

    cfg = load_config(WorldConfig)
    policy = GaussianPolicy(PolicyNet(cfg.camera.height))
    shards = policy_images(policy, cfg, ["cube"], 2, tmp_path / "own", colour_share=0.0, progress=False)
    recoloured = policy_images(policy, cfg, ["cube"], 2, tmp_path / "colour", colour_share=1.0, progress=False)
    with np.load(shards[0]) as z, np.load(recoloured[0]) as c:
        images, labels, steps = z["images"], z["labels"], z["step"]
        assert c["labels"].shape == labels.shape and not np.array_equal(c["images"], images)
    n = len(POLICY_STEPS)
    assert images.shape == (2 * n, 150, 150, 3) and steps.tolist() == 2 * list(POLICY_STEPS)
    # The object's points are the true posture's, the same at every step of a rollout.
    objects = labels[:, 9:].reshape(2, n, 9)
    assert np.ptp(objects, axis=1).max() < 1e-6 and np.abs(objects[0, 0] - objects[1, 0]).max() > 1e-3
    # The first kept step is the reset: the gripper points are the hand's there (the arm's initial pose).
    world = World(cfg, num_worlds=1)
    world.reset(np.zeros((1, 3)))
    start = world.points_at(world.hand_poses()).reshape(9)
    assert np.abs(labels[0, :9] - start).max() < 1e-4 and np.abs(labels[n, :9] - start).max() < 1e-4
    # The policy moved the arm between kept steps, so the gripper labels change along a rollout.
    assert np.ptp(labels[:n, :9], axis=0).max() > 1e-3
    rows = shard_errors(VisionNet(cfg.camera.height), cfg, shards)
    assert [r["object"] for r in rows] == ["cube", "all", *(name for name, _, _ in PHASES)]
    assert sum(r["images"] for r in rows[2:]) == rows[1]["images"] == 2 * n


def test_random_colours_are_a_share_of_any_colour():
    from wgps.world import random_colours

    rgb = random_colours(4000, 0.5, np.random.default_rng(0))
    own = np.isnan(rgb).all(axis=1)
    assert np.isnan(rgb).any(axis=1).sum() == own.sum() and abs(own.mean() - 0.5) < 0.03
    given = rgb[~own]
    assert given.min() >= 0.0 and given.max() <= 1.0 and given.max(axis=1).min() >= 0.25  # brightness >= 0.25
    assert (np.ptp(given, axis=1) < 0.05).mean() > 0.02  # greys too, not only saturated hues
    assert np.isnan(random_colours(10, 0.0, np.random.default_rng(0))).all()


def test_the_dataset_is_named_by_the_stage_file_not_only_its_path(tmp_path):
    from wgps.config import PROJECT_ROOT

    objects = f"@{PROJECT_ROOT}/scenes/objects/"
    text = (PROJECT_ROOT / "scenes" / "task.usda").read_text().replace("@./objects/", objects)
    stage = tmp_path / "task.usda"
    stage.write_text(text)
    cfg = load_config(WorldConfig, None, [f"scene.stage={stage}", f"vision.dir={tmp_path}"])
    before = dataset_dir(cfg)
    assert before == dataset_dir(cfg) and before.parent == tmp_path
    stage.write_text(text.replace("float focalLength = ", "float focalLength = 1"))  # another camera, same path
    assert dataset_dir(cfg) != before


def test_missing_dataset_is_named(tmp_path):
    with pytest.raises(WgpsError, match="no complete dataset"):
        load_dataset(tmp_path)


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


def test_conv1_init_is_loaded(tmp_path):
    import torch

    weight = torch.randn(32, 3, 7, 7)
    path = tmp_path / "w.pt"
    torch.save({"weight": weight}, path)
    images, labels = _squares(4, size=40)
    net, _ = train_vision(images, labels, epochs=0, conv1_init=path, progress=False)
    assert torch.equal(net.encoder.conv[0].weight, weight)


def test_bf16_changes_only_the_conv_layers_arithmetic():
    """The bf16 path runs the same layers: its feature points are the float32 ones to bfloat16's precision."""
    import torch

    from wgps.policy.networks import ConvEncoder, images_to_tensor

    if not bf16_native():
        pytest.skip("this CPU has no native bfloat16")
    torch.manual_seed(0)
    enc = ConvEncoder(40)
    x = images_to_tensor(_squares(8)[0])
    with torch.no_grad():
        fp32, bf16 = enc(x), enc(x, bf16=True)
    assert fp32.dtype == bf16.dtype == torch.float32
    assert not torch.equal(fp32, bf16)
    assert torch.allclose(fp32, bf16, atol=0.05)  # positions in [-1, 1]
