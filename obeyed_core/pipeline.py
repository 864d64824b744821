"""PerceptionGrounder: the paper's perception-grounding module as one object (sections IV.A–B).

The grounder is long-lived: it holds the backends (segmenter, VLM, depth), built once, and the
configuration. `grounder.begin(instruction)` opens a GroundingSession for one rollout, which holds the
rollout's state (tracker, gate, last selection); `session.step(obs)` is the one per-frame call. Its first
step parses the instruction, grounds the base view (VLM over set-of-mark) and the wrist view (cross-view
matching); later steps segment both views, track the selection and re-ground only when the gate fires. The
depth branch runs beside segmentation and grounding, as in the paper's faster variant.

`GrounderSpec` is the same thing by value (backend spec strings + GrounderConfig): frozen and picklable, so
it crosses process boundaries and keys caches; `spec.build()` makes the grounder.

Why one module of ~450 lines: it reads like the paper's figure of the module on purpose (segment, ground the
base view, carry to the wrist view, track, gate, mask the depth), in the order a frame goes through them;
every stage's algorithm is a module of its own (segment, vlm, crossview, grounding, tracking, geometry) and
this file only orders them.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from obeyed_core.crossview import CROSSVIEWS, DEFAULT_CROSSVIEW, Crossview
from obeyed_core.geometry.colorize import grounded_image
from obeyed_core.geometry.depth import DepthBackend, SensorDepth, make_depth
from obeyed_core.geometry.resize import POLICY_IMAGE_SIZE, resize_with_pad
from obeyed_core.grounding.geometric import GeometricMatchConfig, match_geometric
from obeyed_core.grounding.spatial import resolve_spatial, spatial_word
from obeyed_core.marks import draw_marks, masked_crop
from obeyed_core.segment import Segmenter, make_segmenter
from obeyed_core.tracking import MaskTracker, RegroundGate, SelectionTracker
from obeyed_core.types import (
    VIEWS,
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    Selection,
    Timings,
    View,
)
from obeyed_core.vlm import VlmClient, make_vlm
from obeyed_core.vlm.oracle import ground_truth_hints
from obeyed_core.vlm.prompts import match_crossview, parse_instruction, select_base
from obeyed_core.vlm.rules import RULE_PARSER_LABEL, parse_instruction_rules

Mode = Literal["full", "single-stage", "rgb-only", "single-stage-rgb", "none"]
MODES: tuple[str, ...] = ("full", "single-stage", "rgb-only", "single-stage-rgb", "none")
Language = Literal["vlm", "rules"]


@dataclass(frozen=True)
class TrackerConfig:
    """The mask tracker's knobs (see MaskTracker for what each means); its defaults, except the stride."""

    iou_threshold: float = MaskTracker.iou_threshold
    max_missing: int = MaskTracker.max_missing
    max_occluded: int = MaskTracker.max_occluded
    fragment_overlap: float = MaskTracker.fragment_overlap
    occlusion_overlap: float = MaskTracker.occlusion_overlap
    jump_radii: float = MaskTracker.jump_radii
    jump_area_ratio: float = MaskTracker.jump_area_ratio
    #: stride 4: IoU for association needs a sample of the pixels, not all of them (4x less work).
    stride: int = 4

    def build(self) -> MaskTracker:
        return MaskTracker(**asdict(self))


@dataclass(frozen=True)
class GateConfig:
    """The re-grounding gate: `confirm` consecutive cycles before a new or vanished track fires it."""

    confirm: int = RegroundGate.confirm

    def build(self) -> RegroundGate:
        return RegroundGate(confirm=self.confirm)


@dataclass(frozen=True)
class GrounderConfig:
    """How to ground. `mode` follows the paper's ablation rows; `gated=False` re-grounds every cycle."""

    mode: Mode = "full"
    crossview: Crossview = DEFAULT_CROSSVIEW
    language: Language = "vlm"
    gated: bool = True
    depth_range_m: tuple[float, float] = (0.0, 2.0)  # fixed metric colormap range, as the authors' code
    geometric: GeometricMatchConfig = field(default_factory=GeometricMatchConfig)
    parallel_depth: bool = True
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    gate: GateConfig = field(default_factory=GateConfig)

    def check(self) -> None:
        """A ValueError naming the accepted values for a mode or matcher this module does not know."""
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; expected one of {MODES}")
        if self.crossview not in CROSSVIEWS:
            raise ValueError(f"unknown cross-view matcher {self.crossview!r}; expected vlm or geometric")


