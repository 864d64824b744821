"""The status panel and /api/status say what the grounding module did, with the backend named as shown to users."""

from __future__ import annotations

import html
import json

import numpy as np

from app.status import CHIP_COLORS, MESSAGE_TTL_S, LiveStatus
from obeyed_core.types import GroundedObservation, GroundedView, Proposals, Selection, Timings


def _grounded(*, rejected: bool, regrounded: bool) -> GroundedObservation:
    props = Proposals(np.zeros((2, 4, 4), bool), ["object", "object"], np.ones(2, np.float32))

    def view(marks: dict[str, list[int]]) -> GroundedView:
        z = np.zeros((4, 4, 3), np.uint8)
        return GroundedView(image=z, policy_image=np.zeros((224, 224, 3), np.uint8), mask=np.zeros((4, 4), bool),
                            keep_mask=np.zeros((4, 4), bool), proposals=props,
                            selection=Selection(marks, source="sim oracle"))

    return GroundedObservation(
        base=view({"ketchup bottle": [1], "grey bin": [2]}), wrist=view({"ketchup bottle": [], "grey bin": [1]}),
        names=["ketchup bottle", "grey bin"], rejected=rejected,
        reason="'ketchup bottle' is not in the base view" if rejected else "", regrounded=regrounded, vlm_calls=3,
        vlm_label="sim oracle", timings=Timings({"segment": 3.25, "ground": 1.5}),
        instruction="place the ketchup bottle in the bin")


def test_markdown_names_backend_gate_calls_stages_and_selection() -> None:
    st = LiveStatus(policy="scripted expert", phase="approach", step=12, episode_step=4,
                    scenario={"protocol": "distractors", "k": 4, "background": "none", "seed": 7})
    st.update_from(_grounded(rejected=False, regrounded=True))
    md = st.to_markdown()
    assert "place the ketchup bottle in the bin" in md
    assert "VLM: sim oracle" in md
    assert "fired: re-grounded this cycle" in md
    assert "VLM calls: 3" in md
    assert "segment 3.2" in md and "ground 1.5" in md and "total 4.8" in md
    assert "base marks: ketchup bottle: [1]; grey bin: [2]" in md
    assert "wrist marks: ketchup bottle: none; grey bin: [1]" in md
    assert ">Not rejected<" in md and "Rejected:" not in md
    assert "distractors k=4 bg=none seed=7" in md and "approach" in md


def test_chips_colour_mode_policy_gate_per_view_and_rejection() -> None:
    st = LiveStatus(mode="running", policy="scripted expert")
    g = _grounded(rejected=True, regrounded=False)
    g.gate_state = {"base": "tracked", "wrist": "lost"}
    st.update_from(g)
    chips = st.chips()
    for text, kind in [("Mode: running", "busy"), ("Policy: scripted expert", "ok"), ("Gate base: tracked", "ok"),
                       ("Gate wrist: lost", "warn"), ("Rejected", "bad")]:
        assert f"background:{CHIP_COLORS[kind]};" in chips.split(f">{text}<")[0].rsplit("<span", 1)[1], text
    assert "Rejected: 'ketchup bottle' is not in the base view" in st.to_markdown()


def test_an_object_not_on_the_table_is_named_not_dashed() -> None:
    """"put the banana in the bin" with no banana: the VLM names it but selects no mark for it."""
    g = _grounded(rejected=True, regrounded=True)
    g.names = ["banana", "grey bin"]
    g.base.selection.marks = {"banana": [], "grey bin": [2]}
    st = LiveStatus()
    st.update_from(g)
    md = st.to_markdown()
    assert st.missing == ["banana"] and "not on the table: banana" in md
    assert "Task objects: -" not in md


def test_an_instruction_naming_nothing_on_the_table_says_so() -> None:
    """"give me the banana": the VLM names no object at all; the panel says which instruction failed."""
    g = _grounded(rejected=True, regrounded=True)
    g.names, g.instruction = [], "give me the banana"
    g.base.selection.marks = {}
    st = LiveStatus()
    st.update_from(g)
    md = html.unescape(st.to_markdown())  # as the browser shows it
    assert "no object on the table matches 'give me the banana'" in md
    assert "Task objects: none" in md and "Task objects: -" not in md


def test_lost_tracks_and_visible_unselected_objects_are_warned() -> None:
    g = _grounded(rejected=False, regrounded=False)
    g.lost_names = {"base": [], "wrist": ["ketchup bottle"]}
    st = LiveStatus()
    st.update_from(g)
    st.unselected = {"base": ["grey bin"]}
    assert st.warnings() == ["base: grey bin visible but not selected", "wrist: lost track of ketchup bottle"]
    assert "&#9888; base: grey bin visible but not selected" in st.to_markdown()


def test_a_message_expires_after_its_ttl() -> None:
    st = LiveStatus()
    st.say("unreachable: target out of reach", now=100.0)
    st.expire_message(now=100.0 + MESSAGE_TTL_S - 0.1)
    assert "unreachable" in st.to_markdown()
    st.expire_message(now=100.0 + MESSAGE_TTL_S + 0.1)
    assert st.message == "" and "unreachable" not in st.to_markdown()


def test_rejection_and_tracking_gate() -> None:
    st = LiveStatus()
    st.update_from(_grounded(rejected=True, regrounded=False))
    md = st.to_markdown()
    assert "Rejected: 'ketchup bottle' is not in the base view" in md
    assert "holding: tracking the selection" in md


def test_json_is_plain_and_clears_without_grounding() -> None:
    st = LiveStatus()
    st.update_from(_grounded(rejected=False, regrounded=False))
    d = json.loads(json.dumps(st.to_json()))
    assert d["vlm"] == "sim oracle" and d["selection"]["base"]["grey bin"] == [2] and d["gate"].startswith("holding")
    st.update_from(None)
    assert st.to_json()["gate"] == "not grounded" and st.selection == {} and not st.rejected
