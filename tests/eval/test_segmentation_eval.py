"""`eval segmentation` without SAPIEN: the matching figures on hand-made masks, recorded episodes with an
operator's correction as ground truth, and pycocotools' own COCOeval on a `export seg --format coco` of the
same frames agreeing with the reported AP."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from obeyed_core import cli
from obeyed_core.annotate.store import AnnotationStore, Instance
from obeyed_core.eval.segmentation import SegEvalConfig, ViewEval, evaluate_recorded, sim_ground_truth
from obeyed_core.export import export_seg
from obeyed_core.record import EpisodeRecorder
from obeyed_core.segment.sim import SimSegmenter
from obeyed_core.types import CameraFrame, Observation, Proposals, SegInfo

H, W = 60, 80
K = np.array([[80.0, 0, W / 2], [0, 80.0, H / 2], [0, 0, 1]])
GT_IDS = {0: SegInfo("background", "background"), 1: SegInfo("table", "table"),
          10: SegInfo("shoulder_link", "robot_arm"), 11: SegInfo("left_finger", "gripper"),
          20: SegInfo("grey bin", "bin"), 30: SegInfo("apple", "object"),
          31: SegInfo("mug", "object"), 32: SegInfo("mug", "object")}


def gt_seg(f: int) -> np.ndarray:
    seg = np.ones((H, W), np.int32)
    seg[:5] = 0
    seg[10:25, 5 + f : 20 + f] = 30  # apple
    seg[10:25, 30:40] = 31  # mug body and handle: two links, one object
    seg[15:20, 40:44] = 32
    seg[35:55, 5:30] = 20  # the grey bin
    seg[40:60, 55:70] = 10  # arm
    seg[36:40, 58:67] = 11  # gripper
    return seg


def box(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


def frame(f: int, view: str = "base") -> CameraFrame:
    rgb = np.full((H, W, 3), 90, np.uint8)
    rgb[gt_seg(f) >= 10] = 200
    return CameraFrame(rgb, K, np.eye(4), depth=np.full((H, W), 1.0, np.float32), seg=gt_seg(f), seg_ids=GT_IDS)


def props(masks: list[np.ndarray], classes: list[str], scores: list[float] | None = None) -> Proposals:
    s = np.asarray(scores if scores is not None else [1.0] * len(masks), np.float32)
    return Proposals(np.stack(masks), list(classes), s)


# --- ground truth and the matching figures ------------------------------------------------------------
def test_ground_truth_is_the_exporters_two_class_grouping() -> None:
    gt = sim_ground_truth(frame(0))
    assert [(g.cls, g.name) for g in gt] == [("object", "apple"), ("object", "grey bin"), ("object", "mug"),
                                             ("robot_arm", "robot_arm")]
    seg = gt_seg(0)
    assert np.array_equal(gt[2].mask, np.isin(seg, [31, 32]))  # both mug links in one instance
    assert np.array_equal(gt[3].mask, np.isin(seg, [10, 11]))  # arm + gripper in one instance
    with pytest.raises(ValueError, match="sim frames"):
        sim_ground_truth(CameraFrame(frame(0).rgb, K, np.eye(4)))


def test_perfect_proposals_score_one() -> None:
    ev = ViewEval("base")
    for f in range(3):
        fr = frame(f)
        ev.add({"frame": f}, sim_ground_truth(fr), SimSegmenter().segment(fr), 1.0, SegEvalConfig())
    s = ev.summary()
    assert s["ap"] == s["ap50"] == s["ap75"] == s["ap_object"] == s["ap_robot_arm"] == 1.0
    assert s["recall_objects_iou50"] == 1.0 and s["gt_objects"] == 9
    assert s["over_segmented"] == 0 and s["under_segmented"] == 0 and s["frames"] == 3


def test_split_merged_and_missed_objects_are_counted() -> None:
    fr = frame(0)
    gt = sim_ground_truth(fr)
    apple_top, apple_bottom = box(10, 18, 5, 20), box(18, 25, 5, 20)  # the apple split in two
    mug_and_bin = np.isin(fr.seg, [31, 32, 20])  # one proposal over two objects
    arm = np.isin(fr.seg, [10, 11])
    p = props([apple_top, apple_bottom, mug_and_bin, arm], ["object", "object", "object", "robot_arm"],
              [0.9, 0.8, 0.7, 0.95])
    ev = ViewEval("base")
    ev.add({"frame": 0}, gt, p, 2.0, SegEvalConfig())
    s = ev.summary()
    # apple: best IoU 8/15 = 0.53 -> recalled; bin: 500 of 670 px = 0.75 -> recalled; mug: 170 / 670 missed.
    assert s["recall_objects_iou50"] == pytest.approx(2 / 3)
    assert s["over_segmented"] == 1 and s["under_segmented"] == 1
    assert s["ap_robot_arm"] == pytest.approx(1.0) and 0.0 < s["ap_object"] < 1.0 and s["ap"] < 1.0
    assert s["ms_per_frame_median"] == 2.0


def test_no_proposals_is_zero_and_no_ground_truth_is_none() -> None:
    ev = ViewEval("wrist")
    ev.add({"frame": 0}, sim_ground_truth(frame(0)), Proposals.empty(H, W), 1.0, SegEvalConfig())
    s = ev.summary()
    assert s["ap"] == 0.0 and s["recall_objects_iou50"] == 0.0
    empty = ViewEval("wrist")
    empty.add({"frame": 0}, [], props([box(0, 5, 0, 5)], ["object"]), 1.0, SegEvalConfig())
    assert empty.summary()["ap"] is None and empty.summary()["recall_objects_iou50"] is None


# --- recorded episodes, corrections and pycocotools' own figures ---------------------------------------
def record(path: Path, frames: int) -> Path:
    """A sim-like episode: rgb, depth and ground-truth segmentation, no proposals."""
    with EpisodeRecorder(path, {"scenario": "test-gt", "seed": 1}) as rec:
        for f in range(frames):
            rec.add_step(0.1 * f, Observation(frame(f), frame(f, "wrist"), q=np.zeros(7)))
        rec.finish({"success": True})
    return path


CORRECTION = [Instance(1, "object", "apple", box(10, 25, 5, 24)), Instance(2, "robot_arm", "robot_arm",
                                                                              np.isin(gt_seg(3), [10, 11]))]


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("episodes")
    record(d / "ep_a.mcap", 5)
    record(d / "ep_b.mcap", 3)
    # An operator's save on a frame the every-n sampling would skip: it is taken, and is the ground truth.
    AnnotationStore(d / "ep_a.mcap").save("base", 3, CORRECTION, base_revision=0, width=W, height=H)
    return d


class NoisySim:
    """Ground truth, each mask shifted one pixel and scored at random, plus a false positive: AP < 1."""

    name = "noisy-sim"

    def __init__(self) -> None:
        self.rng = np.random.default_rng(7)

    def segment(self, fr: CameraFrame, q: np.ndarray | None = None) -> Proposals:
        p = SimSegmenter().segment(fr)
        masks = [np.roll(m, 1 + k % 3, axis=1) for k, m in enumerate(p.masks)] + [box(0, 8, 60, 80)]
        return props(masks, [*p.classes, "object"], list(self.rng.random(len(masks))))


def test_recorded_sim_segmenter_scores_one_except_where_corrected(episodes: Path) -> None:
    config = SegEvalConfig(every_n=2)
    report = evaluate_recorded(episodes, "sim", config)
    s = report.summary()
    assert s["gt_sources"] == {"ground_truth": 10, "correction": 1}  # frames 0, 2, 4 and 0, 2 per view + 1
    assert s["views"]["wrist"]["ap"] == 1.0 and s["views"]["wrist"]["frames"] == 5
    base = s["views"]["base"]
    assert base["frames"] == 6 and base["ap"] < 1.0  # ep_a frame 3's correction differs from the sim's truth


def _cocoeval(gt_file: Path, view: str, results_file: Path, **params: object) -> list[float]:
    """pycocotools on the export's annotations and a results file, restricted to one view's images."""
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(gt_file))
        res = gt.loadRes(str(results_file))
        ev = COCOeval(gt, res, iouType="segm")
        ev.params.imgIds = [i for i, im in gt.imgs.items() if im["view"] == view]
        for k, v in params.items():
            setattr(ev.params, k, v)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return [float(x) for x in ev.stats[:3]]


def test_pycocotools_on_an_export_of_the_same_frames_agrees(episodes: Path, tmp_path: Path) -> None:
    config = SegEvalConfig(every_n=2)
    report = evaluate_recorded(episodes, NoisySim(), config)
    export = export_seg(episodes, tmp_path / "coco", fmt="coco", val_fraction=0.0, every_n=2, progress=False)
    gt_file = tmp_path / "coco" / "annotations" / "instances_train.json"
    exported = json.loads(gt_file.read_text())
    image_of = {(im["episode"], im["frame"], im["view"]): im["id"] for im in exported["images"]}
    assert len(image_of) == sum(len(ev.images) for ev in report.views.values()) == 11
    assert export.corrected_images == 1
    s = report.summary()
    for view, ev in report.views.items():
        _, dt = ev.coco()
        ours = {im["id"]: image_of[(im["episode"], im["frame"], im["view"])] for im in ev.images}
        results_file = tmp_path / f"{view}_results.json"  # the predictions as a COCO results file
        results_file.write_text(json.dumps([{**d, "image_id": ours[d["image_id"]]} for d in dt]))
        agnostic = _cocoeval(gt_file, view, results_file, useCats=0)
        got = s["views"][view]
        assert [got["ap"], got["ap50"], got["ap75"]] == pytest.approx(agnostic, abs=1e-9)
        assert 0.0 < got["ap"] < 1.0
        for cid, cls in ((1, "robot_arm"), (2, "object")):
            per_class = _cocoeval(gt_file, view, results_file, catIds=[cid])
            assert [got[f"ap_{cls}"], got[f"ap50_{cls}"], got[f"ap75_{cls}"]] == pytest.approx(per_class, abs=1e-9)


def test_command_on_recorded_episodes(episodes: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert cli.main(["eval", "segmentation", "--segmenter", "sim", "--episodes-dir", str(episodes),
                     "--every-n", "2", "--views", "wrist", "--coco-out", str(tmp_path / "c")]) == 0
    captured = capsys.readouterr()
    res = json.loads(captured.out.strip().splitlines()[-1])
    assert res["segmenter"] == "sim" and list(res["views"]) == ["wrist"]
    assert res["views"]["wrist"]["ap"] == 1.0
    assert "AP50" in captured.err  # the table goes to stderr
    assert json.loads(Path(res["coco_out"]["wrist"]["results"]).read_text())


@pytest.mark.parametrize(("argv", "message"), [
    ([], "either --scenario"),
    (["--scenario", "distractors", "--episodes-dir", "x"], "either --scenario"),
    (["--episodes-dir", "/nonexistent/eps"], "no such folder"),
    (["--episodes-dir", ".", "--every-n", "0"], "--every-n"),
    (["--episodes-dir", ".", "--segmenter", "magic"], "unknown segmenter"),
])
def test_bad_command_lines_are_one_line(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert cli.main(["eval", "segmentation", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
