"""Pinhole look-at camera models built from `layout.py`, so the scenario sampler and the SAPIEN world agree.

The sampler orders the spatial protocol's row by where the objects land in the base camera image; the world
renders that image. Both must use the same intrinsics and pose, so both build them here.
Convention: OpenCV camera frame (x right, y down, z forward); `T_world_cam` is world-from-camera.
"""

from __future__ import annotations

import math

import numpy as np

from obeyed_core.sim import layout


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """3x3 K with square pixels and the principal point at the image centre (as SAPIEN sets it)."""
    if not 0.0 < fovy_deg < 180.0 or width <= 0 or height <= 0:
        raise ValueError(f"bad camera: fovy {fovy_deg} deg, size {width} x {height}")
    f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def look_at_opencv(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """World-from-camera 4x4 (OpenCV axes) for a camera at `eye` looking at `target`, image up ~ `up`."""
    eye = np.asarray(eye, float)
    target = np.asarray(target, float)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def project_points(K: np.ndarray, T_world_cam: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N x 2, u right / v down) and camera depths (N) of world points (N x 3)."""
    pts = np.atleast_2d(np.asarray(points, float))
    T_cam_world = np.linalg.inv(T_world_cam)
    cam = pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = cam[:, 2]
    safe = np.where(np.abs(z) < 1e-12, 1e-12, z)
    uv = (cam[:, :2] / safe[:, None]) @ K[:2, :2].T + K[:2, 2]
    return uv, z


def base_camera_look_at() -> tuple[np.ndarray, np.ndarray]:
    """(K 3x3, T_world_cam 4x4 OpenCV) of the fixed over-the-shoulder base camera in `layout.py`."""
    width, height = layout.IMAGE_SIZE
    K = intrinsics_from_fovy(layout.FOVY_DEG, width, height)
    T = look_at_opencv(layout.BASE_CAMERA_EYE, layout.BASE_CAMERA_TARGET)
    return K, T
