"""Synthetic RGB-D for segmenter tests: surfaces sampled as dense coloured points and z-buffered into a
pinhole camera, giving depth, colour and the instance id of every pixel (0 = table, -1 = nothing)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from obeyed_core.geometry import intrinsics_from_fovy, look_at
from obeyed_core.types import CameraFrame

STEP = 0.0015  # metres between surface samples: well under a pixel's footprint at these distances


def _grid(a: float, b: float) -> np.ndarray:
    return np.arange(a, b + 1e-9, STEP)


def plane_xy(x: tuple[float, float], y: tuple[float, float], z: float) -> np.ndarray:
    gx, gy = np.meshgrid(_grid(*x), _grid(*y))
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], 1)


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """Points on the six faces of an axis-aligned box."""
    faces = []
    for ax in range(3):
        others = [o for o in range(3) if o != ax]
        ga, gb = np.meshgrid(_grid(lo[others[0]], hi[others[0]]), _grid(lo[others[1]], hi[others[1]]))
        for v in (lo[ax], hi[ax]):
            p = np.zeros((ga.size, 3))
            p[:, others[0]], p[:, others[1]], p[:, ax] = ga.ravel(), gb.ravel(), v
            faces.append(p)
    return np.concatenate(faces)


def capsule(p0: tuple[float, ...], p1: tuple[float, ...], r: float) -> np.ndarray:
    """Points on a capsule's surface (cylinder and the two half spheres)."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    u = axis / length
    e1 = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    ang = np.arange(0, 2 * np.pi, STEP / r)
    t = _grid(0.0, length)
    T, A = np.meshgrid(t, ang)
    cyl = a + T.ravel()[:, None] * u + r * (np.cos(A).ravel()[:, None] * e1 + np.sin(A).ravel()[:, None] * e2)
    n = int(4 * np.pi * r * r / STEP**2)
    d = np.random.default_rng(0).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    caps = np.concatenate([a + r * d, b + r * d])
    return np.concatenate([cyl, caps])


@dataclass
class Scene:
    """Surfaces (points, colour) by instance id; id 0 is the table."""

    parts: dict[int, tuple[np.ndarray, tuple[int, int, int]]] = field(default_factory=dict)

    def add(self, iid: int, points: np.ndarray, color: tuple[int, int, int]) -> Scene:
        self.parts[iid] = (points, color)
        return self

    def render(self, eye: tuple[float, ...], target: tuple[float, ...], w: int = 240, h: int = 180,
               fovy: float = 50.0) -> tuple[CameraFrame, np.ndarray]:
        K = intrinsics_from_fovy(w, h, fovy)
        T = look_at(np.asarray(eye, float), np.asarray(target, float))
        depth = np.full(h * w, np.inf)
        ids = np.full(h * w, -1)
        rgb = np.zeros((h * w, 3), np.uint8)
        Tinv = np.linalg.inv(T)
        for iid, (pts, col) in self.parts.items():
            pc = pts @ Tinv[:3, :3].T + Tinv[:3, 3]
            z = pc[:, 2]
            ok = z > 0.05
            u = np.round(K[0, 0] * pc[ok, 0] / z[ok] + K[0, 2]).astype(int)
            v = np.round(K[1, 1] * pc[ok, 1] / z[ok] + K[1, 2]).astype(int)
            zi = z[ok]
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            flat, zi = v[inside] * w + u[inside], zi[inside]
            order = np.argsort(-zi)  # far first: the nearest write wins
            flat, zi = flat[order], zi[order]
            closer = zi < depth[flat]
            flat, zi = flat[closer], zi[closer]
            depth[flat], ids[flat] = zi, iid
            rgb[flat] = col
        depth = np.where(np.isfinite(depth), depth, 0.0).reshape(h, w)
        frame = CameraFrame(rgb.reshape(h, w, 3), K, T, depth=depth.astype(np.float32))
        return frame, ids.reshape(h, w)


def table() -> np.ndarray:
    return plane_xy((-0.4, 0.4), (-0.4, 0.4), 0.0)