@dataclass(frozen=True)
class GrounderSpec:
    """A grounder by value: backend spec strings and the configuration, frozen and picklable.

    It crosses process boundaries (batch workers, Ray tasks), keys per-worker grounder caches and is
    written into outputs (`describe()`), so a run says exactly how it grounded.
    """

    segmenter: str = "sim"  # "sim" | "tabletop" | "yolo:PATH"
    vlm: str = "oracle"  # "oracle" | "openai:URL#model" | "hf:PATH"
    depth: str = "sim"  # "sim" | "sensor" | "depth-anything:PATH"
    config: GrounderConfig = field(default_factory=GrounderConfig)

    def build(self) -> PerceptionGrounder:
        """The grounder, its backends built once (a bad spec raises here, before any frame)."""
        return PerceptionGrounder(segmenter=self.segmenter, vlm=self.vlm, depth=self.depth, config=self.config)

    def describe(self) -> dict[str, Any]:
        return {"segmenter": self.segmenter, "vlm": self.vlm, "depth": self.depth, "config": asdict(self.config)}


@dataclass
class _ViewState:
    """Per-view tracking: track ids, the selection as track ids, and the gate over both."""

    tracker: MaskTracker
    gate: RegroundGate
    selected: SelectionTracker = field(default_factory=SelectionTracker)
    selection: Selection | None = None

    def remember(self, sel: Selection, track_ids: list[int], props: Proposals) -> None:
        """Take `sel` as the grounded selection and the current tracks as known to the gate.

        `track_ids` is corrected in place where the selection splits a track (MaskTracker.separate).
        """
        groups = [[m - 1 for m in ms if 1 <= m <= len(props)] for ms in sel.marks.values()]
        track_ids[:] = self.tracker.separate(track_ids, props, groups)
        self.selected.start(sel, track_ids, props)
        self.gate.reset(self.tracker, self.selected.selected_tracks,
                        searching=any(not tids for tids in self.selected.track_ids.values()))
        self.selection = sel


class PerceptionGrounder:
    """Segment → ground (VLM, gated) → cross-view → masked depth, for two views.

    The long-lived part, shared by every rollout: the backends (built once, here) and the configuration.
    Each rollout grounds through its own session, `begin(instruction)`.

    Args:
        segmenter: a Segmenter or its spec string ("sim", "tabletop", "yolo:PATH").
        vlm: a VlmClient or its spec ("oracle", "openai:URL#model", "hf:PATH").
        depth: a DepthBackend or its spec ("sim", "sensor", "depth-anything:PATH").
        config: GrounderConfig (mode, cross-view matcher, tracker, gate).
    """

    def __init__(self, *, segmenter: Segmenter | str = "sim", vlm: VlmClient | str = "oracle",
                 depth: DepthBackend | str = "sim", config: GrounderConfig = GrounderConfig()) -> None:
        config.check()
        self.segmenter = make_segmenter(segmenter) if isinstance(segmenter, str) else segmenter
        self.vlm = make_vlm(vlm) if isinstance(vlm, str) else vlm
        self.depth = make_depth(depth) if isinstance(depth, str) else depth
        self.config = config
        #: The depth estimator's thread (it runs beside segmentation); sessions share it like the backends.
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="obeyed-depth")

    @property
    def vlm_label(self) -> str:
        return self.vlm.label

    def begin(self, instruction: str) -> GroundingSession:
        """A new rollout's session: its first step parses `instruction` and grounds both views."""
        return GroundingSession(self, instruction)

    def close(self) -> None:
        self.pool.shutdown(wait=False)


