"""Geometric cross-view matching on synthetic scenes: boxes ray-cast into two calibrated pinhole cameras.

No simulator: every depth image and instance mask here is computed exactly from box geometry, so a failure
names the matching rule that broke (projection, the occlusion test, the other-side margin, the class
filter, the one-mark-per-name rule), not a rendering detail.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from obeyed_core.geometry.camera import intrinsics_from_fovy, look_at, pixel_rays
from obeyed_core.grounding.geometric import GeometricMatchConfig, match_geometric, project_mask
from obeyed_core.types import CameraFrame, ProposalClass, Proposals, Selection

W, H = 320, 240


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the world (metres)."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def _ray_box(o: np.ndarray, d: np.ndarray, box: Box) -> np.ndarray:
    """Ray parameter of the first hit of rays o + t d with `box` (inf where they miss), slab method."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (np.asarray(box.lo) - o) / d
        t1 = (np.asarray(box.hi) - o) / d
    near = np.nanmax(np.minimum(t0, t1), axis=-1)
    far = np.nanmin(np.maximum(t0, t1), axis=-1)
    hit = (near <= far) & (far > 0)
    return np.where(hit, np.maximum(near, 0.0), np.inf)


def render(T_world_cam: np.ndarray, boxes: list[Box], *, table: bool = True) -> tuple[CameraFrame, np.ndarray]:
    """A frame with exact z-depth of the boxes and the table plane z = 0, and an id image (0 = table, i + 1
    = boxes[i], -1 = nothing)."""
    K = intrinsics_from_fovy(W, H, 60.0)
    rays = pixel_rays(K, W, H)  # camera frame, z = 1: the ray parameter is the z-depth
    d = rays @ T_world_cam[:3, :3].T
    o = np.broadcast_to(T_world_cam[:3, 3], d.shape)
    best = np.full((H, W), np.inf)
    ids = np.full((H, W), -1, np.int32)
    if table:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[..., 2] < 0, -o[..., 2] / d[..., 2], np.inf)
        best, ids = np.where(t < best, t, best), np.where(t < best, 0, ids)
    for i, box in enumerate(boxes):
        t = _ray_box(o, d, box)
        closer = t < best
        best, ids = np.where(closer, t, best), np.where(closer, i + 1, ids)
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    frame = CameraFrame(rgb=np.zeros((H, W, 3), np.uint8), K=K, T_world_cam=T_world_cam, depth=depth)
    return frame, ids


def proposals(ids: np.ndarray, order: list[int], classes: list[ProposalClass] | None = None) -> Proposals:
    """Proposals for the listed object ids (in this order: mark k + 1 is order[k])."""
    masks = np.stack([ids == i for i in order])
    return Proposals(masks=masks, classes=classes or ["object"] * len(order), scores=np.ones(len(order), np.float32))


BASE_POSE = look_at(np.array([0.0, -0.45, 0.6]), np.array([0.6, 0.0, 0.05]))
#: The wrist above the workspace looking straight down (image up = world +x), as when approaching.
WRIST_POSE = look_at(np.array([0.6, 0.0, 0.55]), np.array([0.6, 0.0, 0.0]), up=np.array([1.0, 0.0, 0.0]))

CAN = Box("red can", (0.52, -0.12, 0.0), (0.59, -0.05, 0.12))
BOX = Box("cereal box", (0.62, 0.04, 0.0), (0.70, 0.14, 0.20))


def test_base_selection_lands_on_the_same_object_in_the_wrist_view() -> None:
    base, base_ids = render(BASE_POSE, [CAN, BOX])
    wrist, wrist_ids = render(WRIST_POSE, [CAN, BOX])
    base_props = proposals(base_ids, [1, 2])  # base marks: 1 = can, 2 = box
    wrist_props = proposals(wrist_ids, [2, 1])  # the wrist numbers them the other way round
    sel = match_geometric(base, base_props, Selection({"red can": [1]}, "vlm"), wrist, wrist_props)
    assert sel.marks == {"red can": [2]}, "the can's base pixels must project onto the can's wrist proposal"
    assert sel.source == "geometric" and sel.confidence["red can"] > 0.4


