"""The rollout browser in the browser: a 300-frame episode opens within 2 s, the timeline scrubs and plays."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from obeyed_core.record import EpisodeRecorder

pytestmark = pytest.mark.e2e
FRAMES = 300


@pytest.fixture(scope="module")
def long_episode(studio: Any) -> Path:
    """A 300-step episode recorded with EpisodeRecorder from live snapshots (30 distinct frames, cycled, with
    the joints and actions of each step), so it has every channel a studio recording has."""
    snaps = []
    seq = 0
    while len(snaps) < 30:
        s = studio.session.wait_snapshot(seq, timeout=5.0)
        assert s is not None and s.grounded is not None
        seq = s.seq
        snaps.append(s)
    path = studio.episodes_dir / "zz_long_300.mcap"
    meta = {"protocol": "distractors", "k": 4, "seed": 0, "policy": "synthetic replay", "controller": "test",
            "instruction": snaps[0].status.instruction, "vlm": "sim oracle"}
    with EpisodeRecorder(path, meta) as rec:
        for i in range(FRAMES):
            s = snaps[i % len(snaps)]
            q = s.obs.q.copy()
            q[0] += 0.3 * np.sin(i / 30.0)
            obs = dataclasses.replace(s.obs, q=q)
            rec.add_step(0.1 * i, obs, s.grounded, np.r_[q[:6] + 0.01, [i // 150]])
        rec.finish({"success": True, "reason": "synthetic", "ended_by": "test"})
    return path


def _rollout_src(page: Any, view: str) -> str:
    return page.locator(f"xpath=//p[text()='{view} (recorded)']/following::img[1]").get_attribute("src") or ""


def _frame_text(page: Any) -> str:
    """The rollout tab's "Frame i / n, t = ..." line as the browser shows it."""
    return page.evaluate("""() => { for (const p of document.querySelectorAll('p'))
        if (/^Frame \\d+ \\/ \\d+/.test(p.textContent)) return p.textContent; return ''; }""")


def test_a_300_frame_episode_opens_within_2s_and_scrubs(ui: Any, studio: Any, long_episode: Path,
                                                       artifacts: Path) -> None:
    page = ui.page
    ui.click_tab("Rollouts")
    page.get_by_role("button", name="Refresh catalog").click()
    t0 = time.monotonic()
    ui.select("Episode", long_episode.name)
    ui.until(lambda: f"Frames: {FRAMES} over" in page.locator("body").inner_text(), what="the episode metadata")
    page.locator("xpath=//p[text()='base (recorded)']/following::img[1][starts-with(@src, 'blob:')]").wait_for()
    browser_s = time.monotonic() - t0
    cur = ui.until(lambda: (c := studio.rollouts.current) and c.path == long_episode and np.isfinite(c.open_s) and c,
                   what="the open to finish")
    server_s = cur.open_s
    print(f"\n[e2e] {FRAMES}-frame episode: opened in {server_s:.2f} s server-side "
          f"(index + plots + frame 0), {browser_s:.2f} s until the browser showed it")
    assert server_s <= 2.0
    assert "synthetic replay" in page.locator("body").inner_text()
    ui.until(lambda: "Frame 0 / 299" in _frame_text(page), what="frame 0")
    src0 = _rollout_src(page, "base")

    slider = page.get_by_role("slider").last
    slider.focus()
    slider.press("End")
    ui.until(lambda: "Frame 299 / 299" in _frame_text(page), what="scrub to the end")
    ui.until(lambda: _rollout_src(page, "base") != src0, what="the recorded image to change")
    for _ in range(3):
        slider.press("ArrowLeft")
        time.sleep(0.2)
    ui.until(lambda: "Frame 296 / 299" in _frame_text(page), what="frame steps back")
    box = slider.locator("xpath=ancestor::div[contains(@class,'mantine-Slider-trackContainer')]").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
    frame = ui.until(lambda: (n := int(_frame_text(page).split()[1])) != 296 and n, what="a click on the track")
    assert 120 <= frame <= 180

    ui.select("Rollout layer", "masked depth (policy view)")
    time.sleep(0.8)
    ui.close_notifications()
    page.screenshot(path=str(artifacts / "rollouts_depth.png"))
    ui.select("Rollout layer", "VLM selection")
    page.get_by_role("button", name=">", exact=True).click()
    ui.until(lambda: int(_frame_text(page).split()[1]) == frame + 1, what="frame step forward")
    page.get_by_role("button", name="play", exact=True).click()
    time.sleep(1.5)
    page.get_by_role("button", name="pause", exact=True).click()
    played = int(_frame_text(page).split()[1])
    assert played >= frame + 5, f"playback advanced only to {played} from {frame + 1}"
    time.sleep(0.5)
    ui.close_notifications()
    page.screenshot(path=str(artifacts / "rollouts.png"))
    plots = page.locator(".u-wrap canvas")  # uPlot: the joint-state and action charts
    assert plots.count() >= 2
    plots.last.scroll_into_view_if_needed()
    time.sleep(0.5)
    page.screenshot(path=str(artifacts / "rollouts_plots.png"))


def test_an_expert_run_from_the_buttons_is_recorded_and_opens(ui: Any, studio: Any) -> None:
    """run, then reset: the studio itself writes the expert episode, which then opens in the browser."""
    page = ui.page
    ui.click_tab("Live")
    page.get_by_role("button", name="run", exact=True).click()
    ui.until(lambda: ui.api("/api/status")["episode_step"] >= 10, what="ten expert steps")
    page.get_by_role("button", name="reset", exact=True).click()
    ui.until(lambda: not ui.api("/api/status")["recording"], what="the episode to be finished")
    rows = [e for e in ui.api("/api/episodes")["episodes"] if e["policy"] == "scripted expert"]
    assert rows, "no scripted-expert episode recorded"
    assert all(r["status"] == "ok" and r["frames"] > 0 and r["outcome"] is not None for r in rows)
    ui.click_tab("Rollouts")
    ui.page.get_by_role("button", name="Refresh catalog").click()
    ui.select("Episode", Path(rows[0]["path"]).name)
    ui.until(lambda: "scripted expert" in ui.page.locator("body").inner_text(), what="the expert episode")
