"""`grounded-geometric`: a sim policy that sees only what the VLA sees, and acts on the geometry in it.

Its inputs are the grounded views (masked colorized depth — decoded back to metres through the colormap,
the way a VLA has to read it), the selections the grounding module made, the camera calibration and the
proprioception. It never reads the simulator's ground truth. It is the project's own baseline that the
grounded interface carries what a pick-and-place policy needs: the target's position, height and
orientation from the masked depth, the bin from its mask, abstention when grounding rejected the
instruction.

Motion reuses the scripted expert's planner (straight TCP lines through IK at joint-speed limits); only
the world it plans in is a perceived one, rebuilt from every grounded observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from obeyed_core.geometry.camera import backproject
from obeyed_core.geometry.colorize import TURBO_RGB
from obeyed_core.policy.base import EpisodeContext, PolicyError, PolicyStatus
from obeyed_core.policy.planner import CLEARANCE, ObjectSize, PickPlacePlanner
from obeyed_core.robot.gripper import FINGER_STROKE, FINGER_TIP_BELOW_TCP, GRASP_DEPTH, PAD_HEIGHT
from obeyed_core.types import VIEWS, CameraFrame, GroundedObservation, GroundedView, Observation, View

#: Tallest object the policy plans to clear without seeing it (distractors are masked out of its view).
UNSEEN_CLEARANCE_TOP = 0.26
#: Target pixels a view needs before its estimate is trusted.
MIN_POINTS = 150
#: Wrist-view pixels of the target that make the wrist the better source (it looks straight down).
WRIST_PREFERRED_POINTS = 1500
#: A mask reaching this close (px) to the image border is cut off by it: its points are only part of the object.
BORDER_PX = 2
#: Points this close (m) below the top are the object's top face (a lid, a seal strip), seen whole from above.
TOP_FACE_DEPTH = 0.015
#: A top face this elongated (ratio of its spreads) gives the grasp axis; a rounder one (a cap) leaves it
#: to the walls at grasp height.
TOP_FACE_ELONGATION = 1.3
#: Estimate sources, worst first: one replaces the current estimate only when it is at least as good.
SOURCE_RANK = {"wrist-clipped": 0, "base": 1, "wrist": 2}

_LUT_TREE = cKDTree(TURBO_RGB.astype(np.float32))


def decode_depth(image: np.ndarray, mask: np.ndarray, range_m: tuple[float, float] = (0.0, 2.0)) -> np.ndarray:
    """Metric depth (float32, 0 = unknown) of `mask`'s pixels, read back from a TURBO-colorized image.

    The inverse of geometry.colorize for metric depth: nearest colormap entry, then the linear range map.
    Resolution is the colormap's 256 steps (about 8 mm over 0–2 m).
    """
    out = np.zeros(image.shape[:2], np.float32)
    idx = np.flatnonzero(mask.reshape(-1) & image.reshape(-1, 3).any(axis=1))
    if len(idx) == 0:
        return out
    _, gray = _LUT_TREE.query(image.reshape(-1, 3)[idx].astype(np.float32))
    lo, hi = range_m
    out.reshape(-1)[idx] = hi - gray.astype(np.float32) * ((hi - lo) / 255.0)
    return out


def view_points(view: GroundedView, frame: CameraFrame, name: str, range_m: tuple[float, float]) -> np.ndarray:
    """World points of the selected object `name` in one grounded view (N x 3, maybe empty)."""
    marks = view.selection.marks.get(name, [])
    if not marks:
        return np.zeros((0, 3))
    mask = view.proposals.mask_of(marks)
    depth = decode_depth(view.image, mask, range_m)
    return backproject(depth, frame.K, frame.T_world_cam, mask=mask)


def touches_border(mask: np.ndarray, margin: int = BORDER_PX) -> bool:
    """Whether `mask` reaches the image border, i.e. the object may go on beyond the image."""
    return bool(mask[:margin].any() or mask[-margin:].any() or mask[:, :margin].any() or mask[:, -margin:].any())


@dataclass
class TargetEstimate:
    """What the policy believes about the object it is to pick, in the world (robot base) frame."""

    x: float
    y: float
    top: float
    yaw: float  # direction of the narrow horizontal axis: the fingers close along it
    width: float
    source: str


def estimate_target(points: np.ndarray, source: str) -> TargetEstimate | None:
    """Centre, top and grasp axis from an object's visible surface points (the table is z = 0)."""
    if len(points) < MIN_POINTS:
        return None
    z = points[:, 2]
    top = float(np.percentile(z, 98))
    # The band the pads will close on, and the top band for the centre: both seen well from above.
    grasp_z = max(top - GRASP_DEPTH, PAD_HEIGHT / 2.0)
    band = points[np.abs(z - grasp_z) < PAD_HEIGHT / 2.0]
    upper = points[z >= top - 0.03]
    core = upper if len(upper) >= 30 else points
    cx, cy = (float(v) for v in np.median(core[:, :2], axis=0))
    xy = (band if len(band) >= 30 else core)[:, :2] - [cx, cy]
    minor = _narrow_axis(points[z >= top - TOP_FACE_DEPTH, :2] - [cx, cy]) or _narrow_axis(xy, 1.0)
    assert minor is not None  # an elongation of 1 is always met
    width = float(4.0 * np.std(xy @ np.asarray(minor)))
    return TargetEstimate(cx, cy, top, math.atan2(minor[1], minor[0]), width, source)


