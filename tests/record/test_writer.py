"""EpisodeRecorder: Foxglove's exact schema names and fields, images that decode, depth in millimetres,
frame counts that agree, atomic naming. Files are read back with the plain `mcap` reader, as Foxglove or
a reviewer would, not with our EpisodeReader."""

from __future__ import annotations

import base64
import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from obeyed_core.record import EpisodeRecorder
from obeyed_core.record import foxglove as fg
from obeyed_core.record.writer import GROUNDING_TOPICS, part_path
from obeyed_core.types import (
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    SegInfo,
    Selection,
    Timings,
)

H, W = 96, 128
SEG_IDS = {1: SegInfo("table", "table"), 7: SegInfo("coke_can", "object"), 9: SegInfo("bin", "bin")}


def _pose(i: int, dx: float) -> np.ndarray:
    a = 0.1 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = (dx, -0.5, 0.6 + 0.01 * i)
    return T


def synthetic_camera(i: int, dx: float) -> CameraFrame:
    rng = np.random.default_rng(i)
    yy, xx = np.mgrid[0:H, 0:W]
    rgb = np.stack([(2 * xx + 5 * i) % 256, (3 * yy) % 256, (xx + yy + 9 * i) % 256], -1).astype(np.uint8)
    depth = (0.8 + 0.003 * yy + 0.001 * xx + rng.uniform(0, 0.002, (H, W))).astype(np.float32)
    seg = np.ones((H, W), np.int32)
    x0 = 20 + i % 10
    seg[30:60, x0 : x0 + 25] = 7
    seg[50:80, 80:120] = 9
    depth[seg == 7] -= 0.1
    depth[:3, :5] = 0.0  # no return
    depth[3, 0] = np.nan  # no return either
    return CameraFrame(rgb=rgb, K=np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]]),
                       T_world_cam=_pose(i, dx), depth=depth, seg=seg, seg_ids=dict(SEG_IDS), stamp=0.1 * i)


def synthetic_grounded_view(cam: CameraFrame) -> GroundedView:
    assert cam.seg is not None and cam.depth is not None
    can, bin_ = cam.seg == 7, cam.seg == 9
    arm = np.zeros_like(can)
    arm[25:45, 35:70] = True  # overlaps the can: masks need not be disjoint
    proposals = Proposals(np.stack([can, bin_, arm]), ["object", "object", "robot_arm"],
                          np.array([0.9, 0.8, 0.7], np.float32), ["coke_can", "bin", None])
    selection = Selection({"coke can": [1], "bin": [2]}, "sim oracle", {"coke can": 0.95}, raw='{"coke can": [1]}')
    keep = can | bin_ | arm
    image = (cam.rgb * keep[..., None]).astype(np.uint8)
    return GroundedView(image=image, policy_image=np.zeros((224, 224, 3), np.uint8), mask=can | bin_,
                        keep_mask=keep, proposals=proposals, selection=selection, depth=cam.depth)


def synthetic_step(i: int) -> tuple[Observation, GroundedObservation]:
    base, wrist = synthetic_camera(i, 0.0), synthetic_camera(i + 100, 0.3)
    q = np.r_[np.sin(0.1 * i + np.arange(6)), float(i % 2)]
    obs = Observation(base, wrist, q=q, instruction="put the coke can in the bin", stamp=0.1 * i)
    g = GroundedObservation(synthetic_grounded_view(base), synthetic_grounded_view(wrist), ["coke can", "bin"],
                            regrounded=i == 0, vlm_calls=1, vlm_label="sim oracle",
                            timings=Timings({"segment": 2.5, "vlm": 10.0}), q=q, instruction=obs.instruction)
    return obs, g


META = {"scenario": "distractors", "protocol": "distractors", "seed": 3, "k": 4, "background": "tablecloth",
        "instruction": "put the coke can in the bin", "target": "coke_can", "policy": "expert", "vlm": "sim oracle"}


def write_episode(path: Path, n: int = 6, *, grounded_every: int = 1) -> Path:
    with EpisodeRecorder(path, META) as rec:
        for i in range(n):
            obs, g = synthetic_step(i)
            rec.add_step(0.1 * i, obs, g if i % grounded_every == 0 else None, np.r_[obs.q[:6] + 0.01, 1.0],
                         T_world_tcp=_pose(i, 0.2))
        rec.finish({"success": True, "abstained": False, "reason": ""})
    return path


def _read_all(path: Path) -> tuple[Any, list[tuple[str, str, int, dict[str, Any]]]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, s.name, m.log_time, json.loads(m.data)) for s, ch, m in reader.iter_messages()]
        metadata = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
    return (summary, metadata), msgs


