"""Capsules covering the robot's solid links, for labelling the robot in camera images.

A segmenter projects these into each view to tell robot pixels from the objects the robot touches; they
come from the same primitives as the URDF's collisions (`geometry.LINK_GEOMETRY`), a little inflated so
labels err towards "robot".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from obeyed_core.robot.geometry import (
    ARM_LINK_NAMES,
    GRIPPER_LINK_NAMES,
    LINK_GEOMETRY,
    Primitive,
    link_poses,
)
from obeyed_core.robot.gripper import FINGER_STROKE

CAPSULE_MARGIN = 0.005  # metres added to every radius, on top of 5 %: labels err towards "robot"


@dataclass(frozen=True, eq=False)
class RobotCapsule:
    """A world-frame capsule covering one collision primitive of a robot link."""

    link: str
    kind: Literal["robot_arm", "gripper"]
    p0: np.ndarray  # (3,)
    p1: np.ndarray  # (3,)
    radius: float


def _primitive_segment(p: Primitive) -> tuple[np.ndarray, np.ndarray, float]:
    """Segment (primitive frame endpoints) and radius of a capsule enclosing the primitive."""
    if p.kind == "cylinder":
        r, length = p.size
        return np.array([0, 0, -length / 2]), np.array([0, 0, length / 2]), r
    sizes = np.asarray(p.size)
    k = int(np.argmax(sizes))
    others = np.delete(sizes, k)
    e = np.zeros(3)
    e[k] = sizes[k] / 2
    return -e, e, float(np.linalg.norm(others)) / 2


def _local_capsules() -> dict[str, list[tuple[np.ndarray, np.ndarray, float]]]:
    out: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] = {}
    for link, prims in LINK_GEOMETRY.items():
        caps = []
        for p in prims:
            if not p.collide:
                continue
            a, b, r = _primitive_segment(p)
            caps.append((p.T[:3, :3] @ a + p.T[:3, 3], p.T[:3, :3] @ b + p.T[:3, 3], r * 1.05 + CAPSULE_MARGIN))
        out[link] = caps
    return out


_LOCAL_CAPSULES = _local_capsules()


def robot_capsules(q6: np.ndarray, gripper_opening: float = 0.0) -> list[RobotCapsule]:
    """Capsules covering arm and gripper in the world, each tagged with its link and ground-truth kind.

    `gripper_opening` is the finger joint position in metres, as in FINGER_JOINTS: 0 = fully open (the
    default, the widest and so the conservative choice) .. FINGER_STROKE = closed.
    """
    poses = link_poses(q6, float(np.clip(gripper_opening, 0.0, FINGER_STROKE)))
    out: list[RobotCapsule] = []
    for link in ARM_LINK_NAMES + GRIPPER_LINK_NAMES:
        T = poses[link]
        kind: Literal["robot_arm", "gripper"] = "robot_arm" if link in ARM_LINK_NAMES else "gripper"
        for a, b, r in _LOCAL_CAPSULES[link]:
            out.append(RobotCapsule(link, kind, T[:3, :3] @ a + T[:3, 3], T[:3, :3] @ b + T[:3, 3], r))
    return out


def link_capsules(q6: np.ndarray, gripper_opening: float = 0.0) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(p0, p1, radius) world capsules covering arm and gripper, for projecting the robot into images.

    `gripper_opening` is the finger joint position (m): 0 = open .. FINGER_STROKE = closed. robot_capsules
    gives the same capsules tagged with link name and kind (robot_arm / gripper).
    """
    return [(c.p0, c.p1, c.radius) for c in robot_capsules(q6, gripper_opening)]