class GroundingSession:
    """One rollout's grounding state (tracks, gate, last selection, VLM calls) over a shared grounder.

    `step(obs)` is the only per-frame call: the first parses the instruction and grounds both views from
    scratch; later ones track the selection and re-ground when the gate fires (every cycle when ungated).
    """

    def __init__(self, grounder: PerceptionGrounder, instruction: str) -> None:
        self.grounder = grounder
        self.segmenter, self.vlm, self.depth = grounder.segmenter, grounder.vlm, grounder.depth
        self.config = grounder.config
        self._pool = grounder.pool
        self.instruction = instruction
        self.names: list[str] = []
        self.spatial: str | None = None
        self.language_label = ""
        self.vlm_calls = 0
        self.raw: list[str] = []
        self.rejected = False
        self.reason = ""
        self.steps = 0
        self._parsed = False
        self._views: dict[View, _ViewState] = {v: _ViewState(self.config.tracker.build(), self.config.gate.build())
                                             for v in VIEWS}
        self.gate_reason: dict[View, str] = {v: "" for v in VIEWS}
        self._asked: dict[View, bool] = {v: False for v in VIEWS}  # selection recomputed this cycle

    def step(self, obs: Observation) -> GroundedObservation:
        """One control cycle; calls the VLM on the first, then only when the gate fires (or every cycle
        when ungated)."""
        timings = Timings()
        first = self.steps == 0
        if first and not self._parsed:  # once, even if the first cycle fails and is retried
            t = time.perf_counter()
            if self.config.mode != "none":
                self._parse_instruction(self.instruction)
            self._parsed = True
            timings.add("parse", (time.perf_counter() - t) * 1e3)
        out = self._cycle(obs, timings, force=first or not self.config.gated)
        self.steps += 1
        return out

    # --- state --------------------------------------------------------------------------------------
    def _parse_instruction(self, instruction: str) -> None:
        rules = parse_instruction_rules(instruction)
        if self.config.language == "vlm":
            names, raw = parse_instruction(self.vlm, instruction)
            self._count(raw)
            self.language_label = self.vlm.label
        else:
            names, self.language_label = list(rules.names), RULE_PARSER_LABEL
        if not names:
            names = list(rules.names)
        self.names = names
        self.spatial = rules.spatial or (spatial_word(names[0]) if names else None)
        if not names:  # a blank instruction, or one in words no parser reads: nothing to ground, say so
            self.rejected = True
            self.reason = (f"no object named in the instruction {instruction[:80]!r} ({self.language_label} "
                           f"found none): say which object to move, e.g. 'put the ketchup bottle in the grey bin'")

    def _count(self, raw: str) -> None:
        """One VLM call happened when it left an answer (prompts skip the call when nothing can be asked)."""
        if raw:
            self.vlm_calls += 1
            self.raw.append(raw)

    # --- one cycle ----------------------------------------------------------------------------------
    def _cycle(self, obs: Observation, timings: Timings, *, force: bool) -> GroundedObservation:
        cfg = self.config
        q = obs.q
        depth_job: Future[dict[View, tuple[np.ndarray, bool]]] | _Done | None = None
        if cfg.mode not in ("rgb-only", "single-stage-rgb", "none"):
            # An estimator runs beside segmentation and grounding (the paper's faster variant); depth that
            # comes with the frame has nothing to overlap, and a thread hand-off would only add latency.
            if cfg.parallel_depth and not isinstance(self.depth, SensorDepth):
                depth_job = self._pool.submit(self._depths, obs)
            else:
                t = time.perf_counter()
                depth_job = _Done(self._depths(obs))
                timings.add("depth", (time.perf_counter() - t) * 1e3)

        t = time.perf_counter()
        props = {v: self.segmenter.segment(obs.frame(v), q) for v in VIEWS}
        timings.add("segment", (time.perf_counter() - t) * 1e3)

        regrounded = False
        track_ids: dict[View, list[int]] = {v: [] for v in VIEWS}
        self._asked = {v: False for v in VIEWS}
        if cfg.mode == "none":
            sel = {v: Selection({}, source="none") for v in VIEWS}
        else:
            t = time.perf_counter()
            track_ids = {v: self._views[v].tracker.update(props[v]) for v in VIEWS}
            timings.add("track", (time.perf_counter() - t) * 1e3)
            sel, regrounded = self._ground(obs, props, track_ids, timings, force=force)

        depths: dict[View, tuple[np.ndarray, bool]] | None = None
        if depth_job is not None:
            t = time.perf_counter()
            depths = depth_job.result()
            timings.add("depth_wait", (time.perf_counter() - t) * 1e3)

        views = {v: self._compose(obs.frame(v), props[v], sel[v], depths[v] if depths else None, timings)
                 for v in VIEWS}
        return GroundedObservation(
            base=views["base"], wrist=views["wrist"], names=list(self.names), rejected=self.rejected,
            reason=self.reason, regrounded=regrounded, vlm_calls=self.vlm_calls, vlm_label=self.vlm.label,
            gate_reason="; ".join(f"{v}: {r}" for v, r in self.gate_reason.items() if r),
            timings=timings, q=None if q is None else np.asarray(q).copy(), instruction=self.instruction,
            **self._gate_states(track_ids))

    def _gate_states(self, track_ids: dict[View, list[int]]) -> dict:
        """Per view: regrounded / tracked / lost, and the names whose grounded tracks are unseen now."""
        states: dict[View, str] = {}
        lost: dict[View, list[str]] = {}
        for v in VIEWS:
            seen = set(track_ids[v])
            lost[v] = sorted(n for n, tids in self._views[v].selected.track_ids.items()
                             if tids and not tids & seen)
            states[v] = "regrounded" if self._asked[v] else ("lost" if lost[v] else "tracked")
        return {"gate_state": states, "lost_names": lost}

    def _depths(self, obs: Observation) -> dict[View, tuple[np.ndarray, bool]]:
        return {v: self.depth.estimate(obs.frame(v)) for v in VIEWS}

    # --- grounding ----------------------------------------------------------------------------------
    def _ground(self, obs: Observation, props: dict[View, Proposals], track_ids: dict[View, list[int]],
                timings: Timings, *, force: bool) -> tuple[dict[View, Selection], bool]:
        cfg = self.config
        base, wrist = self._views["base"], self._views["wrist"]
        t = time.perf_counter()
        fire_b, self.gate_reason["base"] = base.gate.check(base.tracker)
        fire_w, self.gate_reason["wrist"] = wrist.gate.check(wrist.tracker)
        timings.add("gate", (time.perf_counter() - t) * 1e3)

        regrounded = False
        t = time.perf_counter()
        if force or base.selection is None or fire_b:
            first = base.selection is None
            base_sel = self._ground_base(obs.base, props["base"], first=first)
            if not first:  # a re-grounding adds what it finds but keeps what is still tracked
                base_sel = _merge(base_sel, base.selected.carry(track_ids["base"]),
                                  prefer_tracked={self.names[0]} if self.spatial and self.names else set())
            base.remember(base_sel, track_ids["base"], props["base"])
            regrounded = self._asked["base"] = True
        else:
            base_sel = base.selected.carry(track_ids["base"])
        timings.add("ground", (time.perf_counter() - t) * 1e3)

        t = time.perf_counter()
        single = cfg.mode in ("single-stage", "single-stage-rgb")
        if cfg.crossview == "geometric" and not single:
            wrist_sel = match_geometric(obs.base, props["base"], base_sel, obs.wrist, props["wrist"],
                                        cfg.geometric)
            if wrist.selection is not None:
                wrist_sel = _carry_hidden(wrist_sel, base_sel, wrist.selected.carry(track_ids["wrist"]))
            wrist.remember(wrist_sel, track_ids["wrist"], props["wrist"])
            self._asked["wrist"] = True
        elif force or regrounded or wrist.selection is None or fire_w:
            wrist_sel = (self._ground_single(obs.wrist, props["wrist"]) if single
                         else self._ground_crossview(obs.base, props["base"], base_sel, obs.wrist, props["wrist"]))
            if wrist.selection is not None and not single:  # no reference crop for what the base cannot see
                wrist_sel = _carry_hidden(wrist_sel, base_sel, wrist.selected.carry(track_ids["wrist"]))
            wrist.remember(wrist_sel, track_ids["wrist"], props["wrist"])
            regrounded = self._asked["wrist"] = True
        else:
            wrist_sel = wrist.selected.carry(track_ids["wrist"])
        timings.add("crossview", (time.perf_counter() - t) * 1e3)
        return {"base": base_sel, "wrist": wrist_sel}, regrounded

    def _vlm_select(self, frame: CameraFrame, props: Proposals, names: list[str]) -> Selection:
        som = draw_marks(frame.rgb, props)
        marks, raw = select_base(self.vlm, som, names, props.marks, hints=ground_truth_hints(frame, props))
        self._count(raw)
        return Selection({n: list(marks.get(n, [])) for n in names}, source=self.vlm.label, raw=raw)

    def _ground_base(self, frame: CameraFrame, props: Proposals, *, first: bool) -> Selection:
        names = list(self.names)
        vlm_names = [n for n in names if not (self.spatial and n == names[0])]
        sel = self._vlm_select(frame, props, vlm_names) if vlm_names else Selection({}, self.vlm.label)
        marks = dict(sel.marks)
        if self.spatial and names:
            receptacle = {m for n in vlm_names for m in marks.get(n, [])}
            ids, why = resolve_spatial(self.spatial, props, exclude=receptacle)
            marks = {names[0]: ids, **marks}
            if why and first:
                self.rejected, self.reason = True, why
        sel = Selection({n: marks.get(n, []) for n in names}, source=sel.source, raw=sel.raw)
        if first and names:
            target = names[0]
            if not sel.marks.get(target):
                self.rejected = True
                self.reason = self.reason or (
                    f"'{target}' is not in the base view: {sel.source} selected no mark for it "
                    f"(valid marks {props.marks})")
            else:
                self.rejected, self.reason = False, ""
        return sel

    def _ground_single(self, frame: CameraFrame, props: Proposals) -> Selection:
        """Single-stage ablation: the wrist view grounded on its own, from the names alone."""
        if self.spatial:
            sel = self._vlm_select(frame, props, self.names[1:])
            ids, _ = resolve_spatial(self.spatial, props, exclude=set(sel.all_marks()))
            return Selection({self.names[0]: ids, **sel.marks}, source=sel.source, raw=sel.raw)
        return self._vlm_select(frame, props, self.names)

    def _ground_crossview(self, base: CameraFrame, base_props: Proposals, base_sel: Selection,
                          wrist: CameraFrame, wrist_props: Proposals) -> Selection:
        refs = [(n, masked_crop(base.rgb, base_props.mask_of(ids))) for n, ids in base_sel.marks.items() if ids]
        if not refs:
            return Selection({n: [] for n in base_sel.marks}, source=self.vlm.label)
        som = draw_marks(wrist.rgb, wrist_props)
        hints = ground_truth_hints(wrist, wrist_props, references=(
            base, {n: base_props.mask_of(ids) for n, ids in base_sel.marks.items() if ids}))
        marks, raw = match_crossview(self.vlm, refs, som, wrist_props.marks, hints=hints)
        self._count(raw)
        return Selection({n: list(marks.get(n, [])) for n in base_sel.marks}, source=self.vlm.label, raw=raw)

    # --- compose ------------------------------------------------------------------------------------
    def _compose(self, frame: CameraFrame, props: Proposals, sel: Selection,
                 depth: tuple[np.ndarray, bool] | None, timings: Timings) -> GroundedView:
        t = time.perf_counter()
        mode = self.config.mode
        task_mask = props.mask_of(sel.all_marks())
        keep = task_mask | props.robot_mask()
        if mode == "none":
            image, d = frame.rgb, None
        elif depth is None:  # RGB-only ablations
            image, d = grounded_image(frame.rgb, None, keep, mode="rgb"), None
        else:
            d, metric = depth
            image = grounded_image(frame.rgb, d, keep, metric=metric, range_m=self.config.depth_range_m)
        timings.add("colorize_mask", (time.perf_counter() - t) * 1e3)
        t = time.perf_counter()
        small = resize_with_pad(image, *POLICY_IMAGE_SIZE)
        timings.add("policy_resize", (time.perf_counter() - t) * 1e3)
        return GroundedView(image=image, policy_image=small, mask=task_mask, keep_mask=keep,
                            proposals=props, selection=sel, depth=d)