EXPECTED_SCHEMAS = {
    "/base/rgb": "foxglove.CompressedImage", "/wrist/rgb": "foxglove.CompressedImage",
    "/base/depth": "foxglove.RawImage", "/wrist/depth": "foxglove.RawImage",
    "/base/seg": "foxglove.RawImage", "/wrist/seg": "foxglove.RawImage",
    "/base/grounded": "foxglove.CompressedImage", "/wrist/grounded": "foxglove.CompressedImage",
    "/base/marks": "foxglove.ImageAnnotations", "/wrist/marks": "foxglove.ImageAnnotations",
    "/base/calibration": "foxglove.CameraCalibration", "/wrist/calibration": "foxglove.CameraCalibration",
    "/base/proposals": "obeyed.Proposals", "/wrist/proposals": "obeyed.Proposals",
    "/tf": "foxglove.FrameTransforms", "/grounding": "obeyed.Grounding", "/joint_states": "obeyed.JointState",
    "/action": "obeyed.Action", "/instruction": "obeyed.Instruction",
    "/segmentation_info": "obeyed.SegmentationInfo",
}  # fmt: skip


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_episode(tmp_path_factory.mktemp("rec") / "ep.mcap")


def test_channels_carry_foxglove_exact_schema_names_and_text(episode: Path) -> None:
    (summary, _), _ = _read_all(episode)
    topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert topics == EXPECTED_SCHEMAS
    for ch in summary.channels.values():
        s = summary.schemas[ch.schema_id]
        assert (ch.message_encoding, s.encoding) == ("json", "jsonschema")
        assert json.loads(s.data)["title"] == s.name
        if s.name.startswith("foxglove."):
            # Byte-identical to the embedded copy of github.com/foxglove/schemas (schemas/jsonschema/).
            short = s.name.split(".", 1)[1]
            shipped = Path(fg.__file__).with_name("schemas") / f"{short}.json"
            assert s.data == shipped.read_bytes()
            assert json.loads(s.data)["$comment"] == "Generated by https://github.com/foxglove/schemas"


def test_every_message_has_exactly_the_schema_fields(episode: Path) -> None:
    _, msgs = _read_all(episode)
    assert msgs
    for topic, name, _, msg in msgs:
        assert fg.validate(msg, fg.schema(name)) == [], topic
    rgb = next(m for t, _, _, m in msgs if t == "/base/rgb")
    assert set(rgb) == {"timestamp", "frame_id", "data", "format"} and rgb["format"] == "jpeg"
    depth = next(m for t, _, _, m in msgs if t == "/base/depth")
    assert (depth["encoding"], depth["width"], depth["height"], depth["step"]) == ("16UC1", W, H, 2 * W)
    cal = next(m for t, _, _, m in msgs if t == "/wrist/calibration")
    assert cal["frame_id"] == "wrist_camera" and len(cal["K"]) == 9 and len(cal["P"]) == 12
    tf = next(m for t, _, _, m in msgs if t == "/tf")
    assert [x["child_frame_id"] for x in tf["transforms"]] == ["base_camera", "wrist_camera", "tcp"]


def test_validator_is_not_vacuous() -> None:
    sch = fg.schema(fg.RAW_IMAGE)
    good = fg.raw_image(5, "base_camera", np.zeros((2, 3), np.uint16), "16UC1")
    assert fg.validate(good, sch) == []
    assert fg.validate({**good, "widht": 3}, sch)  # misspelt field
    assert fg.validate({**good, "width": "3"}, sch)  # wrong type
    assert fg.validate({**good, "timestamp": {"sec": 0, "nsec": 10**9}}, sch)  # nsec out of range
    assert fg.validate({**good, "data": "not base64!"}, sch)
    ann = fg.schema(fg.IMAGE_ANNOTATIONS)
    assert fg.validate({"points": [{"type": 7}]}, ann)  # not a PointsAnnotationType


