"""Carry an accepted correction forward to the next frames, saved as unreviewed suggestions.

Tracking is frame to frame, two cues together:
  1. dense optical flow (cv2 Farneback, computed backward from frame t+1 to frame t) warps each corrected
     mask into the next frame, so a fix the operator made (a missing gripper finger, two objects split
     apart, a renamed object) is carried along even where the recording's proposals keep the error;
  2. the warped mask is matched to that frame's recorded instances by mask IoU (greedy, one to one); when
     they agree closely (IoU >= `snap_iou`) the recorded mask is taken instead, since its boundary was
     measured in that frame while the warp drifts.
Class, object name and instance id always come from the correction. Propagation stops before a frame
that already holds a human save (edited or accepted): the operator's work is never overwritten; earlier
propagated suggestions are replaced (their revisions stay in the history).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from obeyed_core.annotate.store import AnnotationStore, ConflictError, Instance, frame_annotation
from obeyed_core.masks import mask_iou
from obeyed_core.record.reader import EpisodeReader
from obeyed_core.types import View

PROPAGATED = "propagated"


@dataclass
class PropagationResult:
    source_frame: int
    frames: list[int] = field(default_factory=list)  # frames that received a suggestion
    methods: dict[int, dict[int, str]] = field(default_factory=dict)  # frame -> instance id -> how
    stopped_at: int | None = None  # first frame not written because a human record is there
    reason: str = ""


def backward_flow(prev_rgb: np.ndarray, next_rgb: np.ndarray) -> np.ndarray:
    """H x W x 2 flow such that next(y, x) ~ prev(y + fy, x + fx): what backward warping needs."""
    g_prev = cv2.cvtColor(prev_rgb, cv2.COLOR_RGB2GRAY)
    g_next = cv2.cvtColor(next_rgb, cv2.COLOR_RGB2GRAY)
    return cv2.calcOpticalFlowFarneback(g_next, g_prev, None, pyr_scale=0.5, levels=4, winsize=21,
                                        iterations=3, poly_n=5, poly_sigma=1.1, flags=0)


def warp_mask(mask: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Backward-warp a mask of frame t into frame t+1 with `backward_flow(t, t+1)`."""
    h, w = mask.shape
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    out = cv2.remap(mask.astype(np.float32), gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out >= 0.5


def track_instances(
    instances: list[Instance],
    flow: np.ndarray,
    candidates: list[Instance],
    *,
    snap_iou: float = 0.8,
) -> tuple[list[Instance], dict[int, str]]:
    """The instances of frame t carried into frame t+1: (instances, id -> "recorded" | "flow").

    Instances whose warped mask is empty (they left the view) are dropped.
    """
    warped = [warp_mask(inst.mask, flow) for inst in instances]
    pairs = sorted(((mask_iou(wm, c.mask), i, j) for i, wm in enumerate(warped) if wm.any()
                    for j, c in enumerate(candidates)), reverse=True)
    taken_i: set[int] = set()
    taken_j: set[int] = set()
    snapped: dict[int, int] = {}
    for iou, i, j in pairs:
        if iou < snap_iou:
            break
        if i in taken_i or j in taken_j:
            continue
        taken_i.add(i)
        taken_j.add(j)
        snapped[i] = j
    out: list[Instance] = []
    methods: dict[int, str] = {}
    for i, inst in enumerate(instances):
        if i in snapped:
            mask, how = candidates[snapped[i]].mask, "recorded"
        else:
            mask, how = warped[i], "flow"
        if mask.any():
            out.append(Instance(inst.id, inst.cls, inst.name, mask.copy()))
            methods[inst.id] = how
    return out, methods


def propagate(
    episode_path: str | Path,
    view: View,
    frame: int,
    n: int = 10,
    *,
    require_reviewed: bool = True,
    snap_iou: float = 0.8,
    reader: EpisodeReader | None = None,
) -> PropagationResult:
    """Suggest annotations for frames `frame + 1 .. frame + n` from the saved record of `frame`."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    store = AnnotationStore(episode_path)
    source = store.load(view, frame)
    if source is None:
        raise ValueError(f"{view} frame {frame} has no saved correction to propagate; "
                         "save or accept it first")
    if require_reviewed and not source.reviewed:
        raise ValueError(f"{view} frame {frame} is not accepted yet; accept it before propagating")
    own = reader is None
    ep = EpisodeReader(episode_path) if reader is None else reader
    try:
        result = PropagationResult(source_frame=frame)
        current = source.instances
        prev_rgb = ep.frame(frame, include=("rgb",)).view(view).rgb
        last = min(len(ep) - 1, frame + n)
        for t in range(frame + 1, last + 1):
            existing = store.load(view, t)
            if existing is not None and existing.source != PROPAGATED:
                result.stopped_at = t
                result.reason = f"frame {t} already has a {'reviewed' if existing.reviewed else 'saved'} edit"
                break
            next_rgb = ep.frame(t, include=("rgb",)).view(view).rgb
            if prev_rgb is None or next_rgb is None:
                result.stopped_at, result.reason = t, f"frame {t} has no {view} image"
                break
            recorded = frame_annotation(ep, store, view, t, source="auto").instances
            current, methods = track_instances(current, backward_flow(prev_rgb, next_rgb), recorded,
                                               snap_iou=snap_iou)
            extra = {"propagated_from": int(frame), "methods": {str(k): v for k, v in methods.items()}}
            try:
                store.save(view, t, current, base_revision=existing.revision if existing else 0,
                           width=source.width, height=source.height, reviewed=False, source=PROPAGATED,
                           extra=extra)
            except ConflictError:
                result.stopped_at, result.reason = t, f"frame {t} was saved elsewhere meanwhile"
                break
            result.frames.append(t)
            result.methods[t] = methods
            prev_rgb = next_rgb
        if not result.reason:
            result.reason = f"{len(result.frames)} frames suggested" + (
                " (end of the episode)" if last < frame + n else "")
        return result
    finally:
        if own:
            ep.close()
