"""The live view in a real headless Chromium: both camera streams update, every layer shows, status is honest."""

from __future__ import annotations

import contextlib
import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from app.browser import live_image
from app.layers import LAYER_LABELS, LAYERS
from app.views import PAD_GREY

pytestmark = pytest.mark.e2e


def _pixels(locator: Any) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(locator.screenshot())).convert("RGB"), np.int16)


def _content_size(img: np.ndarray) -> tuple[int, int]:
    """(h, w) of what a view shows inside its frame: every view's frame has one size, and an image of another
    aspect is centred on the frame's flat pad (grey 24, JPEG-blurred). The element's screenshot has a light
    1-2 px border, which is cut off first."""
    img = img[3:-3, 3:-3]
    off_pad = np.abs(img - PAD_GREY).max(axis=2) > 8
    rows, cols = np.flatnonzero(off_pad.mean(axis=1) > 0.5), np.flatnonzero(off_pad.mean(axis=0) > 0.5)
    return int(rows[-1] - rows[0] + 1), int(cols[-1] - cols[0] + 1)


WINDOW_S = 10.0  # the live-stream window


def test_page_loads_and_both_live_images_update(ui: Any, artifacts: Path) -> None:
    """Measured while the scripted expert runs (a static scene renders identical frames, which viser does not
    resend): distinct src values of each <img> per second, on the browser's clock."""
    ui.page.get_by_role("button", name="run", exact=True).click()
    ui.until(lambda: ui.api("/api/status")["mode"] == "running", what="the policy to run")
    time.sleep(1.0)
    views = ("Base", "Wrist")
    all_times = ui.record_src_changes([ui.live_image(v) for v in views], WINDOW_S)
    rates = {}
    for view, times in zip(views, all_times, strict=True):
        rates[view] = ui.rate_hz(times)
        print(f"\n[e2e] {view.lower()} live image: {len(times)} src changes in {WINDOW_S:.0f} s -> {rates[view]:.2f} Hz "
              f"(browser clock, MutationObserver on the <img>, expert running)")
    server = ui.api("/api/status")["rates_hz"]
    print(f"[e2e] studio-side rates: {server}")
    ui.page.screenshot(path=str(artifacts / "live.png"))
    ui.page.get_by_role("button", name="reset", exact=True).click()  # ends (and records) the expert episode
    ui.until(lambda: ui.api("/api/status")["mode"] == "paused", what="the reset")
    for view, times in zip(views, all_times, strict=True):
        # Live means the image keeps changing through the whole window: at least 5 new frames, spread over more
        # than half of it (a stalled stream shows 0-1 changes; a one-off burst, changes bunched together). How
        # fast is a speed figure, measured by `obeyed bench studio` (same method), not asserted here: on a
        # loaded 2-core CI machine the software-rendered browser alone has dropped it below 2 Hz, and a fresh
        # clone's first expert run has paused the stream for 3.7 s (studio side 1.6 Hz over that window).
        span_s = (times[-1] - times[0]) / 1000.0 if times else 0.0
        assert len(times) >= 5 and span_s >= WINDOW_S / 2, (
            f"{view} view: {len(times)} new frames over {span_s:.1f} s of a {WINDOW_S:.0f} s window "
            f"({rates[view]:.2f} Hz): the stream is not live")


def test_every_layer_is_shown_in_both_views(ui: Any, artifacts: Path) -> None:
    page = ui.page
    # An episode ended by an earlier test refreshes the rollout catalog; if that opened an episode, the views
    # would replay it and drop every live frame, so all layers would look the same.
    assert ui.studio.live.views.replaying is None, f"the views replay {ui.studio.live.views.replaying}, not live"
    shots: dict[str, dict[str, np.ndarray]] = {}
    for layer in LAYERS:
        for view in ("Base", "Wrist"):
            ui.select(f"{view} layer", LAYER_LABELS[layer])
        time.sleep(1.2)  # a few frames in the new layer
        ui.close_notifications()
        for v in ("Base", "Wrist"):  # which <img> is read: where it is and its current src
            box, src = ui.live_image(v).bounding_box(), ui.live_image(v).get_attribute("src") or ""
            print(f"\n[e2e] {layer} {v}: <img> at x={box['x']:.0f} y={box['y']:.0f} w={box['width']:.0f} "
                  f"src ...{src[-12:]}")
        shots[layer] = {v: _pixels(ui.live_image(v)) for v in ("Base", "Wrist")}
        page.screenshot(path=str(artifacts / f"layer_{layer}.png"))
    for view in ("Base", "Wrist"):
        rgb = shots["rgb"][view]
        for layer in ("marks", "selection", "depth"):
            other = shots[layer][view]
            assert other.shape[1] == rgb.shape[1] and other.shape[0] >= rgb.shape[0]
            body = other[other.shape[0] - rgb.shape[0]:]  # captions are stacked above the camera image
            assert np.abs(body - rgb).mean() > 2.0, f"{view}: layer {layer!r} looks like raw RGB in the browser"
        h, w = _content_size(shots["policy"][view])
        assert 0.95 <= w / h <= 1.05, f"{view}: the policy input should be square (224 x 224), shows {w} x {h}"
    # Masked depth: most of the image is black (everything but the task objects and the arm).
    dark = (shots["depth"]["Base"].max(axis=2) < 20).mean()
    assert dark > 0.5, f"masked depth is only {dark:.0%} black"
    for view in ("Base", "Wrist"):
        ui.select(f"{view} layer", LAYER_LABELS["selection"])


