"""The sim oracle through the real prompt and parser path, and the backend spec strings."""

from __future__ import annotations

import numpy as np
import pytest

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
