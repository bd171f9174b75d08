"""The scripted grasp (IK to the planned posture, close, return) holds each of the six objects."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import make_world

from wgps.grasp.mujoco_routine import MujocoGraspRoutine
from wgps.grasp.planner import MIN_PINCH, PREFERRED_CLOSING, TIP_CLEARANCE, GraspError, plan_grasp
from wgps.grasp.primitives import fit_primitives
from wgps.grasp.scripted import scripted_grasp
from wgps.ik import solve_tool_ik
from wgps.scene.robot import GripperGeometry

OBJECTS = ["cylinder", "cube", "sphere", "duck", "nut", "mechanical_part"]


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECTS)
def test_scripted_grasp_holds(name):
    world = make_world(2, f"scene.object={name}", "scene.conditions=[[0.0, 0.0, 0.0], [0.03, -0.03, 0.7]]")
    out = scripted_grasp(world)
    assert out.success.all(), f"{name}: lift {out.lift}, offset {out.offset}, slip {out.slip}"
    # MuJoCo's friction cones hold without creep (Featherstone's routine let these slip 5 to 30 mm).
    assert (out.slip < 0.005).all(), f"{name}: slip {out.slip}"
    # ... and held where the routine brought it back to: the arm's initial configuration.
    assert np.abs(world.joint_state()[0] - world.initial_q).max() < 0.05


@pytest.mark.slow
def test_featherstone_grasp_routine_still_holds():
    """The episode's own solver remains a choice for the routine (grasp.solver), creep and all: over the
    1 s hold the cube creeps about 1.1 cm in the hand, which the "held" judgement calls "moved in hand",
    so it is judged as before, lifted."""
    world = make_world(2, "scene.object=cube", "grasp.solver=featherstone", "grasp.judgement=lifted")
    out = scripted_grasp(world)
    assert out.success.all(), f"lift {out.lift}, offset {out.offset}, slip {out.slip}"
    assert (out.slip < 0.04).all()


@pytest.mark.slow
def test_descent_levels_and_lowers_the_jaw_onto_a_flat_part():
    """A washer (6.6 mm) with the jaw left 1.2 cm too high, 1 cm off in xy and tilted 8 degrees, as a
    policy's episode ends: the routine closing where the jaw is misses it; grasp.descend holds it. From
    5 cm above (more than grasp.descend_max) the episode did not reach the part and the descent is not made:
    the routine runs as without it."""
    washer = "scenes/parts/test/test_washer_0.usda"
    outcomes = {}
    for descend, height in ((False, 0.012), (True, 0.012), (True, 0.05), (False, 0.05)):
        world = make_world(
            2,
            f"scene.object={washer}",
            "scene.conditions=[[0.0, 0.0, 0.0], [0.03, -0.03, 0.7]]",
            f"grasp.descend={str(descend).lower()}",
        )
        world.reset()
        poses = np.stack([g.tool_pose for g in world.grasps])
        c, s = np.cos(np.radians(8.0)), np.sin(np.radians(8.0))
        tilt = np.array([[1.0, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])  # about the tool's x
        poses = poses @ tilt
        poses[:, :3, 3] += [0.007, 0.007, height]
        world.set_arm(solve_tool_ik(world, poses))
        outcomes[descend, height] = world.grasp()
    assert not outcomes[False, 0.012].success.any(), outcomes[False, 0.012].reason
    held = outcomes[True, 0.012]
    assert held.success.all(), f"{held.reason}, lift {held.lift}"
    assert not outcomes[True, 0.05].success.any(), outcomes[True, 0.05].reason
    for key, value in vars(outcomes[False, 0.05]).items():
        np.testing.assert_array_equal(getattr(outcomes[True, 0.05], key), value, err_msg=key)


def test_mujoco_routine_maps_the_newton_state():
    """Newton -> MuJoCo puts every body where Newton has it; MuJoCo -> Newton gives the state back."""
    world = make_world(2, "scene.object=duck")
    rng = np.random.default_rng(0)
    for _ in range(5):
        world.step(rng.normal(scale=2.0, size=(2, 7)))
    q0, qd0 = world.state_0.joint_q.numpy().copy(), world.state_0.joint_qd.numpy().copy()
    routine = MujocoGraspRoutine(world, substeps=8, timeconst=0.01)
    routine.load(world)
    body_q = world.state_0.body_q.numpy().reshape(2, -1, 7)
    for w in range(2):
        poses = routine.body_poses(w)
        np.testing.assert_allclose(poses[:, :3], body_q[w, :, :3], atol=1e-6)
        # q and -q are one rotation
        np.testing.assert_allclose(np.abs(np.sum(poses[:, 3:] * body_q[w, :, 3:], axis=1)), 1.0, atol=1e-6)
    routine.store(world)
    np.testing.assert_allclose(world.state_0.joint_q.numpy(), q0, atol=1e-6)
    np.testing.assert_allclose(world.state_0.joint_qd.numpy(), qd0, atol=1e-5)


def test_box_grasp_closes_across_faces():
    box = trimesh.creation.box(extents=(0.04, 0.06, 0.05))
    box.apply_translation([0, 0, 0.025])
    pose = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    g = plan_grasp(box, pose, 0.0, GripperGeometry())
    closing = g.tool_pose[:3, 1]
    assert abs(abs(closing @ pose[:3, 0]) - 1.0) < 1e-3  # along the box's short (x) side
    assert g.width == pytest.approx(0.04, abs=1e-3)
    assert g.tool_pose[:3, 2] @ np.array([0, 0, -1.0]) == pytest.approx(1.0)


def test_grasps_whose_yaw_is_free_close_along_the_preferred_direction():
    """A sphere and an upright cylinder close along PREFERRED_CLOSING, the jaw right-handed."""
    for mesh in (trimesh.creation.icosphere(radius=0.025), trimesh.creation.cylinder(radius=0.02, height=0.06)):
        mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
        g = plan_grasp(mesh, np.eye(4), 0.0, GripperGeometry())
        np.testing.assert_allclose(g.tool_pose[:3, 1], PREFERRED_CLOSING, atol=1e-9)
        np.testing.assert_allclose(g.tool_pose[:3, 0], np.cross(PREFERRED_CLOSING, [0, 0, -1.0]), atol=1e-9)


def test_object_too_large_for_gripper():
    big = trimesh.creation.box(extents=(0.2, 0.2, 0.05))
    with pytest.raises(GraspError, match="too large for the gripper"):
        plan_grasp(big, np.eye(4), 0.0, GripperGeometry())


def test_primitive_fit_recovers_known_primitives():
    lying = trimesh.creation.cylinder(radius=0.03, height=0.07, sections=64)
    lying.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))  # axis along x
    best = fit_primitives(lying)[0]
    assert best.kind == "cylinder" and best.error < 0.002
    assert best.size["radius"] == pytest.approx(0.03, abs=1e-3) and best.size["height"] == pytest.approx(0.07, abs=1e-3)
    assert abs(best.pose[:3, 2] @ [1.0, 0.0, 0.0]) == pytest.approx(1.0, abs=1e-3)
    box = fit_primitives(trimesh.creation.box(extents=(0.03, 0.05, 0.04)))[0]
    assert box.kind == "box" and sorted(box.size["extents"]) == pytest.approx([0.03, 0.04, 0.05], abs=1e-4)
    ball = fit_primitives(trimesh.creation.icosphere(subdivisions=3, radius=0.02))[0]
    assert ball.kind == "sphere" and ball.size["radius"] == pytest.approx(0.02, abs=5e-4)
    # A lying cylinder is grasped across its axis, from above.
    lying.apply_translation([0, 0, 0.03])
    g = plan_grasp(lying, np.eye(4), 0.0, GripperGeometry())
    assert g.primitive.kind == "cylinder" and abs(g.tool_pose[:3, 1] @ [1.0, 0.0, 0.0]) < 1e-3
    assert g.width == pytest.approx(0.06, abs=1e-3)


def test_flat_parts_are_pinched_low_and_too_thin_ones_named():
    """A 6 mm plate gets a fingertip pinch 1 mm above the table; a 4 mm one is too flat, with the limit."""
    gripper = GripperGeometry()
    tip_depth = gripper.mount_offset + gripper.finger_length - gripper.tool_offset
    pose = np.eye(4)
    pose[:3, 3] = [0.7, -0.3, 0.75]
    plate = trimesh.creation.box(extents=(0.03, 0.05, 0.006))
    plate.apply_translation([0, 0, 0.003])
    posture = plan_grasp(plate, pose, 0.75, gripper)
    assert posture.height == pytest.approx(TIP_CLEARANCE + tip_depth)
    thin = trimesh.creation.box(extents=(0.03, 0.05, TIP_CLEARANCE + MIN_PINCH - 0.001))
    thin.apply_translation([0, 0, thin.extents[2] / 2])
    with pytest.raises(GraspError, match="too flat to grasp: 0.4 cm tall, the fingertips pinch from 0.5 cm"):
        plan_grasp(thin, pose, 0.75, gripper)
