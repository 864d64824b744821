"""Switching the scenario in the browser rebuilds the world, the grounding and the 3D scene."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

pytestmark = pytest.mark.e2e


def _shot(locator: Any) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(locator.screenshot())).convert("RGB"), np.int16)


def test_switching_the_scenario_changes_the_scene(ui: Any, studio: Any, artifacts: Path) -> None:
    page = ui.page
    before = ui.api("/api/status")["scenario"]
    canvas = ui.canvas
    base_before, canvas_before = _shot(ui.live_image("Base")), _shot(canvas)
    ui.click_tab("Scenario")
    ui.select("Protocol", "spatial")
    seed = page.get_by_label("Seed", exact=True)
    seed.fill("11")
    seed.press("Tab")
    ui.until(lambda: int(studio.live.seed.value) == 11, what="the seed input to reach the server")
    page.get_by_role("button", name="Load scenario").click()
    st = ui.until(lambda: (s := ui.api("/api/status"))["scenario"].get("seed") == 11 and s, timeout=60,
                  what="the new scenario")
    sc = st["scenario"]
    assert sc["protocol"] == "spatial" and sc["objects"] != before["objects"] and len(sc["objects"]) == 3
    assert st["instruction"].endswith("object in the bin") or "object" in st["instruction"]
    assert st["grounded"] and st["names"][0].endswith("object")  # the spatial reference, resolved by grounding
    ui.until(lambda: sorted(studio.live.scene.object_names) == sorted(sc["objects"]), what="3D objects rebuilt")
    ui.until(lambda: ui.text_input("Instruction").input_value() == st["instruction"],
             what="the instruction box to show the scenario's instruction")
    time.sleep(1.5)  # a few frames of the new scene
    ui.close_notifications()
    base_after, canvas_after = _shot(ui.live_image("Base")), _shot(canvas)
    page.screenshot(path=str(artifacts / "scenario_spatial.png"))
    assert np.abs(base_after - base_before).mean() > 3.0, "the base camera image did not change"
    # New objects are small in the 3D view: count the pixels that changed clearly, not the mean change.
    changed = (np.abs(canvas_after - canvas_before).max(axis=2) > 40).mean()
    assert changed > 0.002, f"the 3D view did not change ({changed:.2%} of its pixels)"


def test_template_dropdown_fills_the_instruction_and_ground_now_regrounds(ui: Any, studio: Any) -> None:
    page = ui.page
    ui.click_tab("Scenario")
    objects = ui.api("/api/status")["scenario"]["objects"]
    choice = f"put the {objects[1]} into the bin"
    ui.select("Templates", choice)
    ui.until(lambda: ui.text_input("Instruction").input_value() == choice, what="template fill")
    calls = ui.api("/api/status")["vlm_calls"]
    page.get_by_role("button", name="Ground now").click()
    st = ui.until(lambda: (s := ui.api("/api/status"))["instruction"] == choice and s, what="re-grounding")
    assert st["names"][0] == objects[1] and st["selection"]["base"][objects[1]]
    assert st["vlm_calls"] >= 2 and st["vlm_calls"] != calls or st["regrounded"] is not None
