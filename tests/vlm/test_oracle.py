"""The sim oracle through the real prompt and parser path, and the backend spec strings."""

from __future__ import annotations

import numpy as np
import pytest

from obeyed_core.types import CameraFrame, Proposals, SegInfo
from obeyed_core.vlm import (
    ORACLE_LABEL,
    Message,
    SimOracleVlm,
    TextPart,
    VlmClient,
    VlmError,
    make_vlm,
    match_crossview,
    parse_instruction,
    select_base,
)
from obeyed_core.vlm.oracle import ground_truth_hints, mark_labels

IMG = np.zeros((48, 64, 3), np.uint8)
# Mark -> ground-truth name, as Proposals.labels gives them (mark = index + 1); the robot arm has no name.
BASE_LABELS: dict[int, str | None] = {
    1: None,
    2: "Ketchup Bottle",
    3: "mustard bottle",
    4: "grey bin",
    5: "ketchup bottle",  # the same object split into two proposals
    6: "spam tin",
}


def test_oracle_is_a_labelled_vlm_client() -> None:
    oracle = make_vlm("oracle")
    assert isinstance(oracle, SimOracleVlm)
    assert isinstance(oracle, VlmClient)
    assert oracle.label == ORACLE_LABEL == "sim oracle"


@pytest.mark.parametrize(
    ("instruction", "names"),
    [
        ("place the ketchup bottle in the bin", ["ketchup bottle", "grey bin"]),
        ("grasp mustard bottle and drop it into the bin", ["mustard bottle", "grey bin"]),
        ("put the left object into the bin", ["left object", "grey bin"]),
        ("sing a song", []),
    ],
)
def test_instruction_names_via_rule_parser(instruction: str, names: list[str]) -> None:
    got, raw = parse_instruction(SimOracleVlm(), instruction)
    assert got == names
    assert raw.startswith("```json\n") and raw.endswith("\n```")  # answered as a VLM would


def test_base_selection_from_labels() -> None:
    names = ["ketchup bottle", "grey bin"]
    marks, raw = select_base(SimOracleVlm(), IMG, names, range(1, 7), hints={"labels": BASE_LABELS})
    assert marks == {"ketchup bottle": [2, 5], "grey bin": [4]}
    assert raw.startswith("```json")


def test_absent_ambiguous_and_spatial_names_get_nothing() -> None:
    names = ["coffee bag", "bottle", "left object", "mustard", "bin"]
    marks, _ = select_base(SimOracleVlm(), IMG, names, range(1, 7), hints={"labels": BASE_LABELS})
    # "bottle" fits two objects; "left object" is for the grounding module; "mustard" / "bin" are unique.
    assert marks == {"coffee bag": [], "bottle": [], "left object": [], "mustard": [3], "bin": [4]}


def test_only_valid_marks_are_answered_and_string_keys_work() -> None:
    labels = {str(k): v for k, v in BASE_LABELS.items()}  # as after a JSON round trip
    marks, _ = select_base(SimOracleVlm(), IMG, ["ketchup bottle"], [1, 2, 3, 4], hints={"labels": labels})
    assert marks == {"ketchup bottle": [2]}


def test_crossview_from_wrist_labels() -> None:
    refs = [("ketchup bottle", IMG[:20, :20]), ("grey bin", IMG[:10, :30])]
    wrist_labels = {1: "grey bin", 2: None, 3: "ketchup bottle"}
    marks, raw = match_crossview(SimOracleVlm(), refs, IMG, [1, 2, 3], hints={"labels": wrist_labels})
    assert marks == {"ketchup bottle": [3], "grey bin": [1]}
    assert raw


def test_no_marks_means_no_call() -> None:
    oracle = SimOracleVlm()
    marks, raw = select_base(oracle, IMG, ["ketchup bottle"], [], hints={"labels": {}})
    assert marks == {"ketchup bottle": []} and raw == "" and oracle.calls == 0


def test_without_ground_truth_the_oracle_refuses_clearly() -> None:
    with pytest.raises(VlmError, match="sim frames"):
        select_base(SimOracleVlm(), IMG, ["ketchup bottle"], [1, 2])
    with pytest.raises(VlmError, match="hints"):
        SimOracleVlm().chat([Message("user", [TextPart("hello")])])


@pytest.mark.parametrize("spec", ["", "gpt4", "openai:", "openai:127.0.0.1:8000/v1", "hf:", "oracle2", "sim"])
def test_unknown_specs_are_rejected_with_the_accepted_forms(spec: str) -> None:
    with pytest.raises(ValueError, match="openai:URL"):
        make_vlm(spec)


# --- marks labelled from the frame's ground-truth instance image, whatever segmenter drew them ----------
GT_IDS = {0: SegInfo("background", "background"), 1: SegInfo("table", "table"),
          10: SegInfo("shoulder_link", "robot_arm"), 11: SegInfo("left_finger", "gripper"),
          20: SegInfo("grey bin", "bin"), 30: SegInfo("apple", "object"),
          31: SegInfo("mug", "object"), 32: SegInfo("mug", "object")}


