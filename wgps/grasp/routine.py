"""The grasp routine after an episode: (descend,) close, return to the initial configuration, hold, judge.

It drives the worlds of a :class:`~wgps.world.stepper.Stepper` where the episode left them, never
rebuilding them: on MuJoCo (:mod:`wgps.grasp.mujoco_routine`, ``grasp.solver = "mujoco"``) or on the
episode's own Featherstone solver, the arm position-held by PD drives towards joint targets and the
fingers force-closed. It leaves the stepper at the episode's drives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from wgps.grasp.mujoco_routine import MujocoGraspRoutine
from wgps.ik import tool_ik
from wgps.transforms import matrix_from_quat

if TYPE_CHECKING:
    from wgps.world.stepper import Stepper

#: A missed grasp whose object moved more than this on the table [m] was pushed away.
PUSHED_AWAY = 0.02


@dataclass
class GraspOutcome:
    """Result of the grasp routine, per world."""

    success: np.ndarray
    """[W] bool: the object is held between the fingers, clear of the table, at the initial configuration."""
    lift: np.ndarray
    """[W] height of the object's lowest point above the table at the end [m]."""
    offset: np.ndarray
    """[W] distance from the object's centre to the grasp centre at the end [m]."""
    slip: np.ndarray
    """[W] displacement of the object in the gripper frame from closed to the end [m]."""
    reach_xy: np.ndarray
    """[W] horizontal distance of the grasp centre from the true object's planned grasp at the episode's end [m]."""
    reach_z: np.ndarray
    """[W] height of the grasp centre above the true object's planned grasp at the episode's end [m]."""
    reach_closing: np.ndarray
    """[W] of ``reach_xy``, the part along the fingers' (horizontal) closing direction [m]."""
    reach_lateral: np.ndarray
    """[W] of ``reach_xy``, the part square to the closing direction, along the finger pads [m]."""
    pushed: np.ndarray
    """[W] how far the object moved on the table before the fingers closed (episode and descent) [m]."""
    closed_offset: np.ndarray
    """[W] distance from the object's centre to the grasp centre once the fingers closed [m]."""
    between_pads: np.ndarray
    """[W] bool: at the end, the object lies between the finger pads (a segment from one pad to the other
    crosses its convex hull)."""
    posture_offset: np.ndarray
    """[W] distance of the object's centre in the gripper frame at the end from where the requested
    grasping posture (planned on the true object) puts it [m]."""
    reason: np.ndarray
    """[W] str, from the judgement (:func:`judge_held`, :func:`judge_lifted`): "held", or why not."""