class _Done:
    """A finished future, for the sequential depth path."""

    def __init__(self, value: dict) -> None:
        self._value = value

    def result(self) -> dict:
        return self._value


def _carry_hidden(projected: Selection, base_sel: Selection, tracked: Selection) -> Selection:
    """Names hidden in the base view (the arm in front of a held object) keep their tracked wrist marks.

    There is nothing to project (geometric) and no reference crop to show (vlm) when the base view cannot
    see an object, but the wrist view still can: the object the gripper carries is the clearest thing in it.
    """
    marks, carried = dict(projected.marks), False
    for n, ms in projected.marks.items():
        if not ms and not base_sel.marks.get(n) and tracked.marks.get(n):
            marks[n], carried = tracked.marks[n], True
    if not carried:
        return projected
    return Selection(marks, source=f"{projected.source}+tracked", confidence=projected.confidence, raw=projected.raw)


def _merge(new: Selection, tracked: Selection, prefer_tracked: set[str]) -> Selection:
    """A re-grounding's answer, falling back to the tracked marks where it found nothing.

    Names in `prefer_tracked` (a spatial reference) keep their tracked object while it is alive: the
    "left object" must not change identity once the robot starts moving it.
    """
    marks = {}
    for n, ms in new.marks.items():
        kept = tracked.marks.get(n, [])
        marks[n] = kept if kept and (n in prefer_tracked or not ms) else ms
    return Selection(marks, source=new.source, confidence=new.confidence, raw=new.raw)