def test_images_decode_and_depth_round_trips_in_millimetres(episode: Path) -> None:
    _, msgs = _read_all(episode)
    by_topic: dict[str, list[dict[str, Any]]] = {}
    for topic, _, _, msg in msgs:
        by_topic.setdefault(topic, []).append(msg)
    for i, (b_rgb, b_depth, b_seg) in enumerate(zip(by_topic["/base/rgb"], by_topic["/base/depth"],
                                                    by_topic["/base/seg"], strict=True)):
        cam = synthetic_camera(i, 0.0)
        bgr = cv2.imdecode(np.frombuffer(base64.b64decode(b_rgb["data"]), np.uint8), cv2.IMREAD_COLOR)
        assert bgr.shape == (H, W, 3)
        assert np.abs(bgr[..., ::-1].astype(int) - cam.rgb).mean() < 4  # JPEG quality 90
        mm = np.frombuffer(base64.b64decode(b_depth["data"]), "<u2").reshape(H, W)
        valid = np.isfinite(cam.depth) & (cam.depth > 0)
        assert np.all(mm[~valid] == 0)
        assert np.abs(mm[valid] / 1000.0 - cam.depth[valid]).max() <= 0.0005 + 1e-6  # within 1 mm
        seg = np.frombuffer(base64.b64decode(b_seg["data"]), "<u2").reshape(H, W)
        assert np.array_equal(seg, cam.seg)
    for view in ("base", "wrist"):
        g = cv2.imdecode(np.frombuffer(base64.b64decode(by_topic[f"/{view}/grounded"][0]["data"]), np.uint8),
                         cv2.IMREAD_COLOR)
        ref = synthetic_grounded_view(synthetic_camera(0 if view == "base" else 100, 0.0)).image
        assert np.array_equal(g[..., ::-1], ref)  # PNG: exactly what the policy saw


def test_frame_counts_agree_across_per_step_channels(tmp_path: Path) -> None:
    path = write_episode(tmp_path / "ep.mcap", n=7, grounded_every=2)
    (summary, _), _ = _read_all(path)
    counts = {ch.topic: summary.statistics.channel_message_counts[cid] for cid, ch in summary.channels.items()}
    per_step = {t: c for t, c in counts.items() if t not in GROUNDING_TOPICS and t != "/segmentation_info"}
    assert set(per_step.values()) == {7}
    assert {counts[t] for t in GROUNDING_TOPICS} == {4}  # steps 0, 2, 4, 6
    assert counts["/segmentation_info"] == 1  # the id map never changed


def test_metadata_episode_and_outcome(episode: Path) -> None:
    (_, metadata), _ = _read_all(episode)
    ep = metadata["episode"]
    assert ep["scenario"] == "distractors" and ep["k"] == "4"  # readable strings in Foxglove
    assert {k: v for k, v in json.loads(ep["json"]).items() if k in META} == META  # exact types
    out = json.loads(metadata["outcome"]["json"])
    assert out == {"steps": 6, "success": True, "abstained": False, "reason": ""}
    seg = json.loads(metadata["segmentation"]["json"])
    assert seg["base"] == [{"id": 1, "name": "table", "kind": "table"}, {"id": 7, "name": "coke_can",
                           "kind": "object"}, {"id": 9, "name": "bin", "kind": "bin"}]


def test_marks_number_every_proposal_and_highlight_the_selection(episode: Path) -> None:
    _, msgs = _read_all(episode)
    marks = next(m for t, _, _, m in msgs if t == "/base/marks")
    assert [t["text"] for t in marks["texts"]] == ["1: coke can", "2: bin", "3"]
    sel = fg.SELECTED_RGBA
    colors = [(p["outline_color"]["r"], p["outline_color"]["g"], p["outline_color"]["b"]) for p in marks["points"]]
    assert colors[0] == pytest.approx(sel[:3]) and colors[1] == pytest.approx(sel[:3])
    assert colors[2] != pytest.approx(sel[:3])
    for p in marks["points"]:
        xy = np.array([(q["x"], q["y"]) for q in p["points"]])
        assert p["type"] == 2 and len(xy) >= 3
        assert (xy >= 0).all() and (xy[:, 0] <= W).all() and (xy[:, 1] <= H).all()


def test_overlapping_proposal_masks_survive_losslessly() -> None:
    rng = np.random.default_rng(0)
    masks = rng.random((5, 20, 30)) > 0.6  # heavy overlaps
    layers = fg.encode_label_layers(masks)
    assert len(layers) > 1
    assert np.array_equal(fg.decode_label_layers(layers, 5, 20, 30), masks)
    p = Proposals(masks, ["object"] * 5, np.arange(5, dtype=np.float32), ["a", None, "c", None, "e"])
    back = fg.proposals_from_message(json.loads(fg.to_json_bytes(fg.proposals_message(1, "x", p))))
    assert np.array_equal(back.masks, masks) and back.labels == p.labels and back.classes == p.classes


def test_quaternions_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R *= np.sign(np.linalg.det(R))
        x, y, z, w = fg.quaternion_xyzw(R)
        assert np.allclose(fg.quaternion_to_matrix(x, y, z, w), R, atol=1e-9)
    assert np.allclose(fg.quaternion_to_matrix(*fg.quaternion_xyzw(np.diag([1.0, -1.0, -1.0]))),
                       np.diag([1.0, -1.0, -1.0]))