def _gt_frame() -> CameraFrame:
    """48 x 64: table everywhere, apple block, mug as two links, bin, arm and gripper."""
    seg = np.ones((48, 64), np.int32)
    seg[:4] = 0
    seg[10:20, 0:10] = 30  # apple: 100 px
    seg[10:20, 20:25] = 31  # mug body: 50 px
    seg[10:20, 25:30] = 32  # mug handle (another link of the same object): 50 px
    seg[30:40, 0:20] = 20  # bin: 200 px
    seg[30:40, 40:50] = 10  # arm: 100 px
    seg[40:44, 40:50] = 11  # gripper: 40 px
    return CameraFrame(IMG, np.eye(3), np.eye(4), seg=seg, seg_ids=GT_IDS)


def _box(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((48, 64), bool)
    m[r0:r1, c0:c1] = True
    return m


def _props(*masks: np.ndarray) -> Proposals:
    n = len(masks)
    return Proposals(np.stack(masks), ["object"] * n, np.ones(n, np.float32))


def test_a_mark_is_named_after_the_object_under_most_of_its_pixels() -> None:
    frame = _gt_frame()
    masks = [
        _box(10, 20, 0, 10),  # exactly the apple
        _box(10, 20, 0, 19),  # apple 100 of 190 px (table the rest): a majority
        _box(10, 20, 20, 30),  # both mug links: one object
        _box(10, 20, 0, 20),  # apple 100 of 200 px: half is not a majority
        _box(10, 20, 5, 25),  # apple 50, table 100, mug 50: no majority
        _box(30, 44, 40, 50),  # arm + gripper
        _box(4, 10, 0, 64),  # table only
        _box(0, 4, 0, 64),  # background only
        _box(28, 40, 0, 20),  # bin 200 of 240 px
        np.zeros((48, 64), bool),  # an empty mask names nothing
    ]
    labels = mark_labels(frame, np.stack(masks))
    assert labels == ["apple", "apple", "mug", None, None, None, None, None, "grey bin", None]


def test_arm_pixels_count_against_an_object() -> None:
    frame = _gt_frame()
    frame.seg[20:30, 0:10] = 10  # the arm right below the apple
    labels = mark_labels(frame, np.stack([_box(10, 30, 0, 10), _box(10, 29, 0, 10)]))
    assert labels == [None, "apple"]  # 100 of 200 px, then 100 of 190 px


def test_hints_come_from_ground_truth_not_from_segmenter_labels() -> None:
    frame = _gt_frame()
    props = _props(_box(10, 20, 0, 10), _box(30, 40, 0, 20))
    props.labels = ["mug", "apple"]  # a detector's class names are never taken as truth
    hints = ground_truth_hints(frame, props)
    assert hints == {"labels": {1: "apple", 2: "grey bin"}}
    marks, raw = select_base(SimOracleVlm(), IMG, ["apple", "grey bin", "mug"], props.marks, hints=hints)
    assert marks == {"apple": [1], "grey bin": [2], "mug": []}
    assert raw.startswith("```json")  # a VLM-style answer, through the real parser


def test_crossview_aliases_come_from_the_selected_base_mask() -> None:
    base, wrist = _gt_frame(), _gt_frame()
    wrist_props = _props(_box(30, 40, 0, 20), _box(10, 20, 20, 30), _box(10, 20, 0, 10))
    refs = {"left object": _box(10, 20, 20, 30), "grey bin": _box(30, 40, 0, 20), "blob": _box(10, 20, 0, 20)}
    hints = ground_truth_hints(wrist, wrist_props, references=(base, refs))
    assert hints["labels"] == {1: "grey bin", 2: "mug", 3: "apple"}
    assert hints["aliases"] == {"left object": "mug", "grey bin": "grey bin"}  # "blob" has no majority
    crops = [(n, IMG[:8, :8]) for n in refs]
    marks, _ = match_crossview(SimOracleVlm(), crops, IMG, wrist_props.marks, hints=hints)
    assert marks == {"left object": [2], "grey bin": [1], "blob": []}


def test_frames_without_ground_truth_give_no_hints_and_the_oracle_refuses() -> None:
    camera = CameraFrame(IMG, np.eye(3), np.eye(4))
    props = _props(_box(10, 20, 0, 10))
    assert mark_labels(camera, props.masks) is None
    hints = ground_truth_hints(camera, props)
    assert hints == {}
    with pytest.raises(VlmError, match="sim frames"):
        select_base(SimOracleVlm(), IMG, ["apple"], props.marks, hints=hints)


def test_sim_segmenter_marks_keep_their_names() -> None:
    """The sim segmenter's masks are the ground truth, so every object mark keeps its own name."""
    from obeyed_core.segment.sim import SimSegmenter

    frame = _gt_frame()
    props = SimSegmenter(min_area=1).segment(frame)
    got = ground_truth_hints(frame, props)["labels"]
    assert got == {i + 1: (None if lab == "robot_arm" else lab) for i, lab in enumerate(props.labels)}
    assert sorted(v for v in got.values() if v) == ["apple", "grey bin", "mug"]
