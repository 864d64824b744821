"""The data that flows through one control cycle, in one place.

Plain dataclasses over numpy arrays; every stage reads these and returns these, nothing else.
Shapes are in the type comments: H x W images, masks boolean H x W.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np

View = Literal["base", "wrist"]
VIEWS: tuple[View, View] = ("base", "wrist")
ProposalClass = Literal["robot_arm", "object"]
#: How a view's selection came about this cycle: "regrounded" (asked again: the VLM, or the geometric
#: projection that runs every cycle), "tracked" (carried by track ids, every grounded object seen), "lost"
#: (carried, but an object grounded in this view is not seen now: hidden, gone, or its track broke).
GateState = Literal["regrounded", "tracked", "lost"]
PROPOSAL_CLASSES: tuple[ProposalClass, ProposalClass] = ("robot_arm", "object")
#: Ground-truth segmentation kinds of the sim.
SegKind = Literal["robot_arm", "gripper", "object", "bin", "table", "background"]
_T = TypeVar("_T")


@dataclass
class CameraFrame:
    """One camera image with what is needed to lift it to 3D.

    `T_world_cam` is world-from-camera in the OpenCV convention (x right, y down, z forward).
    `depth` is metric (metres, float32, 0 = no return) or None when the camera gives none.
    `seg` / `seg_ids` are ground truth, present only for sim frames.
    """

    rgb: np.ndarray  # H x W x 3 uint8
    K: np.ndarray  # 3 x 3 float64
    T_world_cam: np.ndarray  # 4 x 4 float64
    depth: np.ndarray | None = None  # H x W float32 metres
    seg: np.ndarray | None = None  # H x W int32 instance ids (sim ground truth)
    seg_ids: dict[int, SegInfo] | None = None  # id -> name/kind (sim ground truth)
    stamp: float = 0.0  # seconds

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


@dataclass(frozen=True)
class SegInfo:
    """What a ground-truth segmentation id stands for."""

    name: str
    kind: SegKind


@dataclass
class Observation:
    """Everything the grounding module sees at one control cycle."""

    base: CameraFrame
    wrist: CameraFrame
    q: np.ndarray  # 7: six joint angles (rad) + binary gripper (1 = closed)
    instruction: str = ""
    stamp: float = 0.0

    def frame(self, view: View) -> CameraFrame:
        return self.base if view == "base" else self.wrist


@dataclass
class Proposals:
    """Instance mask proposals for one view; index i is mark number i + 1 in set-of-mark prompts.

    The masks are not modified once made (a stage that wants other masks makes new `Proposals`), which is
    what lets `derived` compute a value from them once for every consumer.
    """

    masks: np.ndarray  # N x H x W bool
    classes: list[ProposalClass]
    scores: np.ndarray  # N float32
    #: Optional per-proposal label (sim ground-truth name, or a detector's class name); never shown to a VLM.
    labels: list[str | None] = field(default_factory=list)
    #: key -> (the masks array it was computed from, value); see `derived`.
    _derived: dict[str, tuple[np.ndarray, Any]] = field(default_factory=dict, init=False, repr=False,
                                                        compare=False)

    def __post_init__(self) -> None:
        n = len(self.masks)
        if len(self.classes) != n or len(self.scores) != n:
            raise ValueError(f"proposals: {n} masks but {len(self.classes)} classes, {len(self.scores)} scores")
        if not self.labels:
            self.labels = [None] * n
        if len(self.labels) != n:
            raise ValueError(f"proposals: {n} masks but {len(self.labels)} labels")

    def __len__(self) -> int:
        return len(self.masks)

    def derived(self, key: str, compute: Callable[[Proposals], _T]) -> _T:
        """`compute(self)`, computed once per proposal set and `key`, for values derived from the masks
        that several consumers need for the same frame (e.g. where the set-of-mark numbers go: the VLM
        prompt, the studio's layers and the recorder's annotations all draw them). Recomputed when `masks`
        is replaced by another array. Two threads may both compute a missing value; either result is kept,
        and both are the same."""
        hit = self._derived.get(key)
        if hit is not None and hit[0] is self.masks:
            return hit[1]
        value = compute(self)
        self._derived[key] = (self.masks, value)
        return value

    @property
    def marks(self) -> list[int]:
        """Mark numbers as shown to the VLM: 1..N."""
        return list(range(1, len(self) + 1))

    @classmethod
    def empty(cls, height: int, width: int) -> Proposals:
        return cls(np.zeros((0, height, width), bool), [], np.zeros(0, np.float32))

    def mask_of(self, marks: list[int]) -> np.ndarray:
        """Union of the masks of the given mark numbers (1-based)."""
        out = np.zeros(self.masks.shape[1:], bool)
        for m in marks:
            if 1 <= m <= len(self):
                out |= self.masks[m - 1]
        return out

    def robot_mask(self) -> np.ndarray:
        out = np.zeros(self.masks.shape[1:], bool)
        for i, c in enumerate(self.classes):
            if c == "robot_arm":
                out |= self.masks[i]
        return out


@dataclass
class Selection:
    """Which proposals (mark numbers, 1-based) belong to each task object name, in one view."""

    marks: dict[str, list[int]]  # name -> mark ids; [] = the object is not visible / absent
    source: str  # "vlm:<backend>", "sim oracle", "geometric", "tracked", ...
    confidence: dict[str, float] = field(default_factory=dict)
    raw: str = ""  # the VLM's raw answer, kept for display

    def all_marks(self) -> list[int]:
        return sorted({m for ms in self.marks.values() for m in ms})


@dataclass
class Timings:
    """Per-stage wall time of one cycle, milliseconds."""

    ms: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, ms: float) -> None:
        self.ms[stage] = self.ms.get(stage, 0.0) + ms

    @property
    def total(self) -> float:
        return float(sum(self.ms.values()))


@dataclass
class GroundedView:
    """One view after grounding: what the policy sees, and why."""

    image: np.ndarray  # H x W x 3 uint8: masked colorized depth (or masked RGB in rgb-only mode)
    policy_image: np.ndarray  # 224 x 224 x 3 uint8, openpi resize-with-pad of `image`
    mask: np.ndarray  # H x W bool: selected task objects (robot arm excluded)
    keep_mask: np.ndarray  # H x W bool: everything left visible (task objects + robot arm)
    proposals: Proposals
    selection: Selection
    depth: np.ndarray | None = None  # H x W float32 metres (or relative) that was colorized


@dataclass
class GroundedObservation:
    """The output of the perception-grounding module for one control cycle."""

    base: GroundedView
    wrist: GroundedView
    names: list[str]  # task object names parsed from the instruction (queried object first, receptacle)
    rejected: bool = False
    reason: str = ""
    regrounded: bool = False  # whether this cycle called the VLM
    gate_reason: str = ""  # why the gate fired this cycle ("" when it held)
    vlm_calls: int = 0  # cumulative over the grounding session
    vlm_label: str = ""  # backend as shown to users ("sim oracle", "openai:…")
    timings: Timings = field(default_factory=Timings)
    q: np.ndarray | None = None
    instruction: str = ""
    #: Per view: the gate's state this cycle (see GateState); a live run shows it beside each view.
    gate_state: dict[View, GateState] = field(default_factory=dict)
    #: Per view: task names grounded to tracks there whose tracks are not seen this cycle ("lost" views).
    lost_names: dict[View, list[str]] = field(default_factory=dict)

    def view(self, view: View) -> GroundedView:
        return self.base if view == "base" else self.wrist