def test_part_file_until_finish_then_atomic_rename(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    rec = EpisodeRecorder(path, META)
    obs, g = synthetic_step(0)
    rec.add_step(0.0, obs, g)
    assert part_path(path).exists() and not path.exists()
    assert rec.finish({"success": False, "abstained": True, "reason": "absent"}) == path
    assert path.exists() and not part_path(path).exists()
    with pytest.raises(FileExistsError):
        EpisodeRecorder(path, META)
    part_path(tmp_path / "other.mcap").write_bytes(b"left by a crash")
    with pytest.raises(FileExistsError, match="recover"):
        EpisodeRecorder(tmp_path / "other.mcap", META)
    with pytest.raises(ValueError):
        EpisodeRecorder(tmp_path / "ep.bag", META)
    with pytest.raises(TypeError):
        EpisodeRecorder(tmp_path / "third.mcap", {"seed": object()})
    assert not (tmp_path / "third.mcap.part").exists()


def test_context_manager_keeps_the_frames_of_a_failed_episode(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    with pytest.raises(RuntimeError, match="boom"), EpisodeRecorder(path, META) as rec:
        for i in range(3):
            rec.add_step(0.1 * i, *synthetic_step(i))
        raise RuntimeError("boom")
    (_, metadata), msgs = _read_all(path)
    assert sum(t == "/joint_states" for t, *_ in msgs) == 3
    assert json.loads(metadata["outcome"]["json"])["reason"] == "error: RuntimeError: boom"


def test_bad_steps_are_refused(tmp_path: Path) -> None:
    with EpisodeRecorder(tmp_path / "ep.mcap", META) as rec:
        obs, g = synthetic_step(0)
        rec.add_step(0.5, obs, g)
        with pytest.raises(ValueError, match="after the previous"):
            rec.add_step(0.5, obs, g)
        with pytest.raises(ValueError, match="1-D"):
            rec.add_step(0.6, obs, g, np.zeros((2, 7)))
        rec.finish({"success": True})
    with pytest.raises(RuntimeError):
        rec.add_step(1.0, obs, g)


def test_depth_to_mm_edges() -> None:
    d = np.array([0.0, np.nan, np.inf, -1.0, 0.0004, 0.0006, 1.2344, 65.535, 70.0], np.float32)
    assert fg.depth_to_mm(d).tolist() == [0, 0, 0, 0, 0, 1, 1234, 65535, 0]
    with pytest.raises(ValueError):
        fg.seg_to_u16(np.array([-1, 3]))


def test_background_mode_writes_the_same_episode(tmp_path: Path) -> None:
    from obeyed_core.record import EpisodeReader

    steps = [synthetic_step(i) for i in range(5)]
    paths = []
    for background in (False, True):
        path = tmp_path / f"bg{int(background)}.mcap"
        with EpisodeRecorder(path, META, background=background, queue_size=2) as rec:
            for i, (obs, g) in enumerate(steps):
                rec.add_step(0.1 * i, obs, g, obs.q)
            rec.finish({"success": True})
        paths.append(path)
    with EpisodeReader(paths[0]) as a, EpisodeReader(paths[1]) as b:
        assert a.counts == b.counts and len(a) == 5 and b.outcome == a.outcome
        for i in range(5):
            fa, fb = a.frame(i), b.frame(i)
            assert np.array_equal(fa.base.rgb, fb.base.rgb) and np.array_equal(fa.wrist.depth, fb.wrist.depth)
            assert np.array_equal(fa.base.proposals.masks, fb.base.proposals.masks)
            assert np.allclose(fa.q, fb.q) and fa.grounding == fb.grounding


def test_background_failure_is_raised_and_earlier_frames_kept(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    rec = EpisodeRecorder(path, META, background=True)
    for i in range(3):
        rec.add_step(0.1 * i, *synthetic_step(i))
    obs, g = synthetic_step(3)
    obs.base.seg = np.full((H, W), -1, np.int32)  # not representable as 16UC1: fails in the worker
    rec.add_step(0.3, obs, g)
    deadline, i = time.monotonic() + 20, 4
    with pytest.raises(RuntimeError, match="background") as info:
        while time.monotonic() < deadline:  # raised by the first call after the worker failed
            rec.add_step(0.1 * i, *synthetic_step(i % 4))
            i += 1
            time.sleep(0.01)
    assert isinstance(info.value.__cause__, ValueError)
    with pytest.raises(RuntimeError, match="background"):
        rec.finish({"success": False})
    (_, metadata), msgs = _read_all(path)
    assert sum(t == "/joint_states" for t, *_ in msgs) == 3
