"""The World: W worlds of the grasping task, stepped together in one Newton model, seen by the camera,
and grasped after the episode."""

from __future__ import annotations

import numpy as np

from wgps.config import WorldConfig
from wgps.grasp.routine import GraspOutcome, GraspRoutine
from wgps.scene.stage import TaskScene
from wgps.world.builder import Template
from wgps.world.camera import Camera
from wgps.world.stepper import Stepper


class World(Stepper):
    """W worlds of the grasping task, stepped together in one Newton model.

    Args:
        cfg: the world configuration.
        num_worlds: W, the number of worlds (conditions x samples).
        task: an already loaded task stage (else read from ``cfg.scene``).
        requires_grad: allocate gradients (for linearising the step through ``wp.Tape``).

    The model and its indices come from :class:`~wgps.world.builder.WorldModel`; the episode (``reset``,
    ``step``, ``state``, ``observation``) and the surface that linearises its step
    (:mod:`wgps.dynamics.analytic`: :meth:`replica`, :meth:`place_joint_state`, :meth:`collide`,
    :meth:`gravity_into`, :meth:`launch_actuation`, :meth:`launch_eef_terms`, :meth:`actuate`,
    :meth:`simulate`) from :class:`~wgps.world.stepper.Stepper`. A World adds :attr:`camera`
    (:meth:`render`, :meth:`set_object_colours`) and :attr:`grasping` (:meth:`grasp`).
    """

    def __init__(
        self,
        cfg: WorldConfig,
        num_worlds: int = 1,
        task: TaskScene | None = None,
        requires_grad: bool = False,
        _template: Template | None = None,
    ):
        super().__init__(cfg, num_worlds, task, requires_grad, _template)
        #: The scene's fixed camera over these worlds.
        self.camera = Camera(self.model, self.task, self.cfg.camera, self.object_body)
        #: The grasp routine run on these worlds after an episode.
        self.grasping = GraspRoutine(self)

    def render(self, object_at_given_pose: bool = False) -> np.ndarray:
        """[W, H, W_px, 3] uint8 RGB images of each world from the scene's fixed camera.

        ``object_at_given_pose``: draw each world's object moved by the error of the pose given to the
        planner (:meth:`reset`), as if it stood where the planner was told, carried along when it moves;
        the simulation is untouched. An image that agrees with the wrong pose: the control that shows
        whether a policy's tolerance of that error comes from what it sees.
        """
        moves = self.given_from_true if object_at_given_pose and self.misled else None
        return self.camera.render(self.state_0, moves)

    def set_object_colours(self, rgb: np.ndarray | None) -> None:
        """Draw each world's object in ``rgb: [W, 3]`` (sRGB in [0, 1]) in :meth:`render`; a NaN row or None:
        its own colour."""
        self.camera.set_object_colours(rgb)

    def grasp(self) -> GraspOutcome:
        """Close the gripper, return the arm to its initial configuration, and judge each world."""
        return self.grasping.run()
