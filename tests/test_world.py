"""The Newton world: model contents, motion under gravity, batching, images, bad input."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import newton
import numpy as np
import pytest
from conftest import make_world

from wgps.errors import SimulationError, WgpsError
from wgps.scene.robot import ARM_JOINTS, find_package_urdf


def test_model_matches_urdf(cylinder_world):
    w = cylinder_world
    urdf = ET.parse(find_package_urdf(w.task.robot_urdf)).getroot()
    limits = {j.get("name"): j.find("limit").attrib for j in urdf.findall("joint") if j.find("limit") is not None}
    lower = w.model.joint_limit_lower.numpy()[w.arm_dofs[0]]
    upper = w.model.joint_limit_upper.numpy()[w.arm_dofs[0]]
    effort = w.model.joint_effort_limit.numpy()[w.arm_dofs[0]]
    for i, name in enumerate(ARM_JOINTS):
        assert lower[i] == pytest.approx(float(limits[name]["lower"]), abs=1e-5)
        assert upper[i] == pytest.approx(float(limits[name]["upper"]), abs=1e-5)
        assert effort[i] == pytest.approx(float(limits[name]["effort"]))
    masses = {
        link.get("name"): float(link.find("inertial/mass").get("value"))
        for link in urdf.findall("link")
        if link.find("inertial/mass") is not None
    }
    labels = [label.split("/")[-1] for label in w.model.body_label]
    body_mass = w.model.body_mass.numpy()
    assert body_mass[labels.index("right_upper_shoulder")] == pytest.approx(masses["right_upper_shoulder"], rel=1e-5)
    # Fixed joints were collapsed: the wrist carries the hand and the gripper base.
    expect = masses["right_wrist"] + masses["right_hand_link"] + masses["right_gripper_base_link"]
    assert body_mass[labels.index("right_wrist")] == pytest.approx(expect, rel=1e-3)
    assert w.object_poses()[0, 2] == pytest.approx(w.task.table_top_z, abs=1e-6)


def test_state_vector(cylinder_world):
    w = cylinder_world
    x = w.reset()
    assert x.shape == (1, 32) and x.dtype == np.float64
    assert np.allclose(x[0, :7], w.task.initial_q, atol=1e-6)
    assert np.allclose(x[0, 7:14], 0.0) and np.allclose(x[0, 23:], 0.0)
    # eef point errors: the gripper starts above the grasp, so the error points up.
    errs = x[0, 14:23].reshape(3, 3)
    assert np.all(errs[:, 2] > 0.1)


def test_gravity_compensation_holds_and_gravity_pulls():
    held = make_world(1)
    held.reset()
    for _ in range(10):
        x = held.step(np.zeros((1, 7)))
    assert np.abs(x[0, :7] - held.initial_q).max() < 2e-3
    free = make_world(1, "sim.gravity_compensation=false")
    free.reset()
    z0 = free.hand_poses()[0, 2, 3]
    xs = [free.step(np.zeros((1, 7))) for _ in range(10)]
    drop = z0 - free.hand_poses()[0, 2, 3]
    # 0.25 s of falling with joint damping and limits: the hand drops, but by less than free fall.
    assert 0.005 < drop < 0.5 * 9.81 * 0.25**2
    assert np.isfinite(xs[-1]).all() and np.abs(xs[-1][0, 7:14]).max() > 0.05
    # The eef velocity rows agree with the finite difference of the eef position rows, while the arm
    # still falls freely (from step 8 it hits the table and the velocity jumps within a step).
    x, x1 = xs[3], xs[4]
    fd = (x1[0, 14:23] - x[0, 14:23]) / free.dt
    assert np.abs(fd - 0.5 * (x[0, 23:] + x1[0, 23:])).max() < 0.05 * np.abs(fd).max() + 1e-3


@pytest.mark.slow
def test_batched_worlds_match_single_world():
    rng = np.random.default_rng(0)
    conds = np.array([[0.0, 0.0, 0.0], [0.03, -0.02, 0.4], [-0.02, 0.03, 1.0]])
    torques = rng.normal(0.0, 3.0, size=(8, 3, 7))
    batch = make_world(3)
    batch.reset(conds)
    for u in torques:
        xb = batch.step(u)
    single = make_world(1)
    for i in range(3):
        single.reset(conds[i : i + 1])
        for u in torques:
            xs = single.step(u[i : i + 1])
        assert np.abs(xs[0] - xb[i]).max() < 1e-5


def test_captured_substeps_replay_the_same_numbers():
    """``sim.graph_capture``: the substep loop replayed from a Warp graph gives the plain loop's state
    bit for bit, through contact (fingers and object on the table), odd substep counts (the two state
    buffers alternate: a graph each) and a reset in between."""
    rng = np.random.default_rng(3)
    torques = rng.normal(0.0, 3.0, size=(6, 2, 7))
    conds = np.array([[0.0, 0.0, 0.0], [0.03, -0.02, 0.4]])
    runs = []
    for capture in ("true", "false"):
        w = make_world(2, f"sim.graph_capture={capture}", "sim.substeps=3")
        states = []
        for _ in range(2):
            w.reset(conds)
            states += [w.step(u) for u in torques]
        states.append(w.state_0.body_q.numpy())
        runs.append((states, len(w._graphs)))
    (captured, graphs), (plain, _) = runs
    assert graphs == 2  # one per starting buffer
    assert all(np.array_equal(a, b) for a, b in zip(captured, plain))


def test_image_shows_the_object(cylinder_world):
    w = cylinder_world
    w.reset()
    img = w.render()
    assert img.shape == (1, 150, 150, 3) and img.dtype == np.uint8
    w.reset(np.array([[0.0, 0.0, 0.0]]))
    q = w.state_0.joint_q.numpy()
    q[w.object_coords[0] + 2] -= 5.0  # sink the object out of view
    w.state_0.joint_q.assign(q)
    newton.eval_fk(w.model, w.state_0.joint_q, w.state_0.joint_qd, w.state_0)
    without = w.render()
    changed = np.any(img[0] != without[0], axis=-1)
    assert 10 < changed.sum() < 2000  # a 5 cm object seen from ~0.9 m: tens to hundreds of pixels
    w.reset()


def test_object_colours_change_only_the_objects_pixels(cylinder_world):
    w = cylinder_world
    w.reset()
    own = w.render()[0]
    w.set_object_colours(np.array([[1.0, 0.5, 0.0]]))
    orange = w.render()[0]
    changed = np.any(own != orange, axis=-1)
    assert 10 < changed.sum() < 2000  # the object's pixels (as in test_image_shows_the_object), no others
    hit = orange[changed].astype(int)
    assert (hit[:, 0] > hit[:, 2]).mean() > 0.9  # orange now where the cylinder was blue
    w.set_object_colours(np.full((1, 3), np.nan))  # NaN: its own colour again
    assert np.array_equal(w.render()[0], own)
    with pytest.raises(WgpsError, match=r"object colours must be \[1, 3\]"):
        w.set_object_colours(np.zeros((2, 3)))
    w.set_object_colours(None)


def test_image_at_the_given_pose_draws_the_object_where_the_planner_was_told(cylinder_world):
    """render(object_at_given_pose) shows the object as if it stood at the wrong pose given to the planner:
    the image of a world where it really stands there; the simulation keeps the true pose."""
    w = cylinder_world
    cond, err, dyaw = np.array([[0.01, -0.02, 0.4]]), np.array([[0.03, 0.01, 0.0]]), np.array([0.3])
    w.reset(cond + np.array([[0.03, 0.01, 0.3]]))
    there = w.render()[0]
    w.reset(cond, object_pose_error=err, yaw_error=dyaw)
    true_pose = w.object_poses()
    seen = w.render()[0]
    shown = w.render(object_at_given_pose=True)[0]
    assert np.array_equal(w.object_poses(), true_pose) and np.array_equal(w.render()[0], seen)
    assert np.any(shown != seen, axis=-1).sum() > 10  # the object moved in the image
    assert np.any(shown != there, axis=-1).mean() < 0.002  # and stands where it would (a few edge pixels)
    w.reset(cond)
    assert np.array_equal(w.render(object_at_given_pose=True)[0], w.render()[0])  # no error: the true image
    w.reset()


def test_bad_torques_and_nan(cylinder_world):
    w = cylinder_world
    w.reset()
    with pytest.raises(WgpsError, match=r"torques must be \[1, 7\]"):
        w.step(np.zeros((2, 7)))
    with pytest.raises(WgpsError, match="non-finite torque"):
        w.step(np.full((1, 7), np.nan))
    qd = w.state_0.joint_qd.numpy()
    qd[w.arm_dofs[0, 3]] = np.nan  # a diverged solver leaves NaNs in the state
    w.state_0.joint_qd.assign(qd)
    with pytest.raises(SimulationError, match=r"simulation diverged: non-finite state in world\(s\) \[0\]"):
        w.step(np.zeros((1, 7)))
    w.reset()
    assert np.isfinite(w.state()).all()


@pytest.mark.parametrize(
    "name",
    ["cylinder"]
    + [pytest.param(n, marks=pytest.mark.slow) for n in ["cube", "sphere", "duck", "nut", "mechanical_part"]],
)
def test_objects_rest_on_the_table(name):
    """At the episode's substeps and friction, an untouched object settles and stays put (no contact
    chatter, which keeps a part moving or launches it). The 60 g duck settles by 9.6 degrees within the
    first 10 steps at the object's per-kg contact stiffness (under 5 degrees at 1e4 N/m), then stays."""
    w = make_world(1, f"scene.object={name}")
    p0 = w.object_poses()[0]
    for _ in range(40):
        w.step(np.zeros((1, 7)))
    p1 = w.object_poses()[0]
    for _ in range(40):
        w.step(np.zeros((1, 7)))
    p2 = w.object_poses()[0]
    assert np.linalg.norm(p1[:3] - p0[:3]) < 3e-3
    assert abs(p1[3:] @ p0[3:]) > np.cos(np.radians(12.0) / 2)  # turned by less than 12 degrees
    assert np.linalg.norm(p2[:3] - p1[:3]) < 1e-3  # and settled: still over the next second
    assert abs(p2[3:] @ p1[3:]) > np.cos(np.radians(1.0) / 2)


@pytest.mark.slow
def test_a_grasp_that_misses_the_object_fails(cylinder_world):
    """Closing the gripper where it starts (well above the object) must be judged a failure."""
    w = cylinder_world
    x = w.reset()
    assert np.linalg.norm(x[0, 14:23].reshape(3, 3), axis=1).min() > 0.1  # the gripper is > 10 cm off
    p0 = w.object_poses()[0]
    out = w.grasp()
    assert out.success.tolist() == [False]
    assert abs(out.lift[0]) < 2e-3  # the object still stands on the table ...
    assert np.linalg.norm(w.object_poses()[0, :3] - p0[:3]) < 2e-3  # ... untouched
    assert out.offset[0] > w.cfg.grasp.max_offset and out.slip[0] < 2e-3
    # The grasp leaves the episode's settings behind: after a reset, zero torques hold the arm again.
    w.reset()
    for _ in range(5):
        x = w.step(np.zeros((1, 7)))
    assert np.abs(x[0, :7] - w.initial_q).max() < 2e-3
    w.reset()
