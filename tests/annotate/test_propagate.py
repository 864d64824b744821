"""Propagation: an accepted correction is carried to the next frames (flow warp + IoU snap to the recorded
masks), saved as unreviewed suggestions, never over a human save."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from obeyed_core.annotate import AnnotationStore, Instance, propagate, track_instances
from obeyed_core.annotate.propagate import PROPAGATED, backward_flow, warp_mask
from obeyed_core.masks import mask_iou
from obeyed_core.record import EpisodeRecorder
from obeyed_core.types import (
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    Selection,
)

H, W = 96, 128
STEP = 3  # px per frame the box moves right
rng = np.random.default_rng(7)
BACKGROUND = rng.integers(40, 120, (H, W, 3), dtype=np.uint8)
TEXTURE = rng.integers(120, 255, (30, 36, 3), dtype=np.uint8)


def true_box(f: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[20:50, 20 + STEP * f : 56 + STEP * f] = True
    return m


def mug() -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[60:85, 80:110] = True
    return m


def frame_rgb(f: int) -> np.ndarray:
    img = BACKGROUND.copy()
    img[20:50, 20 + STEP * f : 56 + STEP * f] = TEXTURE
    img[60:85, 80:110] = (30, 200, 60)
    return img


def recorded(f: int) -> Proposals:
    """The segmenter's (wrong) view: the box misses its right third, and a spurious blob."""
    box = true_box(f)
    box[:, 44 + STEP * f :] = False
    spurious = np.zeros((H, W), bool)
    spurious[5:12, 100:120] = True
    return Proposals(np.stack([box, mug(), spurious]), ["object", "object", "object"],
                     np.ones(3, np.float32), ["box", "mug", None])


def _gv(p: Proposals) -> GroundedView:
    z = np.zeros((H, W), bool)
    return GroundedView(np.zeros((H, W, 3), np.uint8), np.zeros((224, 224, 3), np.uint8), z, z, p,
                        Selection({}, "test"))


@pytest.fixture
def episode(tmp_path: Path) -> Path:
    path = tmp_path / "moving.mcap"
    K = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
    with EpisodeRecorder(path, {"scenario": "test"}, jpeg_quality=95) as rec:
        for f in range(6):
            cam = CameraFrame(frame_rgb(f), K, np.eye(4))
            obs = Observation(cam, cam, q=np.zeros(7))
            rec.add_step(0.1 * f, obs, GroundedObservation(_gv(recorded(f)), _gv(recorded(f)), names=[]))
        rec.finish({"success": True})
    return path


def corrected() -> list[Instance]:
    return [Instance(1, "object", "cereal box", true_box(0)), Instance(2, "object", "mug", mug())]


def test_warp_follows_a_translation() -> None:
    flow = np.zeros((H, W, 2), np.float32)
    flow[..., 0] = -STEP  # next(y, x) = prev(y, x - STEP): the content moved right
    assert np.array_equal(warp_mask(true_box(0), flow), true_box(1))
    est = backward_flow(frame_rgb(0), frame_rgb(1))
    assert mask_iou(warp_mask(true_box(0), est), true_box(1)) > 0.9


def test_track_snaps_to_agreeing_masks_and_warps_the_rest() -> None:
    flow = backward_flow(frame_rgb(0), frame_rgb(1))
    cands = [Instance(k + 1, "object", "", m) for k, m in enumerate(recorded(1).masks)]
    out, methods = track_instances(corrected(), flow, cands)
    assert methods == {1: "flow", 2: "recorded"}  # the recorded box is the wrong one: keep the correction
    assert np.array_equal(out[1].mask, mug())
    assert mask_iou(out[0].mask, true_box(1)) > 0.9
    assert [(i.id, i.name) for i in out] == [(1, "cereal box"), (2, "mug")]


def test_propagate_saves_unreviewed_suggestions(episode: Path) -> None:
    store = AnnotationStore(episode)
    with pytest.raises(ValueError, match="no saved correction"):
        propagate(episode, "base", 0, n=3)
    store.save("base", 0, corrected(), base_revision=0, width=W, height=H)
    with pytest.raises(ValueError, match="accept"):
        propagate(episode, "base", 0, n=3)
    store.set_reviewed("base", 0, True, base_revision=1)

    result = propagate(episode, "base", 0, n=3)
    assert result.frames == [1, 2, 3] and result.stopped_at is None
    for f in (1, 2, 3):
        rec = store.load("base", f)
        assert rec is not None and not rec.reviewed and rec.source == PROPAGATED
        assert rec.extra["propagated_from"] == 0
        box, cup = rec.instances
        assert (box.id, box.name, cup.name) == (1, "cereal box", "mug")
        assert mask_iou(box.mask, true_box(f)) > 0.85 > mask_iou(recorded(f).masks[0], true_box(f))
        assert np.array_equal(cup.mask, mug())
    assert store.load("wrist", 1) is None  # other view untouched
    assert store.load("base", 4) is None


def test_propagation_never_overwrites_a_human_save(episode: Path) -> None:
    store = AnnotationStore(episode)
    store.save("base", 0, corrected(), base_revision=0, width=W, height=H, reviewed=True)
    propagate(episode, "base", 0, n=2)
    mine = [Instance(9, "robot_arm", "robot_arm", true_box(3))]
    store.save("base", 3, mine, base_revision=0, width=W, height=H)
    result = propagate(episode, "base", 0, n=5)  # replaces its own suggestions at 1, 2 and stops before 3
    assert result.frames == [1, 2] and result.stopped_at == 3 and "saved edit" in result.reason
    assert [h.source for h in store.history("base", 1)] == [PROPAGATED, PROPAGATED]
    rec3 = store.load("base", 3)
    assert rec3 is not None and rec3.revision == 1 and rec3.instances[0].id == 9
    with pytest.raises(ValueError, match="n must be"):
        propagate(episode, "base", 0, n=0)
    assert store.load("base", 4) is None  # never reached
    store.save("base", 4, corrected(), base_revision=0, width=W, height=H, reviewed=True)
    end = propagate(episode, "base", 4, n=9)
    assert end.frames == [5] and "end of the episode" in end.reason
