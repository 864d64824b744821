"""Pinhole camera maths in the OpenCV convention (x right, y down, z forward), vectorised over pixels.

Every stage that lifts pixels to 3D (tabletop segmentation, geometric cross-view matching) or draws 3D
things into an image (robot capsules, teleop targets) goes through these few functions, so the
convention lives in one place. `T_world_cam` maps camera coordinates to world coordinates.
"""

from __future__ import annotations

import numpy as np


def intrinsics_from_fovy(width: int, height: int, fovy_deg: float) -> np.ndarray:
    """3 x 3 K for square pixels and a centred principal point.

    The principal point is at ((W - 1) / 2, (H - 1) / 2) because OpenCV pixel indices name pixel centres.
    """
    if width <= 0 or height <= 0 or not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"intrinsics: bad size {width}x{height} or fovy {fovy_deg}")
    f = (height / 2.0) / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """World-from-camera 4 x 4 for a camera at `eye` looking at `target` (OpenCV axes, y down).

    `up` is the world direction that should appear upwards in the image (default +z).
    """
    eye = np.asarray(eye, np.float64)
    up_v = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, np.float64)
    fwd = np.asarray(target, np.float64) - eye
    n = np.linalg.norm(fwd)
    if n < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z = fwd / n
    x = np.cross(z, up_v)
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= nx
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """H x W x 3 camera-frame directions with z = 1 through every pixel centre."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    Kinv = np.linalg.inv(K)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ Kinv.T


def depth_to_points_cam(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """H x W x 3 camera-frame points (metres) for a z-depth image; invalid pixels give z = 0 points."""
    h, w = depth.shape
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float64)
    return pixel_rays(K, w, h) * d[..., None]


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4 x 4 rigid transform to N x 3 points."""
    return points @ T[:3, :3].T + T[:3, 3]


def backproject(
    depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, mask: np.ndarray | None = None
) -> np.ndarray:
    """N x 3 world points of the valid (finite, > 0) depth pixels inside `mask`, in row-major pixel order."""
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        if mask.shape != depth.shape:
            raise ValueError(f"backproject: mask {mask.shape} does not match depth {depth.shape}")
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    K = np.asarray(K, np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return transform(np.stack([x, y, z], axis=1), np.asarray(T_world_cam, np.float64))


def project(
    points_world: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project N x 3 world points: (uv N x 2 pixels, camera z N, mask of points in front and inside the image)."""
    pts = np.asarray(points_world, np.float64).reshape(-1, 3)
    T_cam_world = np.linalg.inv(np.asarray(T_world_cam, np.float64))
    pc = transform(pts, T_cam_world)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = pc @ np.asarray(K, np.float64).T
        uv = uvw[:, :2] / uvw[:, 2:3]
    front = z > 1e-9
    uv = np.where(front[:, None], uv, np.nan)
    inside = (
        front & (uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5)
    )
    return uv, z, inside
