"""Rigid transforms for the target: camera -> robot base (static extrinsics) -> map (robot pose).

Homogeneous 4x4 matrices ``T_a_b`` map points in frame b to frame a. Pixel + depth
deprojection lives in edge_app.tracking.positions; this module starts from camera-frame
points (OpenCV optical convention: x right, y down, z forward).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from edge_app.reid.settings import TransformSettings


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (radians; the ROS/URDF convention)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def quaternion_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """Rotation of a unit quaternion (normalised here; a zero quaternion is an error)."""
    q = np.array([qx, qy, qz, qw], np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"orientation quaternion {q.tolist()} is not a rotation")
    x, y, z, w = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def make_transform(rotation: np.ndarray, translation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(translation, np.float64)
    return t


def invert(t: np.ndarray) -> np.ndarray:
    r = t[:3, :3]
    return make_transform(r.T, -r.T @ t[:3, 3])


def transform_points(t: np.ndarray, points) -> np.ndarray:
    """``points`` [N, 3] (or [3]) mapped by ``t``; NaN stays NaN."""
    p = np.asarray(points, np.float64)
    return p @ t[:3, :3].T + t[:3, 3]


def camera_to_robot(settings: TransformSettings) -> np.ndarray:
    """``T_robot_camera`` from the configured static extrinsics."""
    roll, pitch, yaw = (math.radians(a) for a in settings.camera_rpy_deg)
    return make_transform(rpy_matrix(roll, pitch, yaw), settings.camera_translation)


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """``T_map_robot`` of a ground robot at (x, y) heading ``yaw`` (radians)."""
    return make_transform(rpy_matrix(0.0, 0.0, yaw), (x, y, z))


def pose_from_message(msg) -> np.ndarray:
    """``T_map_robot`` from a pose message (a recording channel or a ZeroMQ topic).

    Accepted: a 4x4 matrix; ``{"x", "y", "yaw"[, "z"]}``; or
    ``{"position": [x, y, z], "orientation": [qx, qy, qz, qw]}``.
    """
    if isinstance(msg, np.ndarray) or isinstance(msg, (list, tuple)):
        t = np.asarray(msg, np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError(f"robot pose: expected a finite 4x4 matrix, got shape {t.shape}")
        return t
    if not isinstance(msg, dict):
        raise ValueError(f"robot pose: unsupported message type {type(msg).__name__}")
    try:
        if "position" in msg:
            pos = [float(v) for v in msg["position"]]
            if len(pos) != 3:
                raise ValueError("position needs 3 numbers")
            return make_transform(quaternion_matrix(*[float(v) for v in msg["orientation"]]), pos)
        return planar_pose(float(msg["x"]), float(msg["y"]), float(msg["yaw"]), float(msg.get("z", 0.0)))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"robot pose message {msg!r}: {e}") from None


class TargetGeometry:
    """Camera-frame target position -> map frame, given the robot pose (identity when none)."""

    def __init__(self, settings: TransformSettings):
        self.t_robot_camera = camera_to_robot(settings)

    def to_map(self, xyz_camera, t_map_robot: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        p = np.asarray(xyz_camera, np.float64) if xyz_camera is not None else None
        if p is None or p.shape != (3,) or not np.all(np.isfinite(p)):
            return None
        t = self.t_robot_camera if t_map_robot is None else t_map_robot @ self.t_robot_camera
        return transform_points(t, p)
