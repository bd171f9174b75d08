"""Baselines a learned policy is compared with: the open-loop planner, and the policy under image controls."""

from __future__ import annotations

import numpy as np

from wgps.controller import Controller

#: The open-loop planner's name in tables and cache keys.
PLANNER = "open-loop planner"


class OpenLoopPlanner(Controller):
    """Joint PD along a minimum-jerk path from the initial pose to a pre-grasp pose ``approach`` m
    above each world's planned grasping posture, then straight down the approach axis to it (then a
    hold): the grasp planner alone, no learned policy, no vision. The vertical last leg keeps the open
    fingers from sweeping into the part on the way (a joint-space path straight to the grasp swung
    them into tall and wide parts, and pushed them away).

    Args:
        reach_fraction: share of the episode the path takes to reach the grasp.
        approach: height of the pre-grasp pose above the grasp [m], along the tool's approach axis.
        descent_fraction: share of the path spent on the last, vertical leg.
        omega: natural frequency [rad/s] of the PD (gains from the arm's diagonal inertia).
    """

    def __init__(
        self, reach_fraction: float = 0.6, approach: float = 0.06, descent_fraction: float = 0.35, omega: float = 8.0
    ):
        self.reach_fraction, self.approach, self.descent_fraction = reach_fraction, approach, descent_fraction
        self.omega = omega
        self.q_ref = None  # [W, T, 7] the path, planned in begin()

    def begin(self, world) -> None:
        from wgps.ik import solve_tool_ik  # deferred: Newton loads at the first plan, not when a command starts

        q0, T = world.initial_q, world.cfg.sim.horizon
        goals = np.stack([g.tool_pose for g in world.grasps])  # [W, 4, 4]
        # Waypoints on the approach axis (tool z points down, into the part), each IK from the last.
        n_legs = 4
        heights = self.approach * (1.0 - np.arange(n_legs + 1) / n_legs)  # [n_legs + 1] m above the grasp
        waypoints, q_prev = [], None
        for h in heights:
            poses = goals.copy()
            poses[:, :3, 3] -= h * goals[:, :3, 2]
            q_prev = solve_tool_ik(world, poses, q_init=q_prev)
            waypoints.append(q_prev)
        path = np.stack([np.broadcast_to(q0, waypoints[0].shape), *waypoints], axis=1)  # [W, n_legs + 2, 7]
        # Path parameter per step: minimum jerk to the pre-grasp, then linear in height down to the grasp.
        reach = max(1.0, self.reach_fraction * T)
        s = np.clip(np.arange(T) / reach, 0.0, 1.0)
        first = 1.0 - self.descent_fraction
        u = np.where(s < first, s / first, 1.0)
        blend = 10 * u**3 - 15 * u**4 + 6 * u**5
        down = np.clip((s - first) / self.descent_fraction, 0.0, 1.0) * n_legs  # [T] legs done below the pre-grasp
        leg = np.minimum(down.astype(int), n_legs - 1)
        frac = (down - leg)[None, :, None]
        descent = path[:, 1 + leg] + frac * (path[:, 2 + leg] - path[:, 1 + leg])
        approach = path[:, :1] + blend[None, :, None] * (path[:, 1:2] - path[:, :1])
        self.q_ref = np.where((s < first)[None, :, None], approach, descent)
        inertia = np.diag(world.mass_matrix()[0])
        self.kp, self.kd = inertia * self.omega**2, 2.0 * self.omega * inertia

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        return self.kp * (self.q_ref[:, t] - x[:, :7]) - self.kd * x[:, 7:14]


class BlankedImage(Controller):
    """A policy that sees only black images: what it does without its visual input. No training image
    is black: the all-primitives policies stopped about 4.4 cm above the grasp with it, where they reach
    the grasp's height with their images (results/given_pose), so its misses measure a broken input
    as much as a missing correction (:class:`GivenPoseImage` is the control without that)."""

    needs_image = True
    observes = True

    def __init__(self, policy: Controller):
        self.policy = policy

    def begin(self, world) -> None:
        self.policy.begin(world)

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        return self.policy.act(x, t, noise, image=np.zeros_like(image))


class GivenPoseImage(Controller):
    """A policy whose images show the object where the planner was told it is (moved by the pose
    error, :meth:`wgps.world.World.render`): its image agrees with its wrong target points, so it has
    nothing to correct by. Unlike a black image, this one is like those it was trained on.
    """

    observes = True

    def __init__(self, policy: Controller):
        self.policy = policy
        self.world = None

    def begin(self, world) -> None:
        self.world = world
        self.policy.begin(world)

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        # needs_image stays False: the sampler's image (the object where it is) would be rendered for nothing
        return self.policy.act(x, t, noise, image=self.world.render(object_at_given_pose=True))
