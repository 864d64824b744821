"""Ground-truth proposals from the sim's instance segmentation: what a perfect segmenter would return.

Arm and gripper links become one `robot_arm` proposal; every object and the bin become an `object`
proposal labelled with its ground-truth name; table and background are dropped. Proposals are sorted by
name (the arm last) so mark numbers stay put from frame to frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import find_objects

from obeyed_core.types import CameraFrame, ProposalClass, Proposals

ROBOT_LABEL = "robot_arm"


@dataclass
class SimSegmenter:
    """Proposals from `frame.seg` / `frame.seg_ids`; instances under `min_area` pixels in all are dropped."""

    min_area: int = 30
    name: str = "sim"

    def segment(self, frame: CameraFrame, q: np.ndarray | None = None) -> Proposals:
        if frame.seg is None or frame.seg_ids is None:
            raise ValueError("segmenter 'sim' needs a sim frame with ground-truth seg and seg_ids")
        seg = np.asarray(frame.seg)
        if seg.shape != (frame.height, frame.width):
            raise ValueError(f"segmenter 'sim': seg {seg.shape} does not match rgb {frame.rgb.shape[:2]}")
        groups: dict[str, list[int]] = {}
        robot: list[int] = []
        for sid, info in frame.seg_ids.items():
            if info.kind in ("robot_arm", "gripper"):
                robot.append(int(sid))
            elif info.kind in ("object", "bin"):
                groups.setdefault(info.name, []).append(int(sid))
        names = sorted(groups)
        # One gather maps every pixel to its group (1..len(names), robot = len + 1), then one compare per group.
        all_ids = [i for ids in groups.values() for i in ids] + robot
        lo = min([int(seg.min()), *all_ids]) if all_ids else 0
        hi = max([int(seg.max()), *all_ids]) if all_ids else 0
        lut = np.zeros(hi - lo + 1, np.int32)
        for g, name in enumerate(names, start=1):
            lut[np.asarray(groups[name]) - lo] = g
        if robot:
            lut[np.asarray(robot) - lo] = len(names) + 1
        group_of = lut[seg - lo]

        classes: list[ProposalClass] = []
        labels: list[str | None] = []
        entries: list[tuple[int, str, ProposalClass]] = [
            (g, n, "object") for g, n in enumerate(names, start=1)
        ]
        if robot:
            entries.append((len(names) + 1, ROBOT_LABEL, "robot_arm"))
        # One pass each finds every group's area and bounding box; compares stay inside the box. Ground truth
        # has no noise, so a proposal is dropped only when its whole area is under `min_area` (a sliver of
        # an object that is otherwise visible still belongs to it).
        area = np.bincount(group_of.reshape(-1), minlength=len(entries) + 1)
        boxes = find_objects(group_of, max_label=len(entries))
        kept = [(g, label, cls) for g, label, cls in entries
                if boxes[g - 1] is not None and area[g] >= self.min_area]
        if not kept:
            return Proposals.empty(frame.height, frame.width)
        masks = np.zeros((len(kept), *seg.shape), bool)
        for k, (g, label, cls) in enumerate(kept):
            box = boxes[g - 1]
            masks[(k, *box)] = group_of[box] == g
            classes.append(cls)
            labels.append(label)
        return Proposals(masks, classes, np.ones(len(kept), np.float32), labels)
