"""Segmentation proposals measured against ground truth: COCO mask AP per view, recall, over- and
under-segmentation, time per frame.

Ground truth is what the training export writes for the same frame: an operator's saved correction where
one exists, else the sim's instance image grouped into the two training classes by
`annotate.store.recorded_instances(..., "ground_truth")` (the exporter's own function): every arm and
gripper link together is one `robot_arm` instance, each object and the grey bin one `object` instance,
table and background nothing; instances under 30 pixels are left out, as in the export.

AP, AP50 and AP75 come from pycocotools' COCOeval (iouType "segm", area "all", up to 100 detections per
image), scored by `Proposals.scores`: class-agnostic (categories ignored) and per class. The other figures
match proposals to ground-truth instances by mask overlap:

- recall: the fraction of ground-truth objects with a proposal at IoU >= `match_iou`;
- over-segmentation: ground-truth instances that >= 2 proposals are fragments of (a fragment lies mostly,
  >= `fragment_inside`, on the instance and has IoU >= `fragment_iou` with it), e.g. a bottle split at its lip;
- under-segmentation: proposals that cover >= `cover_fraction` of each of >= 2 ground-truth instances,
  e.g. two touching objects, or an object merged with the gripper holding it.
"""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.annotate.store import AnnotationStore, Instance, recorded_frame, recorded_instances
from obeyed_core.masks import rle_area, rle_bbox, rle_encode
from obeyed_core.record.reader import RecordedView
from obeyed_core.segment import Segmenter, make_segmenter
from obeyed_core.types import PROPOSAL_CLASSES, VIEWS, CameraFrame, Proposals, View

#: COCO category ids of the two training classes, in the exporter's order.
CATEGORY_IDS = {c: k + 1 for k, c in enumerate(PROPOSAL_CLASSES)}
#: The layers a recorded frame needs to be segmented again (rgb, depth for tabletop, seg for sim).
_LAYERS = ("rgb", "depth", "seg", "calibration", "tf", "joint_states")


@dataclass(frozen=True)
class SegEvalConfig:
    """Which frames to take and how proposals are matched to ground truth for the non-COCO figures."""

    every_n: int = 10  # every n-th step of a rollout or recording (plus every operator-corrected frame)
    views: tuple[View, ...] = VIEWS
    match_iou: float = 0.5
    fragment_iou: float = 0.1
    fragment_inside: float = 0.5
    cover_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.every_n < 1:
            raise ValueError(f"every_n must be >= 1, got {self.every_n}")
        for v in self.views:
            if v not in VIEWS:
                raise ValueError(f"unknown view {v!r}; choose from {VIEWS}")


def sim_ground_truth(frame: CameraFrame) -> list[Instance]:
    """The two-class training instances of a sim frame, exactly as the export builds them."""
    if frame.seg is None or not frame.seg_ids:
        raise ValueError("segmentation ground truth needs sim frames with seg and seg_ids")
    instances, _ = recorded_instances(RecordedView(seg=frame.seg, seg_ids=frame.seg_ids), "ground_truth")
    return instances


