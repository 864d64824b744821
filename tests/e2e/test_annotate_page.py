"""The annotation page in a real headless Chromium, used as an operator would: open a recorded frame, paint,
erase, undo, save; reload; export; a second tab's stale save; the other tools; accept + propagate.

Screenshots go to artifacts/e2e/annotate_*.png. The browser is the shared one of tests/e2e/conftest.py
(`browser_context`); the page is served by our router alone, with uvicorn on a free port in a thread.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI

from app.annotate import create_annotation_router
from obeyed_core.annotate import AnnotationStore
from obeyed_core.masks import rle_decode
from obeyed_core.record import EpisodeRecorder
from obeyed_core.types import (
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    Selection,
)

pytestmark = pytest.mark.e2e
pytest.importorskip("playwright.sync_api")
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "e2e"
H, W = 540, 720
FRAMES = 6


# --- a recorded tabletop episode ------------------------------------------------------------------------
def scene(f: int) -> tuple[np.ndarray, list[tuple[str, str, np.ndarray]]]:
    """RGB and the true instances (class, name, mask) of frame f: the arm moves in from the right."""
    rng = np.random.default_rng(f)
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (150, 112, 76)  # wooden table
    img[:, :, :] = np.clip(img.astype(int) + rng.integers(-12, 12, (H, W, 1)), 0, 255).astype(np.uint8)
    for y in range(0, H, 36):
        img[y : y + 2] = (128, 94, 62)
    objs: list[tuple[str, str, np.ndarray]] = []

    def add(cls: str, name: str, color: tuple[int, int, int], draw: Any) -> None:
        m = np.zeros((H, W), np.uint8)
        draw(m)
        img[m > 0] = color
        objs.append((cls, name, m > 0))

    add("object", "red apple", (200, 30, 35), lambda m: cv2.circle(m, (170, 330), 48, 1, -1))
    add("object", "cereal box", (40, 80, 190), lambda m: cv2.rectangle(m, (300, 220), (420, 400), 1, -1))
    add("object", "mustard bottle", (225, 195, 40),
        lambda m: cv2.ellipse(m, (520, 330), (32, 70), 0, 0, 360, 1, -1))
    add("object", "grey bin", (95, 100, 105), lambda m: cv2.rectangle(m, (40, 40), (230, 170), 1, 14))
    x = 720 - 30 * f
    arm = np.array([[x, 0], [x + 90, 0], [x - 60, 250], [x - 140, 230]], np.int32)
    add("robot_arm", "robot_arm", (205, 205, 215), lambda m: cv2.fillPoly(m, [arm], 1))
    return img, objs


def recorded_proposals(f: int) -> Proposals:
    """The segmenter's proposals, with the errors an operator fixes: the box misses its lower part."""
    _, objs = scene(f)
    masks = np.stack([m for _, _, m in objs])
    masks[1, 330:, :] = False
    for k in range(len(masks) - 1):  # the arm occludes: objects lose its pixels
        masks[k] &= ~masks[-1]
    classes = [c for c, _, _ in objs]
    return Proposals(masks, classes, np.full(len(objs), 0.9, np.float32), [n for _, n, _ in objs])


def _gv(p: Proposals) -> GroundedView:
    z = np.zeros((H, W), bool)
    return GroundedView(np.zeros((H, W, 3), np.uint8), np.zeros((224, 224, 3), np.uint8), z, z, p,
                        Selection({}, "e2e"))


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("studio") / "episodes"
    K = np.array([[600.0, 0, W / 2], [0, 600.0, H / 2], [0, 0, 1]])
    with EpisodeRecorder(d / "demo.mcap", {"scenario": "distractors", "seed": 4}) as rec:
        for f in range(FRAMES):
            img, _ = scene(f)
            p = recorded_proposals(f)
            cam = CameraFrame(img, K, np.eye(4))
            obs = Observation(cam, cam, q=np.zeros(7), instruction="put the red apple in the grey bin")
            rec.add_step(0.1 * f, obs,
                         GroundedObservation(_gv(p), _gv(p), names=["red apple", "grey bin"]))
        rec.finish({"success": True})
    return d


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(episodes: Path) -> Iterator[str]:
    app = FastAPI()
    app.include_router(create_annotation_router(episodes, exports_dir=episodes.parent / "exports"))
    port = _free_port()
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        if time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    th.join(timeout=10)


