"""The tabletop segmenter tells the robot apart in 3D: a held object is its own proposal, never merged into
the fingers, and no piece of the arm or gripper is proposed as an object."""

from __future__ import annotations

import numpy as np
import pytest
from rgbd_scene import Scene, box, capsule, table

from obeyed_core.segment import TabletopSegmenter

# A gripper over the table: a palm bar along y, two fingers hanging from it at y = +-OPEN when open, and a
# box held between them (the fingers closed on its sides, short of their full travel).
PALM = ((0.0, -0.07, 0.34), (0.0, 0.07, 0.34), 0.025)
OPEN, SHUT, HELD_HALF = 0.06, 0.0, 0.035
FINGER_R = 0.012


def _fingers(y: float) -> list[tuple[tuple[float, ...], tuple[float, ...], float]]:
    return [((0.0, s * y, 0.31), (0.0, s * y, 0.22), FINGER_R) for s in (-1, 1)]


def gripper_capsules(q6: np.ndarray, gripper: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The model's capsules: fingers from open (gripper 0) to fully shut (gripper 1)."""
    y = OPEN + (SHUT - OPEN) * float(gripper)
    return [(np.asarray(a), np.asarray(b), r) for a, b, r in [PALM, *_fingers(y)]]


@pytest.fixture(scope="module")
def held() -> tuple:
    y = HELD_HALF + FINGER_R  # where the fingers stopped: on the box's sides
    s = Scene().add(0, table(), (120, 110, 100))
    s.add(1, capsule(*PALM), (40, 40, 40))
    for k, (a, b, r) in enumerate(_fingers(y), start=2):
        s.add(k, capsule(a, b, r), (40, 40, 40))
    s.add(4, box((-0.03, -HELD_HALF, 0.20), (0.03, HELD_HALF, 0.30)), (200, 40, 40))
    s.add(5, box((0.15, -0.05, 0.0), (0.22, 0.02, 0.08)), (40, 160, 60))  # an object on the table
    return s.render(eye=(0.55, 0.0, 0.6), target=(0.0, 0.0, 0.22))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_a_held_object_is_its_own_proposal_not_part_of_the_gripper(held: tuple) -> None:
    frame, ids = held
    q = np.array([0, 0, 0, 0, 0, 0, 1.0])  # commanded closed: the fingers stopped on the box
    p = TabletopSegmenter(capsules=gripper_capsules).segment(frame, q)
    assert p.classes[-1] == "robot_arm"
    objects = [m for m, c in zip(p.masks, p.classes, strict=True) if c == "object"]
    best = max(objects, key=lambda m: _iou(m, ids == 4))
    assert _iou(best, ids == 4) > 0.8
    robot_gt = (ids >= 1) & (ids <= 3)
    assert (p.masks[-1] & (ids == 4)).sum() < 0.05 * (ids == 4).sum()  # the box is not in the robot
    assert _iou(p.masks[-1], robot_gt) > 0.8


def test_no_piece_of_the_gripper_is_proposed_as_an_object(held: tuple) -> None:
    frame, ids = held
    robot_gt = (ids >= 1) & (ids <= 3)
    for q6g in (0.0, 1.0):  # whatever the command says
        p = TabletopSegmenter(capsules=gripper_capsules).segment(frame, np.r_[np.zeros(6), q6g])
        for m, c in zip(p.masks, p.classes, strict=True):
            if c == "object":
                assert (m & robot_gt).sum() < 0.1 * m.sum(), "an object proposal is mostly robot"
        assert (p.masks[-1] & robot_gt).sum() > 0.9 * robot_gt.sum()
    p = TabletopSegmenter(capsules=gripper_capsules).segment(frame, np.r_[np.zeros(6), 1.0])
    assert max(_iou(m, ids == 5) for m in p.masks) > 0.8  # the object on the table is untouched