def _narrow_axis(xy: np.ndarray, min_elongation: float = TOP_FACE_ELONGATION) -> tuple[float, float] | None:
    """The direction of smallest spread of `xy` (N x 2), or None when the points are too few or too round.

    A lid or a bag's seal, the whole of it seen from any side, gives the axis directly; the walls at grasp
    height do not when the camera looks at an end: then the one wall in view runs across the object.
    """
    if len(xy) < 30:
        return None
    evals, evecs = np.linalg.eigh(np.cov(xy.T) + 1e-9 * np.eye(2))
    if math.sqrt(max(evals[1], 0.0) / max(evals[0], 1e-12)) < min_elongation:
        return None
    return float(evecs[0, 0]), float(evecs[1, 0])


def pick_estimate(wrist: np.ndarray, wrist_clipped: bool, base: np.ndarray) -> TargetEstimate | None:
    """The target estimate from the better view: the wrist when it sees enough of the target and all of it.

    A target cut off by the wrist image's border (a tall bottle beside the wrist camera at home) shows only
    its lower part there: the top and centre of that part are centimetres off, so the base view is used
    instead, and the cut-off wrist view only when the base view has too little (ranked below it).
    """
    if len(wrist) >= WRIST_PREFERRED_POINTS and not wrist_clipped:
        return estimate_target(wrist, "wrist")
    return estimate_target(base, "base") or estimate_target(wrist, "wrist-clipped" if wrist_clipped else "wrist")


@dataclass
class PerceivedWorld:
    """The slice of SimWorld's interface the expert's planner reads, filled from grounded observations."""

    target: str
    bin_xy: tuple[float, float]
    estimate: TargetEstimate
    joint_positions: np.ndarray
    gripper_closed: bool = False
    #: Per view, the median height of the target's visible points this cycle (absent: not seen now) and
    #: where they were last seen before the grasp: the "did it come up" check compares the two.
    heights: dict[View, float] = field(default_factory=dict)
    rest_heights: dict[View, float] = field(default_factory=dict)
    history: list[str] = field(default_factory=list)

    @property
    def object_names(self) -> list[str]:
        return [self.target]

    @property
    def gripper_opening(self) -> float:
        # The policy knows only the binary gripper command; the check it feeds treats closed as "holding".
        return FINGER_STROKE / 2 if self.gripper_closed else 0.0

    def object_spec(self, name: str) -> ObjectSize:
        e = self.estimate
        height = max(e.top, 0.03)
        grasp = max(height - GRASP_DEPTH, min(PAD_HEIGHT / 2.0 + 0.005, height / 2.0))
        return ObjectSize(height=height, grasp_height=grasp)

    def object_pose(self, name: str) -> np.ndarray:
        """Bottom-centre pose with local y along the closing axis (the expert's grasp convention)."""
        e = self.estimate
        yaw = e.yaw - math.pi / 2  # local y = (cos yaw_e, sin yaw_e)
        T = np.eye(4)
        T[:3, :3] = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0],
                              [0.0, 0.0, 1.0]])
        T[:3, 3] = [e.x, e.y, 0.0]
        return T

    def object_center(self, name: str) -> np.ndarray:
        """The target's centre; its height is how far it rose since the grasp began (the planner, which reads
        it for the "did it come up" check, takes only differences of it)."""
        return np.array([self.estimate.x, self.estimate.y, self.rise() or 0.0])

    def rise(self) -> float | None:
        """How far the target's visible points rose, in the first view (base, then wrist) that sees it now and
        saw it before the grasp; None when no view does. Either view can lose it under the gripper; the wrist
        sees a held object all through the lift, when its segmenter still finds it between the fingers."""
        for view in VIEWS:
            if view in self.heights and view in self.rest_heights:
                return self.heights[view] - self.rest_heights[view]
        return None


class PerceivedPlanner(PickPlacePlanner):
    """The expert's planner, with travel heights that also clear objects the policy cannot see."""

    def _travel_z(self) -> float:
        return max(super()._travel_z(), self._clear(UNSEEN_CLEARANCE_TOP))

    def _carry_z(self, grasp_height: float) -> float:
        return max(super()._carry_z(grasp_height), UNSEEN_CLEARANCE_TOP + 0.07 + grasp_height)

    def _holding(self) -> bool:
        """A grasp that failed leaves the target where it stood, in view again once the gripper rises; one that
        holds it takes it out of sight (between the fingers, under the arm), where a segmenter often loses it.
        So a target that no view sees after the lift counts as held; one seen not to rise does not."""
        w = self._world
        if isinstance(w, PerceivedWorld) and w.rise() is None:
            return True
        return super()._holding()

    @staticmethod
    def _clear(top: float) -> float:
        return top + CLEARANCE + FINGER_TIP_BELOW_TCP


