"""The batched Newton world: W copies of the task (robot, gripper, table, object) in one model.

- :mod:`~wgps.world.builder`: config + task stage + URDF -> the Newton model and its indices;
- :mod:`~wgps.world.stepper`: reset, step, the state vector ``x [W, 32]``, graph capture, the
  linearisation surface;
- :mod:`~wgps.world.kernels`: the step's Warp kernels (actuation, end-effector terms);
- :mod:`~wgps.world.camera`: images of a state, object colours;
- :mod:`~wgps.world.world`: :class:`World`, all of these plus the grasp routine (:mod:`wgps.grasp.routine`).
"""

from wgps.grasp.routine import PUSHED_AWAY, GraspOutcome
from wgps.world.builder import Template, WorldModel
from wgps.world.camera import Camera, random_colours
from wgps.world.stepper import DQ, DX, N_POINTS, Stepper, random_conditions
from wgps.world.world import World

__all__ = [
    "DQ",
    "DX",
    "N_POINTS",
    "PUSHED_AWAY",
    "Camera",
    "GraspOutcome",
    "Stepper",
    "Template",
    "World",
    "WorldModel",
    "random_colours",
    "random_conditions",
]
