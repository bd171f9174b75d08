"""Baselines a learned policy is compared with: the open-loop planner, and the policy without its image."""

from __future__ import annotations

import numpy as np

from wgps.controller import Controller

#: The open-loop planner's name in tables and cache keys.
PLANNER = "open-loop planner"


class OpenLoopPlanner(Controller):
    """Joint PD along a minimum-jerk path from the initial pose to the IK solution of each world's
    planned grasping posture (then a hold): the grasp planner alone, no learned policy, no vision.

    Args:
        reach_fraction: share of the episode the path takes to reach the goal.
        omega: natural frequency [rad/s] of the PD (gains from the arm's diagonal inertia).
    """

    def __init__(self, reach_fraction: float = 0.6, omega: float = 8.0):
        self.reach_fraction, self.omega = reach_fraction, omega
        self.q_ref = None  # [W, T, 7] the path, planned in begin()

    def begin(self, world) -> None:
        from wgps.ik import solve_tool_ik

        q0, T = world.initial_q, world.cfg.sim.horizon
        q_goal = solve_tool_ik(world, np.stack([g.tool_pose for g in world.grasps]))
        inertia = np.diag(world.mass_matrix()[0])
        s = np.clip(np.arange(T) / max(1.0, self.reach_fraction * T), 0.0, 1.0)
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5  # [T]
        self.q_ref = q0[None, None] + blend[None, :, None] * (q_goal - q0)[:, None]
        self.kp, self.kd = inertia * self.omega**2, 2.0 * self.omega * inertia

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        return self.kp * (self.q_ref[:, t] - x[:, :7]) - self.kd * x[:, 7:14]


class BlankedImage(Controller):
    """A policy that sees only black images: what it does without its visual input."""

    needs_image = True
    observes = True

    def __init__(self, policy: Controller):
        self.policy = policy

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        return self.policy.act(x, t, noise, image=np.zeros_like(image))