def test_one_wrist_mark_goes_to_one_name_smaller_object_first() -> None:
    base, base_ids = render(BASE_POSE, [CAN, BOX])
    wrist, wrist_ids = render(WRIST_POSE, [CAN, BOX])
    sel = match_geometric(base, proposals(base_ids, [1, 2]), Selection({"cereal box": [2], "red can": [1]}, "vlm"),
                          wrist, proposals(wrist_ids, [1, 2]))
    assert sel.marks == {"cereal box": [2], "red can": [1]}
    assert list(sel.marks) == ["cereal box", "red can"]  # the base selection's order is kept


def test_robot_proposals_are_never_chosen() -> None:
    """The gripper fingers cover the target in the wrist view; only object proposals may be selected."""
    base, base_ids = render(BASE_POSE, [CAN])
    wrist, wrist_ids = render(WRIST_POSE, [CAN])
    can = wrist_ids == 1
    wrist_props = Proposals(masks=np.stack([can, can]), classes=["robot_arm", "object"],
                            scores=np.ones(2, np.float32))
    sel = match_geometric(base, proposals(base_ids, [1]), Selection({"red can": [1]}, "vlm"), wrist, wrist_props)
    assert sel.marks == {"red can": [2]}


def test_an_object_hidden_in_the_wrist_view_gets_no_mark() -> None:
    """A tray between the wrist camera and the can hides it: the can's projection is occluded, even with the
    margin for objects seen from another side (the tray is farther in front than the can is large)."""
    base, base_ids = render(BASE_POSE, [CAN])
    roof = Box("tray", (0.45, -0.25, 0.30), (0.75, 0.10, 0.31))  # only the wrist sees it (above the can)
    wrist, wrist_ids = render(WRIST_POSE, [CAN, roof])
    assert not (wrist_ids == 1).any(), "set-up: the can must be hidden from the wrist"
    fp, box = project_mask(base, base_ids == 1, wrist)
    assert box is None and not fp.any()


def test_the_held_bottle_seen_from_the_other_side() -> None:
    """Held in the gripper, a bottle is lifted off the table; the base camera sees its side, the wrist camera
    right above it sees only its top. The base-visible surface then lies up to the bottle's own size behind
    what the wrist sees at those pixels, and must still count as the same object."""
    bottle = Box("mayonnaise bottle", (0.57, -0.03, 0.20), (0.63, 0.03, 0.40))
    base, base_ids = render(BASE_POSE, [bottle])
    # the wrist camera sits on the gripper a few centimetres above the bottle's top, looking down
    wrist_pose = look_at(np.array([0.60, 0.0, 0.52]), np.array([0.60, 0.0, 0.0]), up=np.array([1.0, 0.0, 0.0]))
    wrist, wrist_ids = render(wrist_pose, [bottle])
    base_mask = base_ids == 1
    assert base_mask.sum() > 100 and (wrist_ids == 1).sum() > 500, "set-up: both views see the bottle"
    wrist_props = proposals(wrist_ids, [0, 1])  # mark 1 = the table, mark 2 = the bottle's top
    sel = match_geometric(base, proposals(base_ids, [1]), Selection({"mayonnaise bottle": [1]}, "vlm"),
                          wrist, wrist_props)
    assert sel.marks == {"mayonnaise bottle": [2]}, "the held bottle's top is the bottle's wrist mark"
    # Without the object-size margin every base point is "hidden" behind the bottle's own top.
    fp, _ = project_mask(base, base_mask, wrist, GeometricMatchConfig(max_object_margin=0.0))
    assert (fp & (wrist_ids == 1)).sum() < 0.2 * (wrist_ids == 1).sum()


def test_empty_and_missing_inputs() -> None:
    base, base_ids = render(BASE_POSE, [CAN])
    wrist, wrist_ids = render(WRIST_POSE, [CAN])
    sel = match_geometric(base, proposals(base_ids, [1]), Selection({"red can": []}, "vlm"), wrist,
                          proposals(wrist_ids, [1]))
    assert sel.marks == {"red can": []} and sel.confidence == {"red can": 0.0}
    fp, box = project_mask(base, np.zeros((H, W), bool), wrist)
    assert box is None and not fp.any()
    no_depth = CameraFrame(rgb=base.rgb, K=base.K, T_world_cam=base.T_world_cam, depth=None)
    with pytest.raises(ValueError, match="metric depth"):
        project_mask(no_depth, base_ids == 1, wrist)