@dataclass
class ViewEval:
    """What one view has seen so far: COCO ground truth and detections (as RLE) and the match counts."""

    view: View
    images: list[dict[str, Any]] = field(default_factory=list)
    gt: list[dict[str, Any]] = field(default_factory=list)
    dt: list[dict[str, Any]] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    gt_objects: int = 0
    recalled_objects: int = 0
    gt_instances: int = 0
    proposals: int = 0
    over_segmented: int = 0
    under_segmented: int = 0

    def add(self, key: dict[str, Any], gt: list[Instance], props: Proposals, ms: float,
            config: SegEvalConfig) -> None:
        h, w = props.masks.shape[1:]
        image_id = len(self.images) + 1
        self.images.append({"id": image_id, "width": int(w), "height": int(h), **key})
        gt = [g for g in gt if g.mask.any()]
        for g in gt:
            if g.mask.shape != (h, w):
                raise ValueError(f"{key}: ground truth {g.mask.shape} vs proposals {(h, w)}")
            rle = rle_encode(g.mask)
            self.gt.append({"id": len(self.gt) + 1, "image_id": image_id, "category_id": CATEGORY_IDS[g.cls],
                            "segmentation": rle, "area": rle_area(rle), "bbox": rle_bbox(rle), "iscrowd": 0,
                            "object_name": g.name})
        for m, c, s in zip(props.masks, props.classes, props.scores, strict=True):
            if m.any():
                self.dt.append({"image_id": image_id, "category_id": CATEGORY_IDS[c],
                                "segmentation": rle_encode(m), "score": float(s)})
        self.ms.append(ms)
        self._count(gt, props, config)

    def _count(self, gt: list[Instance], props: Proposals, config: SegEvalConfig) -> None:
        self.gt_instances += len(gt)
        self.proposals += len(props)
        self.gt_objects += sum(g.cls == "object" for g in gt)
        if not gt or not len(props):
            return
        inter, p_area, g_area = overlaps(props.masks, np.stack([g.mask for g in gt]))
        iou = inter / np.maximum(p_area[:, None] + g_area[None, :] - inter, 1)
        is_obj = np.array([g.cls == "object" for g in gt])
        self.recalled_objects += int(((iou.max(axis=0) >= config.match_iou) & is_obj).sum())
        inside = inter / np.maximum(p_area[:, None], 1)
        fragment = (inside >= config.fragment_inside) & (iou >= config.fragment_iou)
        self.over_segmented += int((fragment.sum(axis=0) >= 2).sum())
        covers = inter / np.maximum(g_area[None, :], 1) >= config.cover_fraction
        self.under_segmented += int((covers.sum(axis=1) >= 2).sum())

    def coco(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """This view as a COCO ground-truth document and a COCO results list."""
        cats = [{"id": i, "name": c, "supercategory": c} for c, i in CATEGORY_IDS.items()]
        return {"images": self.images, "annotations": self.gt, "categories": cats}, self.dt

    def summary(self) -> dict[str, Any]:
        doc, dt = self.coco()
        out: dict[str, Any] = {"frames": len(self.images), **coco_mask_ap(doc, dt)}
        for c, cid in CATEGORY_IDS.items():
            for k, v in coco_mask_ap(doc, dt, category=cid).items():
                out[f"{k}_{c}"] = v
        out.update({
            "recall_objects_iou50": self.recalled_objects / self.gt_objects if self.gt_objects else None,
            "gt_objects": self.gt_objects, "gt_instances": self.gt_instances, "proposals": self.proposals,
            "over_segmented": self.over_segmented, "under_segmented": self.under_segmented,
            "ms_per_frame_median": float(np.median(self.ms)) if self.ms else None,
            "ms_per_frame_mean": float(np.mean(self.ms)) if self.ms else None,
        })  # fmt: skip
        return out


def overlaps(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel intersections (P x G) and areas of two stacks of masks."""
    p = pred.reshape(len(pred), -1).astype(np.float32)
    g = gt.reshape(len(gt), -1).astype(np.float32)
    return p @ g.T, p.sum(axis=1), g.sum(axis=1)


def coco_mask_ap(doc: dict[str, Any], dt: list[dict[str, Any]], category: int | None = None) -> dict[str, Any]:
    """COCOeval "segm" AP, AP50, AP75 (area all, 100 detections): class-agnostic, or of one category id.

    None where there is no ground truth to score; 0.0 when there is ground truth and no detection.
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gts = [a for a in doc["annotations"] if category is None or a["category_id"] == category]
    dts = [d for d in dt if category is None or d["category_id"] == category]
    if not gts:
        return {"ap": None, "ap50": None, "ap75": None}
    if not dts:
        return {"ap": 0.0, "ap50": 0.0, "ap75": 0.0}
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress and tables
        coco_gt = COCO()
        coco_gt.dataset = {**doc, "annotations": [dict(a) for a in doc["annotations"]]}
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes([dict(d) for d in dt])
        ev = COCOeval(coco_gt, coco_dt, iouType="segm")
        if category is None:
            ev.params.useCats = 0
        else:
            ev.params.catIds = [category]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return {k: float(ev.stats[i]) for i, k in enumerate(("ap", "ap50", "ap75"))}


@dataclass
class SegmentationReport:
    """Per-view figures of one segmenter over a set of frames; `summary()` is the command's JSON line."""

    segmenter: str
    views: dict[View, ViewEval]
    source: str  # "sim rollouts" | "recorded episodes"
    gt_sources: dict[str, int] = field(default_factory=dict)  # "correction" / "ground_truth" -> frame-views
    skipped: int = 0  # frame-views without ground truth

    def summary(self) -> dict[str, Any]:
        return {"segmenter": self.segmenter, "source": self.source, "gt_sources": dict(self.gt_sources),
                "skipped_no_ground_truth": self.skipped,
                "views": {v: ev.summary() for v, ev in self.views.items()}}


class SegmentationEval:
    """Feeds frames with their ground truth to a segmenter and keeps the per-view figures."""

    def __init__(self, segmenter: Segmenter | str, config: SegEvalConfig, source: str) -> None:
        self.spec = segmenter if isinstance(segmenter, str) else segmenter.name
        self.segmenter = make_segmenter(segmenter) if isinstance(segmenter, str) else segmenter
        self.config = config
        self.report = SegmentationReport(self.spec, {v: ViewEval(v) for v in config.views}, source)

    def add(self, view: View, frame: CameraFrame, q: np.ndarray | None, gt: list[Instance], gt_source: str,
            key: dict[str, Any]) -> None:
        t = time.perf_counter()
        props = self.segmenter.segment(frame, q)
        ms = (time.perf_counter() - t) * 1e3
        self.report.views[view].add(key, gt, props, ms, self.config)
        self.report.gt_sources[gt_source] = self.report.gt_sources.get(gt_source, 0) + 1


def evaluate_rollouts(world, scenarios: Iterable, segmenter: Segmenter | str = "sim",  # noqa: ANN001
                      config: SegEvalConfig = SegEvalConfig(), *, max_steps: int = 300,
                      progress: Callable[[int], None] | None = None) -> SegmentationReport:
    """Every `config.every_n`-th step of scripted-expert rollouts of `scenarios`, ground truth from the sim.

    `progress` is called with the number of frames (steps) evaluated after each one.
    """
    from obeyed_core.episode.runner import EpisodeRunner
    from obeyed_core.sim.expert import ScriptedExpert

    ev = SegmentationEval(segmenter, config, "sim rollouts")
    done = 0
    for sc in scenarios:
        runner = EpisodeRunner(world, sc, ScriptedExpert(), max_steps=max_steps)
        obs, i = runner.start(), 0
        while not runner.done:
            if runner.stage == "acting" and i % config.every_n == 0:
                for v in config.views:
                    frame = obs.frame(v)
                    key = {"scenario": sc.protocol, "seed": sc.seed, "step": i, "view": v}
                    ev.add(v, frame, obs.q, sim_ground_truth(frame), "ground_truth", key)
                done += 1
                if progress is not None:
                    progress(done)
            step = runner.tick()
            obs, i = step.obs, step.steps
    return ev.report


def evaluate_recorded(episodes_dir: str | Path, segmenter: Segmenter | str = "sim",
                      config: SegEvalConfig = SegEvalConfig(), *,
                      progress: Callable[[int, int], None] | None = None) -> SegmentationReport:
    """Recorded episodes: an operator's saved correction is the ground truth where one exists, else the
    recorded sim segmentation; frames with neither are counted as skipped. Every `every_n`-th frame is
    taken, and every frame an operator saved (as the export does). `progress(done, total)` per frame."""
    from obeyed_core.record.catalog import list_episodes
    from obeyed_core.record.reader import EpisodeReader

    rows = [s for s in list_episodes(episodes_dir) if s.status != "corrupt" and s.frames > 0]
    if not rows:
        raise ValueError(f"no readable episode in {episodes_dir}: record some with `obeyed sim demo --record`")
    ev = SegmentationEval(segmenter, config, "recorded episodes")
    total, done = sum(s.frames for s in rows), 0
    for s in sorted(rows, key=lambda r: r.name):
        with EpisodeReader(s.path) as reader:
            store = AnnotationStore(reader.path)
            saved = {v: {i for i, st in store.frames(v).items() if st.source != "propagated"}
                     for v in config.views}
            for i in range(len(reader)):
                views = [v for v in config.views if i % config.every_n == 0 or i in saved[v]]
                if views:
                    _recorded_frame(ev, reader, store, s.name, i, views, saved)
                done += 1
                if progress is not None:
                    progress(done, total)
    return ev.report


def _recorded_frame(ev: SegmentationEval, reader, store: AnnotationStore, name: str, i: int,  # noqa: ANN001
                    views: list[View], saved: dict[View, set[int]]) -> None:
    fr = reader.frame(i, include=_LAYERS)
    filled = None
    for v in views:
        rv = fr.view(v)
        if rv.seg is not None and not rv.seg_ids:  # the id map can be shadowed; the metadata keeps it
            filled = filled or recorded_frame(reader, i)
            rv.seg_ids = filled.view(v).seg_ids
        record = store.load(v, i) if i in saved[v] else None
        if record is not None:
            gt, src = record.instances, "correction"
        else:
            gt, src = recorded_instances(RecordedView(seg=rv.seg, seg_ids=rv.seg_ids), "ground_truth")
        if src == "none":
            ev.report.skipped += 1
            continue
        ev.add(v, rv.camera_frame(fr.stamp), fr.q, gt, src, {"episode": name, "frame": i, "view": v})
