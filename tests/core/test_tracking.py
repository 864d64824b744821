"""Mask tracking, carrying the VLM selection, and the re-grounding gate."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from obeyed_core.tracking import MaskTracker, RegroundGate, SelectionTracker
from obeyed_core.types import ProposalClass, Proposals, Selection

W, H = 360, 270


def disc(x: float, y: float, r: int = 25) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    cv2.circle(m, (int(round(x)), int(round(y))), r, 1, -1)
    return m > 0


def rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def props(*items: tuple[np.ndarray, ProposalClass]) -> Proposals:
    if not items:
        return Proposals.empty(H, W)
    return Proposals(np.stack([m for m, _ in items]), [c for _, c in items], np.ones(len(items), np.float32))


A, B, C = disc(60, 60), disc(200, 80), disc(120, 200)


def test_static_objects_keep_ids_whatever_the_proposal_order() -> None:
    tr = MaskTracker()
    ids0 = tr.update(props((A, "object"), (B, "object"), (C, "object")))
    assert len(set(ids0)) == 3
    ids1 = tr.update(props((C, "object"), (A, "object"), (B, "object")))
    assert ids1 == [ids0[2], ids0[0], ids0[1]]
    t = tr.tracks[ids0[0]]
    assert t.hits == 2 and t.streak == 2 and t.missing == 0


def test_moving_grasped_object_keeps_its_track_with_motion_prediction() -> None:
    tr = MaskTracker()
    x, speeds = 40.0, [8, 16, 24, 32, 40, 40, 40, 40]
    first = tr.update(props((disc(x, 130), "object"), (C, "object")))[0]
    for v in speeds:
        x += v
        assert tr.update(props((disc(x, 130), "object"), (C, "object")))[0] == first
    # Without the prediction a 40 px step of a 25 px disc has IoU < 0.2 and would start a new track.
    iou = (disc(200, 130) & disc(240, 130)).sum() / (disc(200, 130) | disc(240, 130)).sum()
    assert iou < 0.2


def test_a_jump_starts_a_new_track_and_the_old_one_dies_after_max_missing() -> None:
    tr = MaskTracker(max_missing=3)
    a = tr.update(
        props(
            (A, "object"),
        )
    )[0]
    b = tr.update(
        props(
            (disc(300, 230), "object"),
        )
    )[0]
    assert b != a and tr.tracks[a].missing == 1 and not tr.tracks[a].occluded
    for _ in range(3):
        tr.update(
            props(
                (disc(300, 230), "object"),
            )
        )
    assert a not in tr.tracks and b in tr.tracks
    assert tr.update(props((A, "object"), (disc(300, 230), "object")))[0] not in (a, b)


def test_arm_occlusion_keeps_the_track_alive_and_marks_it_occluded() -> None:
    tr = MaskTracker(max_missing=3, max_occluded=50)
    a, b = tr.update(props((A, "object"), (B, "object")))
    arm = rect(20, 0, 110, 120)  # covers A completely
    for _ in range(10):
        ids = tr.update(props((B, "object"), (arm, "robot_arm")))
        assert ids[0] == b
        assert tr.tracks[a].occluded
    assert tr.update(props((A, "object"), (B, "object")))[:2] == [a, b]
    assert not tr.tracks[a].occluded and tr.tracks[a].missing == 0


def test_all_arm_proposals_share_the_robot_track_and_fragments_share_their_object() -> None:
    tr = MaskTracker()
    obj = rect(100, 100, 220, 160)
    ids = tr.update(props((obj, "object"), (rect(0, 0, 60, 60), "robot_arm")))
    robot = ids[1]
    # The arm moves far and splits in two; the object is cut in two pieces by it.
    left, right = rect(100, 100, 150, 160), rect(170, 100, 220, 160)
    ids2 = tr.update(
        props(
            (left, "object"),
            (right, "object"),
            (rect(150, 0, 170, 200), "robot_arm"),
            (rect(300, 0, 360, 40), "robot_arm"),
        )
    )
    assert ids2 == [ids[0], ids[0], robot, robot]
    assert tr.tracks[ids[0]].mask.sum() == left.sum() + right.sum()


def test_selection_tracker_carries_names_to_the_current_marks() -> None:
    tr, sel = MaskTracker(), SelectionTracker()
    arm = rect(300, 0, 360, 60)
    p0 = props((A, "object"), (B, "object"), (C, "object"), (arm, "robot_arm"))
    ids0 = tr.update(p0)
    grounded = Selection(
        {"ketchup bottle": [2, 4], "grey bin": [3], "mustard": []}, "vlm:test", {"grey bin": 0.9}, "raw"
    )
    sel.start(grounded, ids0, p0)
    assert sel.selected_tracks == {ids0[1], ids0[2]}  # the arm mark was dropped
    # Next cycle: a new distractor first, the order shuffled, the bottle moved a little.
    ids1 = tr.update(
        props((disc(300, 200), "object"), (C, "object"), (disc(206, 84), "object"), (A, "object"))
    )
    now = sel.carry(ids1)
    assert now.marks == {"ketchup bottle": [3], "grey bin": [2], "mustard": []}
    assert now.source == "tracked" and now.confidence == {"grey bin": 0.9} and now.raw == "raw"
    with pytest.raises(RuntimeError):
        SelectionTracker().carry(ids1)


def test_gate_ignores_flicker_and_fires_once_for_a_persistent_new_object() -> None:
    tr, gate = MaskTracker(), RegroundGate(confirm=2)
    tr.update(props((A, "object"), (B, "object")))
    gate.reset(tr, {1})
    flicker = disc(300, 220)
    tr.update(props((A, "object"), (B, "object"), (flicker, "object")))
    assert gate.check(tr) == (False, "")
    tr.update(props((A, "object"), (B, "object")))
    assert gate.check(tr) == (False, "")
    tr.update(props((A, "object"), (B, "object"), (flicker, "object")))  # back, but only one cycle in a row
    assert gate.check(tr) == (False, "")
    tr.update(props((A, "object"), (B, "object"), (flicker, "object")))
    fire, reason = gate.check(tr)
    assert fire and "new object" in reason
    tr.update(props((A, "object"), (B, "object"), (flicker, "object")))
    assert gate.check(tr) == (False, "")  # each event fires once


def test_gate_never_fires_for_the_arm_and_ignores_distractors_leaving() -> None:
    tr, gate = MaskTracker(), RegroundGate()
    a, b = tr.update(props((A, "object"), (B, "object")))
    gate.reset(tr, {a})
    for _ in range(3):
        tr.update(props((A, "object"), (rect(250, 150, 360, 270), "robot_arm")))  # arm enters, B leaves
        assert gate.check(tr) == (False, "")


def test_gate_fires_when_a_selected_object_disappears_but_not_when_occluded() -> None:
    tr, gate = MaskTracker(max_missing=5), RegroundGate(confirm=2)
    a, b = tr.update(props((A, "object"), (B, "object")))
    gate.reset(tr, {a, b})
    arm = rect(20, 0, 110, 120)
    for _ in range(4):  # A hidden by the arm: not a disappearance
        tr.update(props((B, "object"), (arm, "robot_arm")))
        assert gate.check(tr) == (False, "")
    tr.update(props((A, "object"), (B, "object")))
    tr.update(
        props(
            (A, "object"),
        )
    )  # B gone, one cycle: not yet
    assert gate.check(tr) == (False, "")
    tr.update(
        props(
            (A, "object"),
        )
    )
    fire, reason = gate.check(tr)
    assert fire and f"track {b}" in reason and "missing for 2" in reason
    tr.update(
        props(
            (A, "object"),
        )
    )
    assert gate.check(tr) == (False, "")
    # After a re-grounding the gate starts from the new state.
    gate.reset(tr, {a})
    tr.update(
        props(
            (A, "object"),
        )
    )
    assert gate.check(tr) == (False, "")


def test_gate_reports_a_dead_selected_track() -> None:
    tr, gate = MaskTracker(max_missing=1), RegroundGate(confirm=5)
    (a,) = tr.update(
        props(
            (A, "object"),
        )
    )
    gate.reset(tr, {a})
    tr.update(props())
    tr.update(props())
    assert a not in tr.tracks
    fire, reason = gate.check(tr)
    assert fire and "lost" in reason


def test_a_small_object_dropped_fast_keeps_its_track_but_a_far_or_different_object_does_not() -> None:
    """A 10 px object falling faster and faster has IoU < 0.2 with its last mask; it is still the same object."""
    tr = MaskTracker()
    first = tr.update(props((disc(100, 40, r=10), "object"), (C, "object")))[0]
    for y in (58, 80, 105, 135):  # born with no velocity, then faster than IoU can follow
        assert tr.update(props((disc(100, y, r=10), "object"), (C, "object")))[0] == first
    assert tr.tracks[first].missing == 0
    # Too far (more than two radii from the predicted centre), or four times the area: a different object.
    tr2 = MaskTracker()
    a = tr2.update(props((disc(100, 40, r=10), "object"),))[0]
    assert tr2.update(props((disc(100, 100, r=10), "object"),))[0] != a
    tr3 = MaskTracker()
    a = tr3.update(props((disc(100, 40, r=10), "object"),))[0]
    assert tr3.update(props((disc(100, 65, r=20), "object"),))[0] != a


def test_an_object_dropped_onto_a_neighbours_old_pixels_is_not_its_fragment() -> None:
    """Released over the bin, the object falls onto pixels that were the bin's a cycle ago."""
    tr = MaskTracker()
    bin_ = rect(100, 100, 300, 260)
    obj = disc(200, 80, r=18)
    b, o = tr.update(props((bin_ & ~obj, "object"), (obj, "object")))
    fallen = disc(200, 110, r=18)  # IoU with its last mask < 0.2, 80 % on the bin's last pixels
    assert tr.update(props((bin_ & ~fallen, "object"), (fallen, "object"))) == [b, o]


