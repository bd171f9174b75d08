"""The scene's fixed camera over W worlds: reads a state, returns images; the simulation is untouched.

Newton's ray-traced ``SensorCamera`` renders every world from the stage camera's pose at the config's
resolution; the objects' colours can be changed per world (:meth:`Camera.set_object_colours`).
"""

from __future__ import annotations

import colorsys

import newton
import numpy as np
import warp as wp
from newton.sensors import SensorCamera

from wgps.config import CameraConfig, WorldConfig
from wgps.errors import WgpsError
from wgps.scene.prims import SceneError
from wgps.scene.stage import TaskScene
from wgps.transforms import matrix_from_quat, quat_from_matrix, to_wp_transform


def random_colours(n: int, share: float, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] sRGB object colours: a ``share`` of them uniform in hue, saturation and brightness (>= 0.25),
    the others NaN (the object's own colour)."""
    hsv = rng.uniform([0.0, 0.0, 0.25], [1.0, 1.0, 1.0], (n, 3))
    rgb = np.array([colorsys.hsv_to_rgb(*c) for c in hsv])
    rgb[rng.uniform(0.0, 1.0, n) >= share] = np.nan
    return rgb


def check_resolution(task: TaskScene, cfg: WorldConfig) -> None:
    """The images are rendered at ``cfg.camera``'s size: a stage camera declaring another is an error."""
    cam, cc = task.camera, cfg.camera
    if cam.width is None or (cam.width, cam.height) == (cc.width, cc.height):
        return
    raise SceneError(
        f"{task.path}: camera {cam.prim_path} declares wgps:resolution {cam.width}x{cam.height} but the config "
        f"renders {cc.width}x{cc.height} (camera.width x camera.height); run with --camera.width {cam.width} "
        f"--camera.height {cam.height}, or change the stage's wgps:resolution to ({cc.width}, {cc.height})"
    )


class Camera:
    """The task's camera over the W worlds of ``model``.

    Args:
        model: the Newton model of the worlds (its shape colours are what :meth:`set_object_colours` sets).
        task: the task stage (camera pose, field of view, light).
        cfg: the image size and shadows.
        object_body: [W] the object's body in each world (rising with the world index).
    """

    def __init__(self, model: newton.Model, task: TaskScene, cfg: CameraConfig, object_body: np.ndarray):
        self.model, self.task, self.cfg = model, task, cfg
        self.num_worlds = len(object_body)
        self.object_body = object_body
        self._sensor = None
        """(sensor, rays, camera transforms, image buffer), made by the first render."""
        self._object_colours: np.ndarray | None = None
        """[shapes, 3] the model's own shape colours, kept by the first set_object_colours."""
        self._object_shapes: np.ndarray | None = None
        """[S] the objects' shapes, and [S] the world of each (both found by the first set_object_colours)."""
        self._object_shape_world: np.ndarray | None = None

    def set_object_colours(self, rgb: np.ndarray | None) -> None:
        """Draw each world's object in ``rgb: [W, 3]`` (sRGB in [0, 1]) in :meth:`render`; a NaN row or None:
        its own colour."""
        if self._object_colours is None:
            body = self.model.shape_body.numpy()
            self._object_shapes = np.flatnonzero(np.isin(body, self.object_body))
            # object_body rises with the world index: a shape's world is its body's rank
            self._object_shape_world = np.searchsorted(self.object_body, body[self._object_shapes])
            self._object_colours = self.model.shape_color.numpy().copy()  # on the CPU .numpy() is a view
        colours = self._object_colours.copy()
        if rgb is not None:
            rgb = np.asarray(rgb, dtype=np.float32)
            if rgb.shape != (self.num_worlds, 3):
                raise WgpsError(f"object colours must be [{self.num_worlds}, 3], got {rgb.shape}")
            shape_rgb = rgb[self._object_shape_world]
            given = np.isfinite(shape_rgb).all(axis=1)
            colours[self._object_shapes[given]] = shape_rgb[given]
        self.model.shape_color.assign(colours)  # the renderer reads this array in place

    def render(self, state: newton.State, object_moves: np.ndarray | None = None) -> np.ndarray:
        """[W, H, W_px, 3] uint8 RGB images of each world at ``state``.

        ``object_moves``: [W, 4, 4] world-frame moves drawn applied to each world's object (the move from
        its true pose to the one given to the planner, say); ``state`` is restored before returning.
        """
        cam, cc = self.task.camera, self.cfg
        device = self.model.device
        if self._sensor is None:
            # A light grey backdrop (the default is black) so the dark robot stands out.
            sensor = SensorCamera(self.model, default_clear_data=SensorCamera.ClearData(clear_color=0xFFB4B4B4))
            light = wp.vec3f(*self.task.light_direction.astype(np.float32))
            sensor.create_default_light(enable_shadows=cc.shadows, direction=light)
            sensor.default_render_config.enable_shadows = cc.shadows
            rays = SensorCamera.compute_camera_rays_pinhole(
                cc.width, cc.height, camera_fov=cam.vertical_fov, device=device
            )
            pose = to_wp_transform(cam.camera_to_world)
            transforms = wp.array([pose] * self.num_worlds, dtype=wp.transformf, device=device)
            image = sensor.allocate_image_color(self.num_worlds, cc.width, cc.height)
            self._sensor = (sensor, rays, transforms, image)
        sensor, rays, transforms, image = self._sensor
        true_body_q = None
        if object_moves is not None:
            true_body_q = wp.clone(state.body_q)
            body_q = true_body_q.numpy().copy()  # on the CPU numpy() is a view of the clone
            for w, b in enumerate(self.object_body):
                m = np.eye(4)
                m[:3, :3], m[:3, 3] = matrix_from_quat(body_q[b, 3:].astype(np.float64)), body_q[b, :3]
                m = object_moves[w] @ m
                body_q[b, :3], body_q[b, 3:] = m[:3, 3], quat_from_matrix(m[:3, :3])
            state.body_q.assign(body_q)
        try:
            self.model.bvh_refit_shapes(state)
            sensor.update(state, transforms, rays, color_image=image)
        finally:
            if true_body_q is not None:
                wp.copy(state.body_q, true_body_q)
        rgba = image.numpy().view(np.uint8).reshape(self.num_worlds, cc.height, cc.width, 4)
        return np.ascontiguousarray(rgba[..., :3])