def judge_held(
    lift: np.ndarray,
    closed_offset: np.ndarray,
    pushed: np.ndarray,
    slip: np.ndarray,
    between_pads: np.ndarray,
    min_lift: float,
    max_offset: float,
    max_slip: float,
    max_push: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The "held" judgement of W worlds from what the grasp routine measured (the fields of
    :class:`GraspOutcome` of the same names, [m]): success [W] bool and reason [W] (str objects).

    Held: the object's lowest point more than ``min_lift`` above the table, the object between the finger
    pads at the end, moved less than ``max_slip`` in the hand from closed to the end and less than
    ``max_push`` on the table before the fingers closed. Otherwise, the first that applies: "pushed away"
    (it moved ``max_push`` or more before the fingers closed), "missed" (its centre not within
    ``max_offset`` of the grasp centre once they closed), "dropped on return" (not between the pads at the
    end), "slipped" (between them, not lifted clear of the table) or "moved in hand" (held, but it moved
    ``max_slip`` or more in the hand).
    """
    lifted = lift > min_lift
    steady = slip < max_slip
    still = pushed < max_push
    success = lifted & between_pads & steady & still
    reason = np.select(
        [success, ~still, closed_offset >= max_offset, ~between_pads, ~lifted],
        ["held", "pushed away", "missed", "dropped on return", "slipped"],
        "moved in hand",
    )
    return success, reason.astype(object)


def judge_lifted(
    lift: np.ndarray,
    offset: np.ndarray,
    closed_offset: np.ndarray,
    pushed: np.ndarray,
    min_lift: float,
    max_offset: float,
    pushed_away: float = PUSHED_AWAY,
) -> tuple[np.ndarray, np.ndarray]:
    """The "lifted" judgement (before 2026-12-24) of W worlds from what the grasp routine measured (the
    fields of :class:`GraspOutcome` of the same names, [m]): success [W] bool and reason [W] (str objects).

    Held: the object's lowest point more than ``min_lift`` above the table and its centre less than
    ``max_offset`` from the grasp centre at the end. Otherwise, if its centre was within ``max_offset``
    once the fingers closed, "slipped" (still within it at the end, but not lifted clear) or "dropped on
    return" (out of it at the end); if not, "pushed away" (it moved more than ``pushed_away`` on the
    table before the fingers closed) or "missed".
    """
    success = (lift > min_lift) & (offset < max_offset)
    in_hand = closed_offset < max_offset
    reason = np.where(
        success,
        "held",
        np.where(
            in_hand,
            np.where(offset < max_offset, "slipped", "dropped on return"),
            np.where(pushed > pushed_away, "pushed away", "missed"),
        ),
    )
    return success, reason.astype(object)


def segments_cross_hull(a: np.ndarray, b: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """[...] bool: whether each segment from ``a`` to ``b`` ([..., 3]) crosses the convex polytope
    ``{p : normals @ p <= offsets}`` (``normals: [F, 3]``, ``offsets: [F]``), touching included."""
    d = b - a
    room = offsets - a @ normals.T  # [..., F] how far a may still move along each normal
    rate = d @ normals.T  # [..., F] how fast the segment moves along it
    with np.errstate(divide="ignore", invalid="ignore"):
        t = room / rate
    t_exit = np.min(np.where(rate > 0, t, np.inf), axis=-1)
    t_entry = np.max(np.where(rate < 0, t, -np.inf), axis=-1)
    outside = np.any((rate == 0) & (room < 0), axis=-1)  # parallel to a face, on its outer side
    return (np.maximum(t_entry, 0.0) <= np.minimum(t_exit, 1.0)) & ~outside


def _cosine_blend(ramp_steps: int, total_steps: int) -> np.ndarray:
    """[total_steps, 1, 1] blend weights rising from 0 to 1 over ``ramp_steps`` (a cosine), then held at 1."""
    s = np.minimum(1.0, np.arange(1, total_steps + 1) / ramp_steps)
    return (0.5 - 0.5 * np.cos(np.pi * s))[:, None, None]


class GraspRoutine:
    """The grasp routine of ``stepper``'s W worlds, run by :meth:`run` after each episode; its settings are
    the stepper's config (``grasp``, ``gripper``)."""

    def __init__(self, stepper: Stepper):
        self.stepper = stepper
        self._mujoco: MujocoGraspRoutine | None = None
        """The MuJoCo copy of the stepper's model, converted at the first run on MuJoCo."""

    def run(self) -> GraspOutcome:
        """Close the gripper, return the arm to its initial configuration, and judge each world."""
        s = self.stepper
        cfg = s.cfg.grasp
        hands = s.hand_poses()
        reach = hands[:, :3, 3] - np.stack([t.tool_pose[:3, 3] for t in s.true_grasps])
        # The reach's horizontal part along the fingers' closing direction (which closing can take up, by
        # pushing the part between the fingers) and square to it (which it cannot).
        closing = hands[:, :2, 1] / np.maximum(np.linalg.norm(hands[:, :2, 1], axis=1, keepdims=True), 1e-9)
        reach_closing = np.abs(np.sum(reach[:, :2] * closing, axis=1))
        reach_lateral = np.abs(reach[:, 0] * closing[:, 1] - reach[:, 1] * closing[:, 0])
        q_now, _ = s.joint_state()
        # [K, W, 7] arm targets: (a descent,) held while closing, then a cosine blend back to the initial
        # configuration.
        descending = np.empty((0, *q_now.shape))
        if cfg.descend:
            q_low = self._descended(q_now)
            if not np.array_equal(q_low, q_now):  # where no world descends, the routine closes at once
                descending = q_now + _cosine_blend(cfg.descend_steps, cfg.descend_steps) * (q_low - q_now)
                q_now = q_low
        closing = np.broadcast_to(q_now, (cfg.close_steps, *q_now.shape))
        back = _cosine_blend(cfg.return_steps, cfg.return_steps + cfg.hold_steps)
        returning = q_now + back * (s.initial_q - q_now)
        g = s.cfg.gripper
        # Held open on the way down: closing during the descent left the jaw 5 mm high on a washer.
        first_grip = -g.grip_force if len(descending) else g.grip_force
        if cfg.solver == "mujoco":
            if self._mujoco is None:
                self._mujoco = MujocoGraspRoutine(s, cfg.mujoco_substeps, cfg.mujoco_timeconst)
            mj = self._mujoco

            def grip(force: float) -> None:  # [N] per finger, > 0 closes
                mj.set_gains(cfg.arm_kp, cfg.arm_kd, g.finger_kd, force)

            grip(first_grip)
            mj.load(s)
            run = self._on_mujoco
        else:
            s.set_gains(cfg.arm_kp, cfg.arm_kd, 0.0, g.finger_kd)
            s.model.shape_material_kf.fill_(s.cfg.sim.contact_kf)

            def grip(force: float) -> None:
                s.finger_force = -force

            grip(first_grip)
            run = self._on_featherstone
        if len(descending):
            run(descending)
            grip(g.grip_force)
        pushed = np.linalg.norm((s.object_poses()[:, :3] - s.object_start[:, :3])[:, :2], axis=1)
        held_0 = run(closing)
        s.check_finite(s.state_0.joint_q.numpy()[None], "joint positions")
        run(returning)
        s.check_finite(s.state_0.joint_q.numpy()[None], "joint positions")
        held_1 = self._object_in_tool()
        lift = self._object_bottom() - s.task.table_top_z
        offset = np.linalg.norm(held_1, axis=1)
        slip = np.linalg.norm(held_1 - held_0, axis=1)
        closed_offset = np.linalg.norm(held_0, axis=1)
        between = self._between_pads()
        if cfg.judgement == "held":
            success, reason = judge_held(
                lift, closed_offset, pushed, slip, between, cfg.min_lift, cfg.max_offset, cfg.max_slip, cfg.max_push
            )
        else:
            success, reason = judge_lifted(lift, offset, closed_offset, pushed, cfg.min_lift, cfg.max_offset)
        s.episode_gains()
        return GraspOutcome(
            success=success,
            lift=lift,
            offset=offset,
            slip=slip,
            reach_xy=np.linalg.norm(reach[:, :2], axis=1),
            reach_z=reach[:, 2],
            reach_closing=reach_closing,
            reach_lateral=reach_lateral,
            pushed=pushed,
            closed_offset=closed_offset,
            between_pads=between,
            posture_offset=np.linalg.norm(held_1 - self._requested_in_tool(), axis=1),
            reason=reason,
        )

    def _descended(self, q_arm: np.ndarray) -> np.ndarray:
        """[W, 7] arm configurations with each tool frame at ``q_arm: [W, 7]`` levelled (approach straight down,
        the closing direction's yaw kept) and lowered along the world's z to its (believed) grasping posture's
        height, where it ended above that height by at most ``grasp.descend_max``; elsewhere, and where the
        IK cannot reach it, ``q_arm``."""
        s = self.stepper
        tools = s.hand_poses()
        grasp_z = np.array([g.tool_pose[2, 3] for g in s.grasps])
        above = tools[:, 2, 3] - grasp_z
        high = (above > 0.0) & (above <= s.cfg.grasp.descend_max)
        # The jaw levelled: a tilt of 10 deg puts one fingertip 5 mm above the other across a 6 cm part,
        # more than a washer is tall. The closing direction keeps its yaw.
        closing = tools[:, :3, 1].copy()
        closing[:, 2] = 0.0
        closing /= np.linalg.norm(closing, axis=1, keepdims=True)
        approach = np.broadcast_to([0.0, 0.0, -1.0], closing.shape)
        tools[:, :3, 0] = np.cross(closing, approach)
        tools[:, :3, 1] = closing
        tools[:, :3, 2] = approach
        tools[:, 2, 3] = grasp_z
        # A jaw that ended at or below the grasp centre stays as it is: its fingertips are lower than
        # planned, and levelling it there swung a finger against a tall cylinder (2 of 20 trials lost).
        # One that ended far above did not reach the part: the routine finishes an approach, it does not
        # make one. A pose out of reach closes where it is. (Each IK problem is solved on its own, so
        # solving only these worlds' gives them the same configurations.)
        q_low = q_arm.copy()
        if high.any():
            q_high, reached = tool_ik(s, tools[high], q_init=q_arm[high])
            q_low[np.flatnonzero(high)[reached]] = q_high[reached]
        return q_low

    def _on_featherstone(self, arm_targets: np.ndarray) -> np.ndarray:
        """Step the grasp routine towards ``arm_targets: [K, W, 7]`` [rad] on the episode's solver;
        returns the object in the tool frame [W, 3] at the end."""
        s = self.stepper
        for targets in arm_targets:
            s.set_targets(targets, 0.0)
            s.actuate(None)
            s.simulate(s.cfg.sim.grasp_substeps)
        return self._object_in_tool()

    def _on_mujoco(self, arm_targets: np.ndarray) -> np.ndarray:
        """The same on MuJoCo; the Newton state follows each step when recording, else at the end."""
        s, mj = self.stepper, self._mujoco
        for targets in arm_targets:
            mj.step(targets)
            if s.recorder is not None:
                mj.store(s)
                s.recorder.frame()
        mj.store(s)
        return self._object_in_tool()

    def _between_pads(self) -> np.ndarray:
        """[W] bool: whether a segment across the jaw, from a point of one finger's pad to the same point
        of the other's (a 3 x 5 grid over the pads), crosses the object's convex hull."""
        s = self.stepper
        g = s.gripper
        x, z = np.meshgrid(np.linspace(-0.5, 0.5, 3) * g.finger_width, np.linspace(0.0, 1.0, 5) * g.finger_length)
        pads = []  # per finger, the grid [K, 3] in the world [W, K, 3]: its inner face is its frame's y = 0
        bq = s.state_0.body_q.numpy()[s.finger_body].astype(np.float64)  # [W, 2, 7]
        for f, side in enumerate((1.0, -1.0)):
            tilt = side * g.pad_tilt  # about the finger's x axis, as the URDF puts it
            local = np.stack([x.ravel(), -np.sin(tilt) * z.ravel(), np.cos(tilt) * z.ravel()], axis=1)
            rot = np.stack([matrix_from_quat(q[3:]) for q in bq[:, f]])
            pads.append(np.einsum("wij,kj->wki", rot, local) + bq[:, f, None, :3])
        obj = s.object_poses()
        r_obj = np.stack([matrix_from_quat(q[3:]) for q in obj])
        # Into each object's frame, where its hull's faces are.
        a, b = (np.einsum("wji,wkj->wki", r_obj, p - obj[:, None, :3]) for p in pads)
        hull = s.task.object_mesh.convex_hull
        normals = np.asarray(hull.face_normals)
        offsets = np.sum(normals * hull.vertices[hull.faces[:, 0]], axis=1)
        return segments_cross_hull(a, b, normals, offsets).any(axis=1)

    def _requested_in_tool(self) -> np.ndarray:
        """[W, 3] the object's centre in the gripper frame of the requested grasping posture (planned on the
        true object where it was placed) [m]."""
        s = self.stepper
        return self._centre_in(np.stack([g.tool_pose for g in s.true_grasps]), s.object_start)

    def _object_in_tool(self) -> np.ndarray:
        """[W, 3] object centre in the tool frame [m]."""
        s = self.stepper
        return self._centre_in(s.hand_poses(), s.object_poses())

    def _centre_in(self, frames: np.ndarray, objects: np.ndarray) -> np.ndarray:
        """[W, 3] the centre of the objects at poses ``objects: [W, 7]`` in the frames ``frames: [W, 4, 4]`` [m]."""
        centre = self.stepper.task.object_mesh.bounds.mean(axis=0)
        out = np.zeros((len(objects), 3))
        for w, (frame, pose) in enumerate(zip(frames, objects)):
            c = pose[:3] + matrix_from_quat(pose[3:]) @ centre
            out[w] = (np.linalg.inv(frame) @ np.r_[c, 1.0])[:3]
        return out

    def _object_bottom(self) -> np.ndarray:
        """[W] height of each object's lowest (convex hull) point [m]."""
        obj = self.stepper.object_poses()
        hull = self.stepper.task.object_mesh.convex_hull.vertices
        return np.array([(hull @ matrix_from_quat(o[3:]).T + o[:3])[:, 2].min() for o in obj])