class Tabs:
    """New tabs in the shared headless Chromium (tests/e2e/conftest.py: the flags in docs/platform-notes.md, a fresh
    --user-data-dir); every request that does not go to our server is refused and remembered."""

    def __init__(self, context: Any, server: str) -> None:
        self.context, self.server = context, server
        self.outside: list[str] = []
        self.opened: list[Any] = []

    def _only_local(self, route: Any) -> None:
        if route.request.url.startswith(self.server):
            route.continue_()
        else:
            self.outside.append(route.request.url)
            route.abort()

    def new(self) -> Any:
        pg = self.context.new_page()
        pg.set_viewport_size({"width": 1600, "height": 960})
        pg.route("**/*", self._only_local)
        self.opened.append(pg)
        return pg


@pytest.fixture
def browser(browser_context: Any, server: str) -> Iterator[Tabs]:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    tabs = Tabs(browser_context, server)
    yield tabs
    for pg in tabs.opened:
        if not pg.is_closed():
            pg.close()
    assert not tabs.outside, f"the page tried to reach {tabs.outside}"


# --- helpers --------------------------------------------------------------------------------------------
def open_frame(page: Any, server: str, frame: int, revision: int, view: str = "base") -> None:
    page.goto(f"{server}/annotate?episode=demo&view={view}&frame={frame}")
    wait_loaded(page, frame, revision, view)


def wait_loaded(page: Any, frame: int, revision: int, view: str = "base") -> None:
    page.wait_for_function("want => document.body.dataset.loaded === want",
                           arg=f"demo/{view}/{frame}/r{revision}",
                           timeout=20000)


def client_xy(page: Any, x: float, y: float) -> tuple[float, float]:
    pt = page.evaluate("([x, y]) => window.annotate.imageToClient(x, y)", [x, y])
    return pt["x"], pt["y"]


def drag(page: Any, points: list[tuple[float, float]], steps: int = 6) -> None:
    """Drag through image points, paced like a hand (the page redraws on animation frames)."""
    page.mouse.move(*client_xy(page, *points[0]))
    page.mouse.down()
    for (x0, y0), (x1, y1) in zip(points, points[1:], strict=False):
        for k in range(1, steps + 1):
            page.mouse.move(*client_xy(page, x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps))
            page.wait_for_timeout(60)
    page.mouse.up()
    page.wait_for_timeout(120)


def click_image(page: Any, x: float, y: float, *, shift: bool = False) -> None:
    if shift:
        page.keyboard.down("Shift")
    page.mouse.click(*client_xy(page, x, y))
    if shift:
        page.keyboard.up("Shift")
    page.wait_for_timeout(100)


def mask_at(page: Any, iid: int, pts: list[tuple[int, int]]) -> list[int]:
    return page.evaluate(
        """([iid, pts]) => { const S = window.annotate.state; const i = S.instances.find(i => i.id === iid);
             return pts.map(([x, y]) => i ? i.mask[y * S.W + x] : -1); }""", [iid, pts])


def instances(page: Any) -> list[dict[str, Any]]:
    return page.evaluate("""() => window.annotate.state.instances.map(i => ({
                              id: i.id, cls: i.cls, name: i.name,
                              area: i.mask.reduce((a, b) => a + b, 0)}))""")


def shot(page: Any, name: str) -> None:
    page.wait_for_timeout(150)
    page.screenshot(path=str(ARTIFACTS / f"annotate_{name}.png"))


# The recorded box proposal misses the box below y = 330: paint it in, zig-zag.
STROKE = [(312, 345), (408, 345), (408, 372), (312, 372), (312, 392), (408, 392)]
LEFT = [(325, 345), (345, 345)]  # in the part of the stroke that is erased, then restored
RIGHT_END = [(400, 392)]


