"""Rigid transforms between numpy matrices and Warp (quaternions are (x, y, z, w))."""

from __future__ import annotations

import math

import numpy as np
import warp as wp


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] -> quaternion (x, y, z, w)."""
    tr = np.trace(m)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def to_wp_transform(m: np.ndarray) -> wp.transform:
    """[4, 4] homogeneous matrix -> Warp transform."""
    return wp.transform(wp.vec3(*m[:3, 3]), wp.quat(*quat_from_matrix(m[:3, :3])))


def placed_pose(placement: np.ndarray, condition) -> np.ndarray:
    """[4, 4] the pose of an object whose stage placement is ``placement`` [4, 4] at ``condition`` [dx [m],
    dy [m], yaw [rad]]: moved by dx, dy and turned by yaw about the world's vertical."""
    dx, dy, yaw = condition
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    pose = np.array(placement, dtype=np.float64)
    pose[:3, :3] = rz @ pose[:3, :3]
    pose[0, 3] += dx
    pose[1, 3] += dy
    return pose