def test_status_panel_names_the_sim_oracle_and_the_gate(ui: Any) -> None:
    text = ui.until(lambda: (t := ui.page.locator("body").inner_text()) and "VLM calls" in t and t,
                    what="status text")
    assert "sim oracle" in text and "Gate:" in text and "Stage ms:" in text
    st = ui.api("/api/status")
    assert st["vlm"] == "sim oracle" and st["grounded"] and st["instruction"]
    assert ui.api("/healthz") == {"ok": True}


def test_both_views_are_large_and_equal_at_1600x1000(studio: Any, browser_context: Any, artifacts: Path) -> None:
    """The camera views come first: at 1600 x 1000 each is at least 560 px wide, both the same size, with
    the 3D view beside them (the user's review found a 201 px base view)."""
    pg = browser_context.new_page()  # a persistent context takes the size per page, not at new_page
    pg.set_viewport_size({"width": 1600, "height": 1000})
    try:
        pg.goto(studio.url)
        pg.wait_for_function("document.querySelectorAll('img[src^=\"blob:\"]').length >= 2", timeout=60_000)
        time.sleep(2.0)
        boxes = [live_image(pg, v).bounding_box() for v in ("Base", "Wrist")]
        canvas = pg.locator("canvas[data-engine]").bounding_box()
        pg.screenshot(path=str(artifacts / "views_1600x1000.png"))
        print(f"\n[e2e] views at 1600x1000: {[round(b['width']) for b in boxes]} px wide, 3D {canvas['width']:.0f} px")
        for b in boxes:
            assert b["width"] >= 560 and b["y"] + b["height"] <= 1000 + 1, b
        assert abs(boxes[0]["width"] - boxes[1]["width"]) < 1 and abs(boxes[0]["height"] - boxes[1]["height"]) < 1
        assert canvas["width"] >= 240 and canvas["x"] >= boxes[0]["x"] + boxes[0]["width"]
    finally:
        pg.close()


def test_cameras_layout_gives_the_views_the_width_and_is_kept(studio: Any, browser_context: Any,
                                                              artifacts: Path) -> None:
    """The "cameras" layout (for browsers without a GPU): both views side by side in one image at 1920 x 1080,
    each 645 px wide (stacked: 616), the 3D canvas a 160 px strip; kept across a reload, where the page's first canvas
    report comes before its docks (viser then squeezes them, and the views must still settle)."""
    pg = browser_context.new_page()
    pg.set_viewport_size({"width": 1920, "height": 1080})
    pair = live_image(pg, "Base", pair=True)

    def settled(timeout_s: float) -> tuple[dict, dict]:
        # A loaded 2-core CI machine has taken over 30 s after a reload before the page answered at all:
        # the reloaded page loads the whole scene again, as the first load does (which gets 60 s below).
        deadline = time.monotonic() + timeout_s
        while True:
            wait_ms = max(1.0, deadline - time.monotonic()) * 1000.0
            box = pair.bounding_box(timeout=wait_ms)
            canvas = pg.locator("canvas[data-engine]").bounding_box(timeout=wait_ms)
            if box and canvas and abs(canvas["width"] - 160) <= 2 and box["width"] >= 1290:
                return box, canvas
            assert time.monotonic() < deadline, (box, canvas)
            time.sleep(0.5)

    try:
        pg.goto(studio.url)
        live_image(pg, "Base").wait_for(timeout=60_000)
        pg.get_by_role("button", name="cameras", exact=True).click()
        box, canvas = settled(60.0)
        pg.screenshot(path=str(artifacts / "cameras_layout_1920x1080.png"))
        print(f"\n[e2e] cameras layout at 1920x1080: pair {box['width']:.0f} x {box['height']:.0f}, "
              f"3D {canvas['width']:.0f} px")
        assert box["y"] + box["height"] <= 1080 and box["width"] / box["height"] > 1.8  # a row of two views
        pg.reload()
        settled(120.0)  # the layout came back from this browser's localStorage, and found the window again
    finally:
        with contextlib.suppress(Exception):  # the other tests share this browser's localStorage
            pg.get_by_role("button", name="cameras + 3D", exact=True).click()
            live_image(pg, "Base").wait_for(timeout=30_000)
        pg.close()


def test_bench_counts_only_windows_the_expert_ran_through() -> None:
    """A window in which the episode ended (the frames stop changing) must not be averaged in."""
    from app.bench import _ran_throughout

    running = {"mode": "running", "episode_step": 40}
    assert _ran_throughout(running, {"mode": "running", "episode_step": 75})
    assert not _ran_throughout(running, {"mode": "paused", "episode_step": 0})
    assert not _ran_throughout(running, {"mode": "running", "episode_step": 3})  # a new episode began
    assert not _ran_throughout({"mode": "paused", "episode_step": 0}, {"mode": "running", "episode_step": 5})
