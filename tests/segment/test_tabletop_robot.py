"""The tabletop segmenter tells the robot apart in 3D: a held object is its own proposal, never merged into
the fingers, and no piece of the arm or gripper is proposed as an object."""

from __future__ import annotations

import numpy as np
import pytest
from rgbd_scene import Scene, box, capsule, plane_xy, table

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


# The real UR10e + 2F-85 over the table, gripper pointing down, holding a box pressed up against the palm
# (as the scripted grasp leaves it): the palm is a 55 x 130 mm box whose enclosing capsule bulges ~3 cm
# below its face, so measuring points against that capsule calls the held box's top the robot.
Q6_DOWN = np.array([2.825, -1.416, 2.027, -2.181, -1.571, 1.905])
HELD = ((-0.05, -0.03, 0.109), (0.05, 0.03, 0.19))  # in the gripper base (flange) frame, just under the palm


def _posed(T: np.ndarray, local: np.ndarray) -> np.ndarray:
    return local @ T[:3, :3].T + T[:3, 3]


def _primitive_points(prim: object, T_link: np.ndarray) -> np.ndarray:
    from rgbd_scene import capsule as capsule_points

    T = T_link @ prim.T  # type: ignore[attr-defined]
    if prim.kind == "box":  # type: ignore[attr-defined]
        half = np.asarray(prim.size) / 2  # type: ignore[attr-defined]
        return _posed(T, box(tuple(-half), tuple(half)))
    r, length = prim.size  # type: ignore[attr-defined]
    return _posed(T, capsule_points((0, 0, -length / 2), (0, 0, length / 2), r))


@pytest.fixture(scope="module")
def ur10e_held() -> tuple:
    from obeyed_core.robot.geometry import LINK_GEOMETRY, link_poses
    from obeyed_core.robot.gripper import FINGER_STROKE

    finger = FINGER_STROKE - HELD[1][1]  # the fingers stopped on the box's sides
    poses = link_poses(Q6_DOWN, finger)
    tcp = poses["gripper_base_link"][:3, 3]
    s = Scene().add(0, plane_xy((tcp[0] - 0.3, tcp[0] + 0.3), (tcp[1] - 0.3, tcp[1] + 0.3), 0.0), (120, 110, 100))
    for k, link in enumerate(("gripper_base_link", "left_finger_link", "right_finger_link"), start=1):
        pts = [_primitive_points(p, poses[link]) for p in LINK_GEOMETRY[link] if p.collide]
        s.add(k, np.concatenate(pts), (40, 40, 40))
    s.add(4, _posed(poses["gripper_base_link"], box(*HELD)), (200, 40, 40))
    robot_points = np.concatenate([s.parts[k][0] for k in (1, 2, 3)])  # hidden surfaces too
    frame, ids = s.render(eye=tuple(tcp + np.array([0.25, 0.1, 0.12])), target=tuple(tcp - np.array([0, 0, 0.13])))
    return frame, ids, robot_points


def test_a_box_held_against_the_palm_is_not_taken_for_the_palm(ur10e_held: tuple) -> None:
    from scipy.spatial import cKDTree

    from obeyed_core.geometry.camera import backproject

    frame, ids, robot_points = ur10e_held
    held, robot_gt = ids == 4, (ids >= 1) & (ids <= 3)
    assert held.sum() > 1000 and robot_gt.sum() > 1000  # both well in view
    seg = TabletopSegmenter()
    p = seg.segment(frame, np.r_[Q6_DOWN, 1.0])
    assert p.classes[-1] == "robot_arm"
    # The rule is "within robot_margin of the robot": the held box's pixels clearly farther than that from
    # the robot's real surfaces (the palm, the fingers where they stopped) must not be the robot's.
    depth = np.asarray(frame.depth, np.float64)
    far = np.zeros(held.shape, bool)
    far[held] = cKDTree(robot_points).query(backproject(depth, frame.K, frame.T_world_cam, held))[0] > (
        seg.robot_margin + 0.005)
    assert far.sum() > 0.7 * held.sum()
    # (the open-pose finger capsules still reach a sliver of the box's sides: 2 %; the palm's capsule, 10 %)
    assert (p.masks[-1] & far).sum() < 0.05 * far.sum(), "the held box is in the robot proposal"
    objects = [m for m, c in zip(p.masks, p.classes, strict=True) if c == "object"]
    assert max((m & far).sum() for m in objects) > 0.75 * far.sum()  # (a face the finger cuts off is too small)
    assert _iou(p.masks[-1], robot_gt) > 0.7
