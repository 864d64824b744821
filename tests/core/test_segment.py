"""Segmentation backends: sim ground truth, tabletop RGB-D (on a ray-cast scene), YOLO result conversion."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from obeyed_core.geometry import intrinsics_from_fovy, look_at, pixel_rays
from obeyed_core.segment import (
    SimSegmenter,
    TabletopSegmenter,
    drop_small_fragments,
    fit_plane_ransac,
    make_segmenter,
)
from obeyed_core.segment.yolo import results_to_proposals
from obeyed_core.types import CameraFrame, SegInfo

W, H = 720, 540


# ---------------------------------------------------------------------------------------------- sim


def _sim_frame(seg: np.ndarray, ids: dict[int, SegInfo]) -> CameraFrame:
    return CameraFrame(np.zeros((*seg.shape, 3), np.uint8), np.eye(3), np.eye(4), seg=seg, seg_ids=ids)


SIM_IDS = {
    0: SegInfo("background", "background"),
    1: SegInfo("table", "table"),
    10: SegInfo("shoulder_link", "robot_arm"),
    11: SegInfo("forearm_link", "robot_arm"),
    20: SegInfo("left_finger", "gripper"),
    30: SegInfo("ketchup bottle", "object"),
    31: SegInfo("apple", "object"),
    32: SegInfo("soup can", "object"),  # only a speck is visible
    33: SegInfo("never placed", "object"),
    40: SegInfo("grey bin", "bin"),
}


def _sim_seg() -> np.ndarray:
    seg = np.ones((120, 160), np.int32)
    seg[:10] = 0
    seg[20:40, 0:30] = 10
    seg[40:60, 0:30] = 11
    seg[60:70, 10:20] = 20
    seg[30:80, 60:80] = 30
    seg[100:102, 60:70] = 30  # a 20-px sliver of the bottle: still the bottle (ground truth has no noise)
    seg[30:50, 100:120] = 31
    seg[90:94, 120:125] = 32  # 20 px in total
    seg[80:110, 130:160] = 40
    return seg


def test_sim_proposals_merge_the_robot_and_sort_objects_by_name() -> None:
    seg = _sim_seg()
    p = make_segmenter("sim").segment(_sim_frame(seg, SIM_IDS))
    assert p.labels == ["apple", "grey bin", "ketchup bottle", "robot_arm"]
    assert p.classes == ["object", "object", "object", "robot_arm"]
    assert (p.scores == 1.0).all()
    np.testing.assert_array_equal(p.masks[3], np.isin(seg, [10, 11, 20]))  # arm + gripper, one proposal
    np.testing.assert_array_equal(p.masks[1], seg == 40)
    np.testing.assert_array_equal(p.masks[2], seg == 30)  # body and sliver: one object
    assert not p.masks.any(axis=0)[seg == 1].any()  # no table pixel in any proposal


def test_sim_order_is_stable_and_min_area_configurable() -> None:
    seg = _sim_seg()
    shuffled = dict(reversed(list(SIM_IDS.items())))
    a = SimSegmenter().segment(_sim_frame(seg, SIM_IDS))
    b = SimSegmenter().segment(_sim_frame(seg, shuffled))
    assert a.labels == b.labels
    np.testing.assert_array_equal(a.masks, b.masks)
    c = SimSegmenter(min_area=1).segment(_sim_frame(seg, SIM_IDS))
    assert "soup can" in c.labels and c.masks[c.labels.index("ketchup bottle")].sum() == (seg == 30).sum()


def test_sim_needs_ground_truth() -> None:
    with pytest.raises(ValueError, match="ground-truth"):
        SimSegmenter().segment(CameraFrame(np.zeros((4, 4, 3), np.uint8), np.eye(3), np.eye(4)))
    empty = SimSegmenter().segment(_sim_frame(np.ones((20, 20), np.int32), SIM_IDS))
    assert len(empty) == 0 and empty.masks.shape == (0, 20, 20)


def test_drop_small_fragments() -> None:
    m = np.zeros((50, 50), bool)
    m[5:15, 5:15] = True
    m[30:33, 30:33] = True
    out = drop_small_fragments(m, 30)
    assert out[5:15, 5:15].all() and not out[30:33, 30:33].any()
    assert not drop_small_fragments(np.zeros((5, 5), bool), 30).any()


# ---------------------------------------------------------------------------------------------- tabletop

Shape = tuple[Any, ...]


def ray_cast(
    shapes: list[Shape], eye: tuple[float, ...], target: tuple[float, ...]
) -> tuple[np.ndarray, ...]:
    """Depth and instance ids (0 table, -1 nothing, k = shapes[k - 1]) of a table z = 0 with boxes and cylinders.

    Boxes are ("box", lo xyz, hi xyz); cylinders are ("cyl", centre xy, radius, height), standing on the table.
    """
    K = intrinsics_from_fovy(W, H, 42.5)
    T = look_at(np.asarray(eye, float), np.asarray(target, float))
    rays = pixel_rays(K, W, H).reshape(-1, 3) @ T[:3, :3].T  # parameter t along a ray = camera z
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / rays[:, 2]
        p = o + t[:, None] * rays
        on_table = (t > 0) & (np.abs(p[:, 0] - 0.4) <= 0.85) & (np.abs(p[:, 1]) <= 0.85)
        best = np.where(on_table, t, np.inf)
        ids = np.where(on_table, 0, -1)
        for k, s in enumerate(shapes, start=1):
            if s[0] == "box":
                t1, t2 = (np.asarray(s[1]) - o) / rays, (np.asarray(s[2]) - o) / rays
                tmin = np.nanmax(np.minimum(t1, t2), axis=1)
                tmax = np.nanmin(np.maximum(t1, t2), axis=1)
                tt = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
            else:
                (cx, cy), r, hgt = s[1], s[2], s[3]
                dx, dy, ox, oy = rays[:, 0], rays[:, 1], o[0] - cx, o[1] - cy
                a, b, c = dx**2 + dy**2, 2 * (ox * dx + oy * dy), ox**2 + oy**2 - r**2
                ts = (-b - np.sqrt(b**2 - 4 * a * c)) / (2 * a)
                zs = o[2] + ts * rays[:, 2]
                tc = (hgt - o[2]) / rays[:, 2]
                cap = (tc > 0) & ((o[0] + tc * dx - cx) ** 2 + (o[1] + tc * dy - cy) ** 2 <= r**2)
                side = (ts > 0) & (zs >= 0) & (zs <= hgt)
                tt = np.minimum(np.where(side, ts, np.inf), np.where(cap, tc, np.inf))
            closer = tt < best
            best, ids = np.where(closer, tt, best), np.where(closer, k, ids)
    depth = np.where(np.isfinite(best), best, 0.0).reshape(H, W).astype(np.float32)
    return depth, ids.reshape(H, W), K, T


POLE = ((0.50, 0.08), 0.05, 0.6)  # stands in for the robot arm
SCENE: list[Shape] = [
    ("box", (0.55, -0.20, 0.0), (0.63, -0.12, 0.12)),
    ("cyl", (0.72, 0.05), 0.035, 0.20),
    ("box", (0.80, 0.10, 0.0), (0.88, 0.17, 0.28)),  # behind the cylinder: touches it in the image
    ("cyl", *POLE),
]


def pole_capsules(q6: np.ndarray, gripper: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    (x, y), r, h = POLE
    return [(np.array([x, y, 0.0]), np.array([x, y, h]), r)]


@pytest.fixture(scope="module")
def scene() -> tuple[CameraFrame, np.ndarray]:
    depth, ids, K, T = ray_cast(SCENE, (0.15, -0.35, 0.75), (0.72, 0.0, 0.0))
    rng = np.random.default_rng(0)
    noisy = np.where(depth > 0, depth + rng.normal(0.0, 0.001, depth.shape), 0.0).astype(np.float32)
    for k in range(1, len(SCENE) + 1):
        assert (ids == k).sum() > 5000  # every shape is well visible
    rgb = np.zeros((H, W, 3), np.uint8)  # tabletop reads depth only
    return CameraFrame(rgb, K, T, depth=noisy), ids


def _best_iou(gt: np.ndarray, masks: np.ndarray) -> tuple[float, int]:
    ious = [(gt & m).sum() / (gt | m).sum() for m in masks]
    return float(max(ious)), int(np.argmax(ious))


def test_tabletop_finds_each_object_and_fits_the_table(scene: tuple[CameraFrame, np.ndarray]) -> None:
    frame, ids = scene
    seg = TabletopSegmenter()
    p = seg.segment(frame)
    assert len(p) == 4 and p.classes == ["object"] * 4
    matched = set()
    for k in range(1, 5):
        iou, j = _best_iou(ids == k, p.masks)
        assert iou > 0.8, (k, iou)
        matched.add(j)
    assert len(matched) == 4
    assert seg.last_plane is not None
    assert abs(seg.last_plane.normal[2]) > 0.999 and abs(seg.last_plane.offset) < 0.003
    assert not p.masks.any(axis=0)[ids == 0].any()


def test_tabletop_depth_discontinuities_split_touching_objects(scene: tuple[CameraFrame, np.ndarray]) -> None:
    frame, ids = scene
    merged = TabletopSegmenter(depth_jump=10.0).segment(frame)  # no splitting
    assert len(merged) == 3
    _, j = _best_iou(ids == 2, merged.masks)
    assert (merged.masks[j] & (ids == 3)).sum() > 0.9 * (ids == 3).sum()


def test_tabletop_labels_the_robot_from_capsules(scene: tuple[CameraFrame, np.ndarray]) -> None:
    frame, ids = scene
    p = TabletopSegmenter(capsules=pole_capsules).segment(frame, np.zeros(7))
    assert p.classes == ["object", "object", "object", "robot_arm"]
    assert _best_iou(ids == 4, p.masks[3:])[0] > 0.8
    for k in range(1, 4):
        assert _best_iou(ids == k, p.masks[:3])[0] > 0.8


def test_tabletop_uses_the_ur10e_capsules_and_solids_by_default(
    scene: tuple[CameraFrame, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    from obeyed_core.robot import capsules
    from obeyed_core.segment import tabletop
    from obeyed_core.segment.robot_solids import capsule_distance

    calls: list[tuple[np.ndarray, float]] = []
    measured: list[np.ndarray] = []

    def fake(q6: np.ndarray, gripper_opening: float = 0.0) -> list[tuple[np.ndarray, np.ndarray, float]]:
        calls.append((q6, gripper_opening))
        return pole_capsules(q6, gripper_opening)

    def fake_distance(points: np.ndarray, q6: np.ndarray) -> np.ndarray:
        measured.append(q6)
        return capsule_distance(points, pole_capsules(q6, 0.0))

    monkeypatch.setattr(capsules, "link_capsules", fake)
    monkeypatch.setattr(tabletop, "ur10e_distance", fake_distance)
    q = np.array([0.1, -1.0, 1.2, 0.0, 1.5, 0.0, 1.0])
    p = TabletopSegmenter().segment(scene[0], q)
    assert p.classes[-1] == "robot_arm"
    np.testing.assert_array_equal(calls[0][0], q[:6])
    np.testing.assert_array_equal(measured[0], q[:6])  # the distance that decides is the robot's solids'
    # q[6] = 1 only says "commanded closed", not where the fingers stopped (on a held object's sides): the
    # open fingers, outside anything held, are what is measured against
    assert calls[0][1] == 0.0


def test_tabletop_needs_depth_and_plane_fit_rejects_degenerate_input() -> None:
    with pytest.raises(ValueError, match="depth"):
        TabletopSegmenter().segment(CameraFrame(np.zeros((4, 4, 3), np.uint8), np.eye(3), np.eye(4)))
    with pytest.raises(ValueError):
        fit_plane_ransac(np.zeros((2, 3)))
    wall = np.stack(
        [np.zeros(500), np.random.default_rng(0).random(500), np.random.default_rng(1).random(500)], 1
    )
    with pytest.raises(ValueError, match="horizontal"):
        fit_plane_ransac(wall, up=np.array([0.0, 0.0, 1.0]))
    plane = fit_plane_ransac(wall)
    assert abs(plane.normal[0]) > 0.999 and plane.inlier_ratio == 1.0
    # A camera facing a wall sees no table: no proposals rather than a wall full of "objects".
    K = intrinsics_from_fovy(80, 60, 42.5)
    facing = CameraFrame(
        np.zeros((60, 80, 3), np.uint8), K, look_at(np.array([0, 0, 0.5]), np.array([1.0, 0, 0.5])),
        depth=np.ones((60, 80), np.float32),
    )  # fmt: skip
    seg = TabletopSegmenter(min_area=10)
    assert len(seg.segment(facing)) == 0 and seg.last_plane is None


# ---------------------------------------------------------------------------------------------- yolo


@dataclass
class _Masks:
    data: np.ndarray


@dataclass
class _Boxes:
    conf: np.ndarray
    cls: np.ndarray

    def __len__(self) -> int:
        return len(self.conf)


@dataclass
class _Result:
    masks: _Masks | None
    boxes: _Boxes | None
    names: dict[int, str]


def _yolo_result(names: dict[int, str] | None = None) -> _Result:
    data = np.zeros((4, 60, 80), np.float32)
    data[0, 10:20, 10:30] = 0.9  # object
    data[0, 20:25, 10:30] = 0.65  # below the paper's 0.7 mask threshold
    data[1, 30:50, 0:20] = 1.0  # arm
    data[2, 40:60, 60:80] = 1.0  # object
    data[3, 0:5, 70:80] = 1.0  # gripper as a second arm piece
    return _Result(
        _Masks(data),
        _Boxes(np.array([0.9, 0.8, 0.7, 0.95], np.float32), np.array([1, 0, 1, 0], np.float32)),
        names if names is not None else {0: "robot_arm", 1: "object"},
    )


def test_yolo_results_become_proposals_with_the_arm_merged_last() -> None:
    p = results_to_proposals(_yolo_result(), 60, 80)
    assert p.classes == ["object", "object", "robot_arm"]
    np.testing.assert_allclose(p.scores, [0.9, 0.7, 0.95])
    assert p.masks[0].sum() == 200  # the 0.65 rows are cut by the 0.7 threshold
    assert p.masks[2].sum() == 400 + 50
    assert p.labels == ["object", "object", "robot_arm"]
    lower = results_to_proposals(_yolo_result(), 60, 80, mask_threshold=0.5)
    assert lower.masks[0].sum() == 300


def test_yolo_class_names_come_from_the_model() -> None:
    p = results_to_proposals(_yolo_result({0: "gripper", 1: "bottle"}), 60, 80)
    assert p.classes == ["object", "object", "robot_arm"] and p.labels[0] == "bottle"
    swapped = results_to_proposals(_yolo_result({0: "object", 1: "robot_arm"}), 60, 80)
    assert swapped.classes == ["object", "object", "robot_arm"]
    assert swapped.masks[-1].sum() == 200 + 400  # classes 1 (masks 0 and 2) are now the arm


def test_yolo_empty_and_letterboxed_results() -> None:
    assert len(results_to_proposals(_Result(None, None, {}), 60, 80)) == 0
    with pytest.raises(ValueError, match="retina_masks"):
        results_to_proposals(_yolo_result(), 120, 160)


def test_missing_ultralytics_names_the_yolo_extra(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:  # noqa: ANN001
    weights = tmp_path / "best.pt"
    weights.write_bytes(b"x")  # checked first: ultralytics would try to download a missing name
    monkeypatch.setitem(sys.modules, "ultralytics", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[yolo\]'"):
        make_segmenter(f"yolo:{weights}")


def test_make_segmenter_specs() -> None:
    assert isinstance(make_segmenter("sim"), SimSegmenter)
    assert isinstance(make_segmenter("tabletop", min_area=50), TabletopSegmenter)
    with pytest.raises(ValueError, match="unknown segmenter"):
        make_segmenter("sam")
    with pytest.raises(ValueError, match="PATH"):
        make_segmenter("yolo")
