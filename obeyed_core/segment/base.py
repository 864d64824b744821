"""The segmentation-proposal stage (paper section IV, "Object Segmentation Proposals"): a protocol and a factory.

Backends are chosen by a string, as on the command line: `--segmenter sim|tabletop|yolo:PATH`.
All of them return the same `Proposals`: whole-object masks of class `robot_arm` or `object`, with every
arm and gripper pixel merged into one `robot_arm` proposal listed last, so object mark numbers do not
shift when the arm enters or leaves the view.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from obeyed_core.types import CameraFrame, Proposals


@runtime_checkable
class Segmenter(Protocol):
    """Instance mask proposals for one camera frame; `q` (joint angles, optional) helps label the robot."""

    name: str

    def segment(self, frame: CameraFrame, q: np.ndarray | None = None) -> Proposals: ...


def drop_small_fragments(mask: np.ndarray, min_area: int) -> np.ndarray:
    """The mask without its 8-connected pieces smaller than `min_area` pixels (work inside the bounding box)."""
    m8 = np.ascontiguousarray(mask).view(np.uint8) if mask.dtype == bool else (mask > 0).astype(np.uint8)
    x, y, w, h = cv2.boundingRect(m8)
    out = np.zeros(mask.shape, bool)
    if w == 0 or h == 0 or min_area <= 1:
        out[y : y + h, x : x + w] = m8[y : y + h, x : x + w] > 0
        return out
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m8[y : y + h, x : x + w], connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    out[y : y + h, x : x + w] = keep[labels]
    return out


def make_segmenter(spec: str, **kwargs: Any) -> Segmenter:
    """Build a segmenter from its spec: "sim", "tabletop" or "yolo:PATH" (keyword arguments go to the backend)."""
    kind, _, arg = spec.partition(":")
    if kind == "sim" and not arg:
        from obeyed_core.segment.sim import SimSegmenter

        return SimSegmenter(**kwargs)
    if kind == "tabletop" and not arg:
        from obeyed_core.segment.tabletop import TabletopSegmenter

        return TabletopSegmenter(**kwargs)
    if kind == "yolo":
        if not arg:
            raise ValueError("segmenter spec 'yolo' needs a weights file: yolo:PATH.pt")
        if not Path(arg).expanduser().is_file():  # before importing ultralytics and torch (many seconds)
            raise FileNotFoundError(f"segmenter yolo:{arg}: no such weights file (a .pt, or a model .yaml)")
        from obeyed_core.segment.yolo import YoloSegmenter

        return YoloSegmenter(arg, **kwargs)
    raise ValueError(f"unknown segmenter '{spec}': expected sim, tabletop or yolo:PATH")
