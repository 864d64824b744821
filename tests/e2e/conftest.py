"""One studio process and one headless Chromium (the recipe in docs/platform-notes.md, headless Chromium) shared by every studio browser test.

The browser is Debian's /usr/bin/chromium driven by Playwright's Python package (never `playwright
install`), with a fresh --user-data-dir. Software WebGL is slow, so pointer input is paced and the page
is given time to draw before screenshots. Screenshots go to artifacts/e2e/ (git-ignored).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.browser import CHROMIUM, chromium_context, free_port, live_image, rate_hz, record_src_changes

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "e2e"


def until(cond: Callable[[], Any], timeout: float = 30.0, every: float = 0.05, what: str = "condition") -> Any:
    """Poll `cond` until it returns something truthy; fail with `what` after `timeout` seconds."""
    t0 = time.monotonic()
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(every)


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="session")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A studio on free ports, not blocking, with its own episodes folder."""
    from app.studio import run_studio

    port, api_port = free_port(), free_port()
    s = run_studio(host="127.0.0.1", port=port, api_port=api_port,
                   episodes_dir=tmp_path_factory.mktemp("episodes"), block=False)
    yield s
    s.stop()


def api(studio: Any, path: str) -> Any:
    with urllib.request.urlopen(f"{studio.api_url}{path}", timeout=10) as r:
        return json.loads(r.read())


@pytest.fixture(scope="session")
def browser_context() -> Iterator[Any]:
    if not CHROMIUM.exists():
        msg = "Debian chromium is not installed at /usr/bin/chromium (scripts/setup.sh installs it)"
        if os.environ.get("CI"):
            pytest.fail(msg)  # CI ran the set-up: a missing browser there is a failure, not a skip
        pytest.skip(msg)
    with chromium_context() as ctx:
        yield ctx


@pytest.fixture(scope="session")
def page(studio: Any, browser_context: Any) -> Any:
    """The studio page, loaded, both live images present, the software-WebGL notice closed."""
    pg = browser_context.new_page()  # its own tab: other browser tests share the context
    pg.goto(studio.url)
    live_image(pg, "Base").wait_for(timeout=60_000)
    live_image(pg, "Wrist").wait_for(timeout=60_000)
    pg.wait_for_function("document.querySelectorAll('img[src^=\"blob:\"]').length >= 2", timeout=60_000)
    until(lambda: studio.server.get_clients(), what="the browser's websocket client")
    with contextlib.suppress(Exception):  # viser's "Software WebGL rendering detected" notice covers the 3D view
        pg.locator("#webgl-software-rendering button").click(timeout=15_000)
    close_notifications(pg)
    return pg


def close_notifications(pg: Any) -> None:
    for btn in pg.locator(".mantine-Notification-root button").all():
        with contextlib.suppress(Exception):
            btn.click(timeout=1000)




def select(pg: Any, label: str, option: str) -> None:
    """Pick `option` in the viser dropdown labelled `label`."""
    pg.get_by_label(label, exact=True).click()
    pg.get_by_role("option", name=option, exact=True).click()


def text_input(pg: Any, label: str) -> Any:
    """A viser text input by its row label (viser does not link text inputs to a <label>)."""
    return pg.locator(f"xpath=//p[normalize-space()='{label}']/ancestor::div[contains(@class,'mantine-Flex-root')]"
                      "[1]//input")


def click_tab(pg: Any, name: str) -> None:
    pg.get_by_role("tab", name=name).click()
    time.sleep(0.3)






def project_to_page(pg: Any, studio: Any, points: np.ndarray) -> np.ndarray:
    """Page pixel coordinates of world points as the browser's 3D camera sees them (OpenCV camera model)."""
    import viser.transforms as vtf

    client = next(iter(studio.server.get_clients().values()))
    cam = client.camera
    box = pg.locator("canvas[data-engine]").bounding_box()
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    pc = (np.asarray(points, np.float64) - np.asarray(cam.position)) @ R
    f = (box["height"] / 2.0) / np.tan(cam.fov / 2.0)
    u = box["x"] + box["width"] / 2.0 + f * pc[:, 0] / pc[:, 2]
    v = box["y"] + box["height"] / 2.0 + f * pc[:, 1] / pc[:, 2]
    return np.stack([u, v], axis=1)


class Ui:
    """The helpers above bound to the shared page and studio (test modules cannot import conftest)."""

    def __init__(self, page: Any, studio: Any) -> None:
        self.page, self.studio = page, studio

    until = staticmethod(until)
    rate_hz = staticmethod(rate_hz)

    def api(self, path: str) -> Any:
        return api(self.studio, path)

    def live_image(self, view: str) -> Any:
        return live_image(self.page, view)

    def select(self, label: str, option: str) -> None:
        select(self.page, label, option)

    def click_tab(self, name: str) -> None:
        click_tab(self.page, name)

    def text_input(self, label: str) -> Any:
        return text_input(self.page, label)

    @property
    def canvas(self) -> Any:
        return self.page.locator("canvas[data-engine]")

    def close_notifications(self) -> None:
        close_notifications(self.page)

    def record_src_changes(self, locators: list[Any], seconds: float) -> list[list[float]]:
        return record_src_changes(self.page, locators, seconds)

    def project(self, points: np.ndarray) -> np.ndarray:
        return project_to_page(self.page, self.studio, points)


@pytest.fixture(scope="session")
def ui(page: Any, studio: Any) -> Ui:
    return Ui(page, studio)
