"""Inverse kinematics of the arm for tool poses (Newton's batched Levenberg-Marquardt IK)."""

from __future__ import annotations

import newton
import newton.ik as ik
import numpy as np
import warp as wp

from wgps.errors import WgpsError
from wgps.transforms import matrix_from_quat, quat_from_matrix


def solve_tool_ik(world, tool_poses: np.ndarray, q_init: np.ndarray | None = None, iterations: int = 60) -> np.ndarray:
    """Arm configurations ``[N, 7]`` that put the tool frame at ``tool_poses: [N, 4, 4]``.

    Runs on ``world``'s robot-only copy of the arm (:meth:`~wgps.world.World.arm_model`), one IK problem per pose.
    Raises :class:`WgpsError` if a pose stays more than 5 mm / 3 degrees off.
    """
    q, errors = _solve(world, tool_poses, q_init, iterations)
    missed = np.flatnonzero(~_within_tolerance(errors))
    if len(missed):
        i = missed[0]
        raise WgpsError(f"grasping posture {i} is out of the arm's reach (IK error {1000 * errors[i, 0]:.1f} mm)")
    return q


def tool_ik(
    world, tool_poses: np.ndarray, q_init: np.ndarray | None = None, iterations: int = 60
) -> tuple[np.ndarray, np.ndarray]:
    """(arm configurations [N, 7], [N] whether each tool pose was reached within 5 mm / 3 degrees)."""
    q, errors = _solve(world, tool_poses, q_init, iterations)
    return q, _within_tolerance(errors)


def _within_tolerance(errors: np.ndarray) -> np.ndarray:
    """[N] bool for ``errors: [N, (m, deg)]``."""
    return (errors[:, 0] <= 0.005) & (errors[:, 1] <= 3.0)


def _solve(world, tool_poses: np.ndarray, q_init: np.ndarray | None, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """(arm configurations [N, 7], [N, 2] position [m] and rotation [deg] error of each tool frame reached)."""
    n = len(tool_poses)
    model, hand = world.arm_model()
    dof = model.joint_coord_count
    q0 = np.zeros((n, dof), dtype=np.float32)
    q0[:, :7] = world.initial_q if q_init is None else q_init
    q0[:, 7:9] = world.gripper.stroke
    hand_poses = tool_poses @ np.linalg.inv(world.tool_in_hand)
    tool_offset = wp.vec3(*world.tool_in_hand[:3, 3].astype(np.float32))
    positions = (tool_poses[:, :3, 3]).astype(np.float32)
    rotations = np.stack([quat_from_matrix(m[:3, :3]) for m in hand_poses]).astype(np.float32)
    objectives = [
        ik.IKObjectivePosition(
            link_index=hand,
            link_offset=tool_offset,
            target_positions=wp.array(positions, dtype=wp.vec3, device=world.device),
        ),
        ik.IKObjectiveRotation(
            link_index=hand,
            link_offset_rotation=wp.quat_identity(),
            target_rotations=wp.array(rotations, dtype=wp.vec4, device=world.device),
        ),
        ik.IKObjectiveJointLimit(
            joint_limit_lower=model.joint_limit_lower, joint_limit_upper=model.joint_limit_upper, weight=10.0
        ),
    ]
    q = wp.array(q0, dtype=float, device=world.device)
    solver = ik.IKSolver(
        model=model, n_problems=n, objectives=objectives, lambda_initial=0.1, jacobian_mode=ik.IKJacobianType.ANALYTIC
    )
    solver.step(q, q, iterations=iterations)
    sol = q.numpy()

    q_arm = sol[:, :7].astype(np.float64)
    state = model.state()
    errors = np.zeros((n, 2))
    for i in range(n):
        model.joint_q.assign(sol[i])
        newton.eval_fk(model, model.joint_q, model.joint_qd, state)
        x = state.body_q.numpy()[hand].astype(np.float64)
        m = np.eye(4)
        m[:3, :3] = matrix_from_quat(x[3:])
        m[:3, 3] = x[:3]
        reached = m @ world.tool_in_hand
        cos = np.clip((np.trace(reached[:3, :3].T @ tool_poses[i][:3, :3]) - 1) / 2, -1, 1)
        errors[i] = np.linalg.norm(reached[:3, 3] - tool_poses[i][:3, 3]), np.degrees(np.arccos(cos))
    return q_arm, errors