class GroundedGeometricPolicy:
    """Pick the grounded target by its masked depth and drop it at the grounded bin; abstain on rejection.

    Args:
        range_m: the metric range the grounding module colorized depth over (GrounderConfig.depth_range_m).
    """

    name = "grounded-geometric"
    privileged = False
    needs_grounding = True

    def __init__(self, *, range_m: tuple[float, float] = (0.0, 2.0)) -> None:
        self.range_m = range_m
        self.done = False
        self.abstained = False
        self.reason = ""
        self.info: dict = {}
        self._planner: PerceivedPlanner | None = None
        self._world: PerceivedWorld | None = None
        self._instruction = ""

    @property
    def phase(self) -> str:
        if self.abstained:
            return "abstain"
        return self._planner.phase if self._planner is not None else "idle"

    @property
    def status(self) -> PolicyStatus:
        return PolicyStatus(done=self.done, abstained=self.abstained, reason=self.reason, phase=self.phase)

    def reset(self, context: EpisodeContext) -> None:
        self._instruction = context.instruction
        self._planner = PerceivedPlanner(control_hz=context.control_hz)
        self._world = None
        self.done = self.abstained = False
        self.reason = ""
        self.info = {}

    def close(self) -> None:
        pass

    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray:
        if self._planner is None:
            raise RuntimeError("GroundedGeometricPolicy.act() before reset()")
        if grounded is None:
            raise PolicyError(f"policy {self.name} acts on grounded observations: ground the instruction first")
        q6 = np.asarray(obs.q[:6], float)
        if self._world is None:
            if grounded.rejected or not grounded.names:
                return self._abstain(q6, grounded.reason or "grounding found no task object")
            est = self._estimate(grounded, self._target_points(grounded, obs, grounded.names[0]))
            bin_xy = self._bin_xy(grounded, obs)
            if est is None or bin_xy is None:
                what = "the target" if est is None else "the bin"
                return self._abstain(q6, f"{what} is not visible enough in the grounded views to act on")
            self._world = PerceivedWorld(grounded.names[0], bin_xy, est, q6.copy())
            self._planner.begin(self._world, grounded.names[0])
        else:
            self._update(grounded, obs)
        action = self._planner.next_target()
        self._world.gripper_closed = bool(action[6] > 0.5)
        self.done = self._planner.done
        self.reason = self._planner.reason
        e = self._world.estimate
        self.info = {"phase": self.phase, "target_xy": [round(e.x, 4), round(e.y, 4)], "top": round(e.top, 4),
                     "estimate_from": e.source}
        return action

    # --- perception -----------------------------------------------------------------------------------
    def _abstain(self, q6: np.ndarray, why: str) -> np.ndarray:
        self.done = self.abstained = True
        self.reason = f"abstained: {why}"
        return np.concatenate([q6, [0.0]])

    def _points(self, grounded: GroundedObservation, obs: Observation, view: View, name: str) -> np.ndarray:
        return view_points(grounded.view(view), obs.frame(view), name, self.range_m)

    def _target_points(self, grounded: GroundedObservation, obs: Observation, name: str) -> dict[View, np.ndarray]:
        """The target's world points in each view, decoded once per cycle for the estimate and the lift check."""
        return {view: self._points(grounded, obs, view, name) for view in VIEWS}

    def _estimate(self, grounded: GroundedObservation, points: dict[View, np.ndarray]) -> TargetEstimate | None:
        view = grounded.view("wrist")
        clipped = touches_border(view.proposals.mask_of(view.selection.marks.get(grounded.names[0], [])))
        return pick_estimate(points["wrist"], clipped, points["base"])

    def _bin_xy(self, grounded: GroundedObservation, obs: Observation) -> tuple[float, float] | None:
        names = grounded.names[1:]
        for view in VIEWS:
            pts = np.concatenate([self._points(grounded, obs, view, n) for n in names]) if names else np.zeros((0, 3))
            if len(pts) >= MIN_POINTS:
                # The bin's rim is its highest ring: its centre is the middle of the rim's extent.
                rim = pts[pts[:, 2] >= np.percentile(pts[:, 2], 80)]
                lo, hi = np.percentile(rim[:, :2], 5, axis=0), np.percentile(rim[:, :2], 95, axis=0)
                return float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2)
        return None

    def _update(self, grounded: GroundedObservation, obs: Observation) -> None:
        """Refine the target from the wrist while approaching; afterwards only watch whether it rose."""
        w = self._world
        assert w is not None
        w.joint_positions = np.asarray(obs.q[:6], float)
        phase = self.phase
        points = self._target_points(grounded, obs, w.target)
        if phase in ("start", "approach", "descend", "regrasp"):
            est = self._estimate(grounded, points)
            if est is not None and SOURCE_RANK[est.source] >= SOURCE_RANK[w.estimate.source]:
                w.estimate = est
        if phase == "regrasp":
            w.rest_heights.clear()  # the next approach measures the rise from where the target lies then
        for view, pts in points.items():
            if len(pts) < 30:
                w.heights.pop(view, None)
                continue
            w.heights[view] = float(np.median(pts[:, 2]))
            if phase in ("start", "approach", "descend"):
                w.rest_heights[view] = w.heights[view]
