"""The scripted grasp: the arm placed at the planned grasping posture by IK, then close and return."""

from __future__ import annotations

import numpy as np

from wgps.ik import solve_tool_ik


def scripted_grasp(world, conditions: np.ndarray | None = None):
    """Reset ``world`` to ``conditions``, teleport each arm to its grasping posture, grasp; a GraspOutcome."""
    world.reset(conditions)
    q = solve_tool_ik(world, np.stack([g.tool_pose for g in world.grasps]))
    world.set_arm(q)
    return world.grasp()
