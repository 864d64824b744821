"""The status panel and /api/status say what the grounding module did, with the backend named as shown to users."""

from __future__ import annotations

import json

import numpy as np

from app.status import LiveStatus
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
    assert "**VLM:** sim oracle" in md
    assert "fired: re-grounded this cycle" in md
    assert "**VLM calls:** 3" in md
    assert "segment 3.2" in md and "ground 1.5" in md and "total 4.8" in md
    assert "base marks:** ketchup bottle: [1]; grey bin: [2]" in md
    assert "wrist marks:** ketchup bottle: none; grey bin: [1]" in md
    assert "**Rejected:** no" in md
    assert "distractors k=4 bg=none seed=7" in md and "approach" in md


def test_rejection_and_tracking_gate() -> None:
    st = LiveStatus()
    st.update_from(_grounded(rejected=True, regrounded=False))
    md = st.to_markdown()
    assert "**Rejected:** yes: 'ketchup bottle' is not in the base view" in md
    assert "holding: tracking the selection" in md


def test_json_is_plain_and_clears_without_grounding() -> None:
    st = LiveStatus()
    st.update_from(_grounded(rejected=False, regrounded=False))
    d = json.loads(json.dumps(st.to_json()))
    assert d["vlm"] == "sim oracle" and d["selection"]["base"]["grey bin"] == [2] and d["gate"].startswith("holding")
    st.update_from(None)
    assert st.to_json()["gate"] == "not grounded" and st.selection == {} and not st.rejected