# --- the operator's round trip --------------------------------------------------------------------------
def test_paint_erase_undo_save_reload_export(browser: Any, server: str, episodes: Path) -> None:
    page = browser.new()
    open_frame(page, server, 2, 0)
    shot(page, "1_open")
    assert page.locator("#status").inner_text().startswith("r0 · recorded proposals")
    assert "Ctrl+Z" in page.locator("#shortcuts").inner_text()

    click_image(page, 360, 260)  # the cereal box
    assert page.evaluate("window.annotate.state.selected") == [2]
    assert page.locator("#name").input_value() == "cereal box"
    page.keyboard.press("b")
    page.locator("#brush-size").fill("24")
    assert page.evaluate("window.annotate.state.brush") == 24
    drag(page, STROKE)
    assert mask_at(page, 2, LEFT + RIGHT_END) == [1, 1, 1]

    page.keyboard.press("e")
    drag(page, [(318, 345), (352, 345)])
    assert mask_at(page, 2, LEFT) == [0, 0]
    page.keyboard.press("Control+z")
    page.wait_for_timeout(100)
    assert mask_at(page, 2, LEFT + RIGHT_END) == [1, 1, 1]
    page.keyboard.press("Control+y")  # redo the erase, undo it again: both directions work
    assert mask_at(page, 2, LEFT) == [0, 0]
    page.keyboard.press("Control+z")
    assert "unsaved" in page.locator("#status").inner_text()
    shot(page, "2_edited")

    page.keyboard.press("Control+s")
    wait_loaded(page, 2, 1)
    assert "unsaved" not in page.locator("#status").inner_text()
    page.reload()
    wait_loaded(page, 2, 1)
    assert mask_at(page, 2, LEFT + RIGHT_END) == [1, 1, 1]
    assert page.locator("#status").inner_text().startswith("r1 · edited")
    click_image(page, 360, 260)
    shot(page, "3_reloaded")
    saved = AnnotationStore(episodes / "demo.mcap").load("base", 2)
    assert saved is not None
    assert saved.instances[1].mask[345, 325:346].all() and saved.instances[1].mask[392, 400]

    # export from the page: COCO, all frames; the edited frame carries the painted pixels
    page.select_option("#ex-format", "coco")
    page.fill("#ex-val", "0")
    page.fill("#ex-name", "e2e-coco")
    page.click("#export")
    page.wait_for_function("() => !!document.body.dataset.exported", timeout=60000)
    assert "Done" in page.locator("#export-status").inner_text()
    out = Path(page.evaluate("document.body.dataset.exported"))
    coco = json.loads((out / "annotations" / "instances_train.json").read_text())
    img = next(i for i in coco["images"] if i["file_name"] == "demo__base__000002.jpg")
    box = next(a for a in coco["annotations"] if a["image_id"] == img["id"] and a["instance_id"] == 2)
    m = rle_decode(box["segmentation"])
    assert m[345, 325:346].all() and m[392, 400] and np.array_equal(m, saved.instances[1].mask)
    page.locator("#export-status").scroll_into_view_if_needed()
    shot(page, "4_exported")
    page.close()


def test_second_tab_stale_save_shows_conflict(browser: Any, server: str, episodes: Path) -> None:
    a, b = browser.new(), browser.new()
    open_frame(a, server, 1, 0)
    open_frame(b, server, 1, 0)
    for page, y in ((a, 460), (b, 500)):
        click_image(page, 170, 330)  # the apple
        page.keyboard.press("b")
        drag(page, [(120, y), (260, y)])
    a.keyboard.press("Control+s")
    wait_loaded(a, 1, 1)

    b.keyboard.press("Control+s")
    b.wait_for_function("() => document.body.dataset.conflict === '1'", timeout=10000)
    banner = b.locator("#banner")
    assert banner.is_visible()
    text = banner.inner_text()
    assert "Not saved" in text and "revision 1" in text and "nothing was lost" in text
    assert b.evaluate("window.annotate.isDirty()")
    assert mask_at(b, 1, [(190, 500)]) == [1]  # B's stroke is still there
    shot(b, "5_conflict")
    store = AnnotationStore(episodes / "demo.mcap")
    assert store.revision("base", 1) == 1

    b.get_by_role("button", name="Save mine over revision 1").click()
    wait_loaded(b, 1, 2)
    assert "Saved revision 2" in banner.inner_text() and "Not saved" not in banner.inner_text()
    assert not b.evaluate("window.annotate.isDirty()")
    assert [h.revision for h in store.history("base", 1)] == [1, 2]
    assert store.load_revision("base", 1, 1).instances[0].mask[460, 190]  # A's edit kept in the history
    assert store.load("base", 1).instances[0].mask[500, 190]  # type: ignore[union-attr]
    a.close()
    b.close()


