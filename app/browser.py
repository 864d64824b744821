"""Headless Chromium for the studio (docs/platform-notes.md, headless Chromium): the launch recipe and the live-rate measurement.

Shared by the browser tests and `obeyed bench studio`, so both measure the live stream the same way:
a MutationObserver on each live <img> counts `src` changes on the browser's own clock.
"""

from __future__ import annotations

import contextlib
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.views import panel_title
from obeyed_core.types import VIEWS

if TYPE_CHECKING:  # playwright is a dev dependency, imported where a browser starts
    from playwright.sync_api import ViewportSize

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
    "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
VIEWPORT: ViewportSize = {"width": 1920, "height": 1080}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def chromium_context() -> Iterator[Any]:
    """A Playwright persistent context on Debian's chromium with a fresh profile (never `playwright install`)."""
    if not CHROMIUM.exists():
        raise FileNotFoundError(f"no Chromium at {CHROMIUM}: scripts/setup.sh installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="obeyed-chromium-")
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM), headless=True,
                                                       args=CHROMIUM_ARGS, viewport=VIEWPORT)
            try:
                yield ctx
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def live_image(pg: Any, view: str, *, pair: bool = False) -> Any:
    """The <img> of a big camera view ("Base" / "Wrist"): the first (base) or second (wrist) image after the
    camera panel's tab title "base + wrist cameras" (text nothing else on the page shows). With `pair` (the
    "cameras" layout) both views are the one image after "base | wrist cameras"."""
    v = view.lower()
    if v not in VIEWS:
        raise ValueError(f"unknown view {view!r}; expected one of {VIEWS}")
    if pair:
        return pg.locator(f"xpath=//*[text()='{panel_title(VIEWS, 'row')}']/following::img[1]")
    return pg.locator(f"xpath=//*[text()='{panel_title(VIEWS)}']/following::img[{VIEWS.index(v) + 1}]")


def record_src_changes(pg: Any, locators: list[Any], seconds: float) -> list[list[float]]:
    """Timestamps (ms, page clock) of every src change of each <img> over the same `seconds`."""
    handles = [loc.element_handle() for loc in locators]
    for h in handles:
        pg.evaluate("""(img) => {
            window.__srcTimes = window.__srcTimes || new Map();
            const times = []; window.__srcTimes.set(img, times);
            new MutationObserver(() => times.push(performance.now())).observe(img, {attributes: true,
                attributeFilter: ["src"]});
        }""", h)
    time.sleep(seconds)
    return [pg.evaluate("(img) => window.__srcTimes.get(img).slice()", h) for h in handles]


def rate_hz(times: list[float]) -> float:
    """Updates per second between the first and the last change."""
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / ((times[-1] - times[0]) / 1000.0)
