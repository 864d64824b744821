"""How far 3D points are from the robot's own solids, for telling the robot's pixels from what it holds.

The robot's capsules (`obeyed_core.robot.capsules`) enclose every collision primitive and are right for
finding WHERE in an image the robot may be, but a capsule around a box bulges far past the box's faces: the
2F-85 palm (55 x 130 mm) gets a capsule of radius ~4.6 cm, ~3 cm below the palm face, exactly where a grasped
object sits. Measured against that capsule, the top of every held object is "robot". So the distance that
decides is taken to the primitives themselves (boxes and cylinders, exact signed distances), except for the
fingers: where they stopped on a held object is unknown (the gripper state is a command), and their
open-pose capsules, a little inflated, cover both the open fingers and fingers closed on an object.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Capsule = tuple[np.ndarray, np.ndarray, float]  # (p0 world, p1 world, radius m)

#: Links measured by their open-pose capsules instead of their solids (see the module docstring).
FINGER_LINKS = ("left_finger_link", "right_finger_link")


def capsule_distance(points: np.ndarray, capsules: Sequence[Capsule]) -> np.ndarray:
    """Distance (m) from each of N x 3 world points to the nearest capsule surface (negative inside one)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    best = np.full(len(pts), np.inf)
    for p0, p1, r in capsules:
        a, b = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
        ab = b - a
        t = np.clip((pts - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(pts - (a + t[:, None] * ab), axis=1) - float(r)
        np.minimum(best, d, out=best)
    return best


def _box_sdf(q: np.ndarray) -> np.ndarray:
    """Signed distance from the per-axis excess `q` (|local| - half extents, N x D) to an axis-aligned box."""
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    result: np.ndarray = outside + inside
    return result


def solid_distance(points: np.ndarray, solids: Sequence[tuple[str, np.ndarray, tuple[float, ...]]]) -> np.ndarray:
    """Signed distance (m) from N x 3 world points to the nearest of `solids`, each (kind, world-from-solid 4 x 4,
    size): a "box" of full extents (sx, sy, sz) centred on its frame, or a "cylinder" (radius, length) along
    its frame's z."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    best = np.full(len(pts), np.inf)
    for kind, T, size in solids:
        local = (pts - T[:3, 3]) @ T[:3, :3]
        if kind == "box":
            q = np.abs(local) - np.asarray(size, np.float64) / 2
        elif kind == "cylinder":
            r, length = size
            q = np.stack([np.linalg.norm(local[:, :2], axis=1) - r, np.abs(local[:, 2]) - length / 2], 1)
        else:
            raise ValueError(f"solid_distance: unknown solid kind {kind!r} (box or cylinder)")
        np.minimum(best, _box_sdf(q), out=best)
    return best


def ur10e_distance(points: np.ndarray, q6: np.ndarray) -> np.ndarray:
    """Distance (m) from world points to the UR10e + 2F-85: arm and gripper body by their collision solids,
    the fingers by their open-pose capsules."""
    from obeyed_core.robot.capsules import robot_capsules
    from obeyed_core.robot.geometry import ARM_LINK_NAMES, GRIPPER_LINK_NAMES, LINK_GEOMETRY, link_poses

    poses = link_poses(q6, 0.0)
    solids = [(p.kind, poses[link] @ p.T, p.size)
              for link in ARM_LINK_NAMES + GRIPPER_LINK_NAMES if link not in FINGER_LINKS
              for p in LINK_GEOMETRY[link] if p.collide]  # fmt: skip
    fingers = [(c.p0, c.p1, c.radius) for c in robot_capsules(q6, 0.0) if c.link in FINGER_LINKS]
    return np.minimum(solid_distance(points, solids), capsule_distance(points, fingers))