def test_tools_accept_and_propagate(browser: Any, server: str, episodes: Path) -> None:
    page = browser.new()
    open_frame(page, server, 3, 0)
    before = {i["id"]: i for i in instances(page)}

    # polygon add: restore the box's missing lower part
    click_image(page, 360, 260)
    page.keyboard.press("p")
    for x, y in ((300, 325), (421, 325), (421, 401), (300, 401)):
        click_image(page, x, y)
    page.keyboard.press("Enter")
    assert mask_at(page, 2, [(360, 380)]) == [1]
    # polygon subtract, then undo it
    page.keyboard.press("Shift+P")
    for x, y in ((310, 230), (340, 230), (340, 260)):
        click_image(page, x, y)
    page.keyboard.press("Enter")
    assert mask_at(page, 2, [(330, 240)]) == [0]
    page.keyboard.press("Control+z")
    assert mask_at(page, 2, [(330, 240)]) == [1]

    # the brush takes pixels from the other instances it paints over (the box, here), undo gives them back
    page.keyboard.press("v")
    click_image(page, 520, 330)  # the mustard bottle
    page.keyboard.press("b")
    drag(page, [(500, 300), (405, 300)], steps=4)
    assert mask_at(page, 3, [(410, 300)]) == [1] and mask_at(page, 2, [(410, 300)]) == [0]
    page.keyboard.press("Control+z")
    assert mask_at(page, 3, [(410, 300)]) == [0] and mask_at(page, 2, [(410, 300)]) == [1]
    page.keyboard.press("v")
    click_image(page, 360, 260)

    # cut the box in two with a line (no pixel lost), then merge the halves back
    whole = next(i for i in instances(page) if i["id"] == 2)["area"]
    page.keyboard.press("k")
    drag(page, [(280, 310), (440, 310)], steps=4)
    after_cut = instances(page)
    assert len(after_cut) == len(before) + 1
    new_id = max(i["id"] for i in after_cut)
    halves = [i["area"] for i in after_cut if i["id"] in (2, new_id)]
    assert sum(halves) == whole and min(halves) > 0.3 * whole
    assert mask_at(page, 2, [(360, 260)]) != mask_at(page, new_id, [(360, 260)])
    page.keyboard.press("v")
    click_image(page, 360, 260)
    click_image(page, 360, 380, shift=True)
    assert sorted(page.evaluate("window.annotate.state.selected")) == sorted([2, new_id])
    page.keyboard.press("m")
    assert [i["id"] for i in instances(page)] == list(before)
    assert next(i for i in instances(page) if i["id"] == 2)["area"] == whole
    page.keyboard.press("s")  # one connected piece again: Split says so and changes nothing
    assert len(instances(page)) == len(before)

    # a new instance drawn with the brush, named and classed; delete the bin
    page.keyboard.press("n")
    drag(page, [(620, 470), (680, 470)])
    page.fill("#name", "sponge")
    page.keyboard.press("Enter")
    page.select_option("#cls", "object")
    newest = instances(page)[-1]
    assert newest["name"] == "sponge" and newest["area"] > 500
    page.keyboard.press("v")
    click_image(page, 45, 100)  # the bin's rim
    assert page.evaluate("window.annotate.state.selected") == [4]
    page.keyboard.press("c")
    assert next(i for i in instances(page) if i["id"] == 4)["cls"] == "robot_arm"
    page.keyboard.press("c")
    page.keyboard.press("Delete")
    assert 4 not in [i["id"] for i in instances(page)]

    # zoom and pan keep the image-to-screen mapping consistent; opacity changes
    page.mouse.move(*client_xy(page, 360, 300))
    page.mouse.wheel(0, -400)
    page.wait_for_timeout(150)
    assert page.evaluate("window.annotate.state.zoom") > 1.2
    page.locator("#opacity").fill("70")
    assert page.evaluate("window.annotate.state.opacity") == pytest.approx(0.7)
    page.keyboard.press("f")

    # accept (saves with the edits) and propagate to the next frames
    page.click("#accept")
    wait_loaded(page, 3, 1)
    assert page.locator("#status").inner_text().startswith("r1 · reviewed")
    page.fill("#propagate-n", "2")
    page.click("#propagate")
    page.wait_for_function("() => document.getElementById('banner-text').textContent.includes('Propagated')")
    store = AnnotationStore(episodes / "demo.mcap")
    for f in (4, 5):
        rec = store.load("base", f)
        assert rec is not None and rec.source == "propagated" and not rec.reviewed
        assert "sponge" in [i.name for i in rec.instances] and 4 not in [i.id for i in rec.instances]
    assert "1 / 6 reviewed" in page.locator("#timeline-counts").inner_text()
    shot(page, "6_accepted_propagated")
    page.keyboard.press("ArrowRight")
    wait_loaded(page, 4, 1)
    assert page.locator("#status").inner_text().startswith("r1 · propagated suggestion")
    shot(page, "7_suggestion")
    page.close()