def test_separate_gives_proposals_of_different_names_their_own_tracks() -> None:
    tr = MaskTracker()
    left, right = rect(100, 100, 150, 160), rect(170, 100, 220, 160)
    p0 = props((rect(100, 100, 220, 160), "object"))
    (t,) = tr.update(p0)
    p1 = props((left, "object"), (right, "object"))
    ids = tr.update(p1)
    assert ids == [t, t]  # fragments of one track
    fixed = tr.separate(ids, p1, [[0], [1]])  # the grounder says: two different objects
    assert fixed[0] == t and fixed[1] != t and fixed[1] in tr.tracks
    assert not (tr.tracks[t].mask & right).any() and tr.tracks[fixed[1]].mask.sum() == right.sum()
    assert tr.separate(fixed, p1, [[0, 1]]) == fixed  # one name over two tracks: nothing to undo
    nxt = tr.update(p1)
    assert nxt == fixed


def test_gate_fires_at_once_for_a_new_object_while_a_task_name_is_unfound() -> None:
    """The target entering the wrist view: waiting a cycle to confirm would leave a visible target unselected."""
    tr, gate = MaskTracker(), RegroundGate(confirm=2)
    tr.update(props((A, "object"),))
    gate.reset(tr, set(), searching=True)
    tr.update(props((A, "object"), (B, "object")))
    fire, reason = gate.check(tr)
    assert fire and "new object" in reason
    gate.reset(tr, {1}, searching=False)  # found: flicker protection is back
    tr.update(props((A, "object"), (B, "object"), (C, "object")))
    assert gate.check(tr) == (False, "")
