"""YOLO11-seg proposals through ultralytics (the paper's segmenter), behind the optional `yolo` extra.

ultralytics is AGPL-3.0, so it is imported only when this backend is built. Defaults are the paper's
inference settings: conf 0.6, NMS IoU 0.7, mask threshold 0.7, retina masks, at the image size the model
was trained at (the paper trains and infers at 960 px). Classes: 0 `robot_arm`, 1 `object`, or by the
names stored in the model when it has them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.extras import EXTRA_FIX, first_line, import_ultralytics
from obeyed_core.types import CameraFrame, ProposalClass, Proposals

YOLO_EXTRA_HINT = EXTRA_FIX["yolo"]
_ROBOT_WORDS = ("robot", "arm", "gripper")
_DEFAULT_NAMES = {0: "robot_arm", 1: "object"}


def _numpy(x: Any) -> np.ndarray:
    """A torch tensor (any device) or array-like as numpy."""
    if hasattr(x, "detach"):
        x = x.detach()
    if hasattr(x, "cpu"):
        x = x.cpu()
    if hasattr(x, "numpy"):
        x = x.numpy()
    return np.asarray(x)


def class_of(name: str) -> ProposalClass:
    """Map a detector class name to a proposal class: anything robot-like is the arm, the rest objects."""
    n = name.lower()
    return "robot_arm" if any(w in n for w in _ROBOT_WORDS) else "object"


def results_to_proposals(result: Any, height: int, width: int, *, mask_threshold: float = 0.7) -> Proposals:
    """One ultralytics `Results` (masks.data N x H x W, boxes.conf, boxes.cls, names) as Proposals.

    Arm detections are merged into one `robot_arm` proposal (score = their best), listed last like the
    other backends. Masks must be at image resolution (retina_masks=True); letterboxed masks are refused
    because resizing them would shift every mask by the padding.
    """
    if result.masks is None or result.boxes is None or len(result.boxes) == 0:
        return Proposals.empty(height, width)
    data = _numpy(result.masks.data).astype(np.float32)
    if data.shape[1:] != (height, width):
        raise ValueError(
            f"yolo: masks are {data.shape[1:]}, image is {(height, width)}; run with retina_masks=True"
        )
    conf = _numpy(result.boxes.conf).astype(np.float32).ravel()
    cls_ids = _numpy(result.boxes.cls).astype(int).ravel()
    names = dict(getattr(result, "names", None) or _DEFAULT_NAMES)
    masks: list[np.ndarray] = []
    classes: list[ProposalClass] = []
    scores: list[float] = []
    labels: list[str | None] = []
    robot = np.zeros((height, width), bool)
    robot_score = -1.0
    for m, c, k in zip(data, conf, cls_ids, strict=True):
        name = str(names.get(int(k), _DEFAULT_NAMES.get(int(k), "object")))
        binary = m > mask_threshold
        if not binary.any():
            continue
        if class_of(name) == "robot_arm":
            robot |= binary
            robot_score = max(robot_score, float(c))
            continue
        masks.append(binary)
        classes.append("object")
        scores.append(float(c))
        labels.append(name)
    if robot_score >= 0:
        masks.append(robot)
        classes.append("robot_arm")
        scores.append(robot_score)
        labels.append("robot_arm")
    if not masks:
        return Proposals.empty(height, width)
    return Proposals(np.stack(masks), classes, np.asarray(scores, np.float32), labels)


@dataclass
class YoloSegmenter:
    """ultralytics YOLO-seg weights at `path`, run with the paper's thresholds.

    `imgsz` None predicts at the size stored in the checkpoint (the size it was trained at).
    """

    path: str
    conf: float = 0.6
    iou: float = 0.7
    mask_threshold: float = 0.7
    imgsz: int | None = None
    retina_masks: bool = True
    device: str = "cpu"
    name: str = "yolo"
    _model: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        what = f"segmenter 'yolo:{self.path}'"
        if not Path(self.path).is_file():  # ultralytics would try to download a bare name such as yolo11n-seg.pt
            raise FileNotFoundError(f"{what}: no such weights file (train one with `obeyed train seg`)")
        ultralytics = import_ultralytics(what)
        try:
            self._model = ultralytics.YOLO(self.path)
        except Exception as e:  # noqa: BLE001 - ultralytics raises many types for a file it cannot read
            raise ValueError(f"{what}: not a YOLO checkpoint ultralytics can load ({first_line(e)})") from e
        if getattr(self._model, "task", "segment") != "segment":
            raise ValueError(f"{what}: a {self._model.task} model, not a segmentation (-seg) one")
        self.name = f"yolo:{self.path}"

    def segment(self, frame: CameraFrame, q: np.ndarray | None = None) -> Proposals:
        size = {} if self.imgsz is None else {"imgsz": self.imgsz}
        results = self._model.predict(
            np.ascontiguousarray(frame.rgb[..., ::-1]),  # ultralytics reads numpy images as BGR
            conf=self.conf,
            iou=self.iou,
            retina_masks=self.retina_masks,
            device=self.device,
            verbose=False,
            **size,
        )
        return results_to_proposals(results[0], frame.height, frame.width, mask_threshold=self.mask_threshold)
