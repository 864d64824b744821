"""Grounding evaluated against the sim's ground truth, over whole expert rollouts.

The expert drives the robot from ground truth, so the rollout is the same whatever the grounder picks;
the grounder only watches. That isolates grounding quality from policy quality.

Every figure judges a selection by the overlap of its MASK with the target's ground-truth pixels, never by
a label, so any segmenter (sim, tabletop, yolo:PATH) is graded the same way: the base view is correct when
the selected target mask has IoU >= `BASE_IOU_CORRECT` with the target, the wrist view is scored by that
IoU on every frame where the target is visible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from obeyed_core.masks import mask_iou as iou
from obeyed_core.pipeline import GrounderSpec, PerceptionGrounder
from obeyed_core.types import VIEWS, CameraFrame, GroundedObservation, GroundedView, Observation, View

#: A target counts as visible in a view when it covers at least this fraction of the image.
MIN_VISIBLE_FRACTION = 0.001
#: The base selection of the target is correct at this IoU with its ground-truth mask.
BASE_IOU_CORRECT = 0.5


def gt_mask(frame: CameraFrame, name: str) -> np.ndarray:
    """Ground-truth pixels of the object called `name` (sim frames only)."""
    if frame.seg is None or frame.seg_ids is None:
        raise ValueError("ground-truth evaluation needs sim frames with segmentation")
    ids = [i for i, info in frame.seg_ids.items() if info.name == name]
    return np.isin(frame.seg, ids) if ids else np.zeros(frame.seg.shape, bool)


def target_mask(view: GroundedView, names: list[str]) -> np.ndarray:
    """The grounder's mask for the queried object (the first task name)."""
    if not names:
        return np.zeros(view.mask.shape, bool)
    return view.proposals.mask_of(view.selection.marks.get(names[0], []))


def visible_unselected(obs: Observation, g: GroundedObservation, *, min_iou: float = 0.5,
                       min_fraction: float = MIN_VISIBLE_FRACTION) -> dict[View, list[str]]:
    """Per view, the task names the sim sees there (ground truth) that the grounder did not select.

    A name counts as visible when its ground-truth pixels cover `min_fraction` of the image, and as not
    selected when the selection's mask for it overlaps them by IoU below `min_iou`. Names that are no
    ground-truth object (spatial references such as "left object") are never reported. What a live
    studio warns about in the sim; on camera frames the gate's state (`g.gate_state`) stands in for it.
    """
    out: dict[View, list[str]] = {}
    for v in VIEWS:
        frame, view = obs.frame(v), g.view(v)
        miss = []
        for name in g.names:
            gt = gt_mask(frame, name)
            if gt.sum() < min_fraction * gt.size:
                continue
            if iou(view.proposals.mask_of(view.selection.marks.get(name, [])), gt) < min_iou:
                miss.append(name)
        out[v] = miss
    return out


@dataclass
class EpisodeGrounding:
    scenario: str
    seed: int
    target: str | None
    base_correct: bool
    rejected: bool
    rejection_correct: bool
    wrist_ious: list[float] = field(default_factory=list)
    vlm_calls: int = 0
    steps: int = 0
    base_iou: float = 0.0  # IoU of the first base selection of the target with its ground truth (0 if rejected)


@dataclass
class GroundingReport:
    episodes: list[EpisodeGrounding]
    segmenter: str = "sim"  # which segmenter made the proposals (the summary says it)

    def summary(self) -> dict:
        eps = self.episodes
        with_target = [e for e in eps if e.target is not None]
        ious = [x for e in eps for x in e.wrist_ious]
        return {
            "episodes": len(eps),
            "segmenter": self.segmenter,
            "base_target_accuracy": float(np.mean([e.base_correct for e in with_target])) if with_target else None,
            "base_target_iou_median": float(np.median([e.base_iou for e in with_target])) if with_target else None,
            "wrist_target_iou_median": float(np.median(ious)) if ious else None,
            "wrist_frames_iou_ge_0_8": float(np.mean([x >= 0.8 for x in ious])) if ious else None,
            "wrist_frames_evaluated": len(ious),
            "rejection_accuracy": float(np.mean([e.rejection_correct for e in eps])) if eps else None,
            "vlm_calls_per_episode": float(np.mean([e.vlm_calls for e in eps])) if eps else None,
        }


def evaluate_episode(world, scenario, grounder: PerceptionGrounder, *, max_steps: int = 300,  # noqa: ANN001
                     on_cycle: Callable[[Observation, GroundedObservation], None] | None = None,
                     recording: Any = None) -> EpisodeGrounding:
    """Run the scripted expert over one scenario while `grounder` watches every cycle (and `recording`,
    an EpisodeRecording, receives every step)."""
    from obeyed_core.episode.runner import EpisodeRunner
    from obeyed_core.sim.expert import ScriptedExpert

    runner = EpisodeRunner(world, scenario, ScriptedExpert(), grounding=grounder, recording=recording,
                           max_steps=max_steps)
    ep: EpisodeGrounding | None = None
    min_px = 0.0
    while not runner.done:
        obs = runner.obs if runner.obs is not None else runner.start()
        step = runner.tick()
        if step.action is None:  # settling: no new grounded observation
            continue
        g = step.grounded
        assert g is not None
        if ep is None:
            target = scenario.target
            base_iou = 0.0 if target is None or g.rejected else iou(
                target_mask(g.base, g.names), gt_mask(obs.base, target))
            ep = EpisodeGrounding(scenario.protocol, scenario.seed, target, base_iou >= BASE_IOU_CORRECT,
                                  g.rejected, g.rejected == (target is None), base_iou=base_iou)
            min_px = MIN_VISIBLE_FRACTION * obs.wrist.height * obs.wrist.width
        if scenario.target is not None and not ep.rejected:
            gt = gt_mask(obs.wrist, scenario.target)
            if gt.sum() >= min_px:
                ep.wrist_ious.append(iou(target_mask(g.wrist, g.names), gt))
        ep.vlm_calls, ep.steps = g.vlm_calls, step.steps
        if on_cycle is not None:
            on_cycle(obs, g)
    if ep is None:
        raise RuntimeError("the episode produced no observation")
    return ep


def evaluate(world, scenarios, *, spec: GrounderSpec | None = None, max_steps: int = 300,  # noqa: ANN001
             progress: Callable[[EpisodeGrounding], None] | None = None) -> GroundingReport:
    """One grounder (backends built once) watches every scenario's expert rollout; `spec` says how it grounds."""
    spec = spec or GrounderSpec()
    grounder = spec.build()
    out = []
    try:
        for sc in scenarios:
            ep = evaluate_episode(world, sc, grounder, max_steps=max_steps)
            out.append(ep)
            if progress:
                progress(ep)
    finally:
        grounder.close()
    return GroundingReport(out, segmenter=spec.segmenter)
