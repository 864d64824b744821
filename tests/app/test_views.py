"""Camera-view geometry and the rollout helpers that need no browser."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from app.rollouts import resolve_episode, with_playhead
from app.views import (
    SQUEEZED_WINDOW_W,
    CameraViews,
    ClientViews,
    Placement,
    fit_box,
    pair_image,
    placement,
    replay_banner,
)

ASPECT = 290 / 360  # a 360 x 270 camera image with one caption strip


@pytest.mark.parametrize("window", [(1280, 800), (1600, 1000), (1920, 1080)])
def test_stacked_views_fit_the_window_height_and_leave_a_3d_view(window: tuple[int, int]) -> None:
    p = placement("cameras + 3D", "both", window, ASPECT)
    assert p.shown == ("base", "wrist")
    assert 2 * p.view_w * ASPECT + 74 + 16 <= window[1]  # both fit the height
    assert window[0] - p.region_w - 430 >= 240  # the 3D view keeps its share
    if window == (1600, 1000):
        assert p.view_w >= 560


def test_enlarge_shows_one_view_larger_and_3d_layout_shrinks_them() -> None:
    both = placement("cameras + 3D", "both", (1600, 1000), ASPECT)
    big = placement("cameras + 3D", "base", (1600, 1000), ASPECT)
    small = placement("3D", "both", (1600, 1000), ASPECT)
    assert big.shown == ("base",) and big.view_w > both.view_w > small.view_w
    with pytest.raises(ValueError, match="unknown layout"):
        placement("grid", "both", (1600, 1000), ASPECT)


@pytest.mark.parametrize("window", [(1280, 800), (1600, 1000), (1920, 1080)])
def test_cameras_layout_leaves_the_3d_view_a_strip_and_fits_the_pair(window: tuple[int, int]) -> None:
    p = placement("cameras", "both", window, ASPECT)
    stacked = placement("cameras + 3D", "both", window, ASPECT)
    assert window[0] - p.region_w - 438 == 160  # the 3D canvas: a strip clear of viser's 120 px minimum
    w, h = p.view_w, round(p.view_w * ASPECT)
    pair_w, pair_h = (2 * w + 8, h) if p.pair == "row" else (w, 2 * h + 8)
    assert pair_w <= p.region_w - 24 and pair_h <= window[1] - 74 - 8  # the one image fits the region
    assert p.view_w >= stacked.view_w  # never smaller than stacked beside a 3D view
    assert p.pair == ("row" if window == (1920, 1080) else "column")
    big = placement("cameras", "wrist", window, ASPECT)
    assert big.shown == ("wrist",) and big.region_w == p.region_w and not big.pair and big.view_w > p.view_w


def test_pair_image_puts_two_views_in_a_row_or_a_column() -> None:
    a, b = np.zeros((30, 40, 3), np.uint8), np.full((30, 40, 3), 255, np.uint8)
    row, column = pair_image(a, b, "row"), pair_image(a, b, "column")
    assert row.shape == (30, 88, 3) and row[:, 48:].min() == 255 and row[:, 40:48].max() == 24
    assert column.shape == (68, 40, 3) and column[38:].min() == 255
    with pytest.raises(ValueError, match="row"):
        pair_image(a, b, "grid")


def test_fit_box_keeps_the_aspect_and_pads_to_the_exact_size() -> None:
    img = np.full((310, 360, 3), 200, np.uint8)  # taller than the box's aspect (a second strip)
    out = fit_box(img, 560, round(560 * ASPECT))
    assert out.shape == (round(560 * ASPECT), 560, 3)
    assert out[:, 0].max() == 24 and out[out.shape[0] // 2, out.shape[1] // 2, 0] == 200  # pad at the sides


def test_playhead_is_a_vertical_segment_at_the_frame() -> None:
    t = np.arange(5) * 0.1
    x, a, head = with_playhead(t, [np.arange(5.0)], 2, -1.0, 1.0)
    assert np.allclose(x, [0.0, 0.1, 0.2, 0.2, 0.3, 0.4]) and list(a) == [0, 1, 2, 2, 3, 4]
    assert np.isnan(head[[0, 1, 4, 5]]).all() and list(head[2:4]) == [-1.0, 1.0]


def test_resolve_episode_names_its_fix(tmp_path: Path) -> None:
    (tmp_path / "a.mcap").write_bytes(b"")
    assert resolve_episode(tmp_path, "a.mcap") == tmp_path / "a.mcap"
    with pytest.raises(FileNotFoundError, match="obeyed episodes list"):
        resolve_episode(tmp_path, "b.mcap")
    with pytest.raises(ValueError, match="NAME.mcap"):
        resolve_episode(tmp_path, "../etc/passwd")


class _Camera:
    image_width, image_height = 1280, 800


class _Client:
    camera = _Camera()


def test_the_window_is_the_canvas_plus_both_docks() -> None:
    """Measured in Chromium: the 3D canvas fills the width between the docks (a 1600 px page with a 590 px
    left region reports a 572 px canvas); taking the canvas for the window made the views shrink to the
    minimum, which left a wider canvas, and so on."""
    client = _Client()
    client.camera = type("Docked", (), {"image_width": 572, "image_height": 1000})()  # type: ignore[misc]
    cv = ClientViews(client, placed=Placement(("base", "wrist"), 590, 566))  # type: ignore[arg-type]
    assert CameraViews._window_of(None, cv) == (1600, 1000)  # type: ignore[arg-type]


def test_a_lower_canvas_resolution_is_not_a_smaller_window() -> None:
    """viser drops its canvas resolution to 0.75x when the page draws slowly; the views must not shrink."""
    client = _Client()
    cv = ClientViews(client, placed=Placement(("base", "wrist"), 300, 276))  # type: ignore[arg-type]
    assert CameraViews._window_of(None, cv) == (1280 + 300 + 438, 800)  # type: ignore[arg-type]
    cv.window = (2018, 800)
    client.camera = type("Slow", (), {"image_width": 960, "image_height": 600})()  # type: ignore[misc]
    assert CameraViews._window_of(None, cv) == (2018, 800)  # type: ignore[arg-type]
    client.camera = type("Narrow", (), {"image_width": 900, "image_height": 800})()  # type: ignore[misc]
    assert CameraViews._window_of(None, cv) == (900 + 300 + 438, 800)  # type: ignore[arg-type]


class _Server:
    def on_client_connect(self, _f: object) -> None: ...
    def on_client_disconnect(self, _f: object) -> None: ...


class _Image:
    """A GUI image handle: every frame sent to it."""

    def __init__(self) -> None:
        self.sent: list[np.ndarray] = []

    @property
    def image(self) -> np.ndarray:
        return self.sent[-1]

    @image.setter
    def image(self, img: np.ndarray) -> None:
        self.sent.append(img)


class _Panel:
    width = 0

    def set_width(self, w: int) -> None:
        self.width = w


def _browser(views: CameraViews, client_id: int, window: tuple[int, int]) -> ClientViews:
    """A browser already showing both views in the default layout at `window`."""
    client = type("C", (), {"client_id": client_id, "camera": _Camera()})()
    cv = ClientViews(client, window=window, panels=[_Panel()], images={"base": _Image(), "wrist": _Image()})  # type: ignore[arg-type,dict-item,list-item]
    cv.placed = placement(cv.layout, cv.focus, window, views.aspect)
    views._clients[client_id] = cv
    return cv


def test_frames_and_in_place_resizes_reach_each_browser_at_its_own_size() -> None:
    """A pushed frame goes to each browser fitted to its view width; a window change re-sends the view's last
    frame at the new width, without rebuilding the panel; a replayed frame carries its banner."""
    rng = np.random.default_rng(0)
    views = CameraViews(_Server(), np.zeros((270, 360, 3), np.uint8))  # type: ignore[arg-type]
    small, large = _browser(views, 1, (1280, 800)), _browser(views, 2, (1920, 1080))
    base = rng.integers(0, 255, (270, 360, 3), np.uint8)
    assert views.push({"base": base}) and views.frames_sent == {"base": 1, "wrist": 0}
    for cv in (small, large):
        assert cv.placed is not None
        w = cv.placed.view_w
        np.testing.assert_array_equal(cv.images["base"].image, fit_box(base, w, round(w * views.aspect)))
        assert cv.images["wrist"].sent == []  # type: ignore[attr-defined]
    assert small.placed is not None and large.placed is not None and small.placed.view_w < large.placed.view_w

    images = dict(small.images)
    small.window = (1600, 1000)
    views._apply(small)
    p = placement(small.layout, small.focus, small.window, views.aspect)
    assert small.placed == p and small.images == images and small.panels[0].width == p.region_w  # type: ignore[attr-defined]
    box = (p.view_w, round(p.view_w * views.aspect))
    np.testing.assert_array_equal(small.images["base"].image, fit_box(base, *box))
    np.testing.assert_array_equal(small.images["wrist"].image, fit_box(np.zeros((270, 360, 3), np.uint8), *box))

    views.enter_replay("ep1")
    assert not views.push({"base": base})  # a live frame during a replay is dropped
    assert views.push({"wrist": base}, replay="ep1")
    np.testing.assert_array_equal(small.images["wrist"].image, fit_box(replay_banner(base, "REPLAY: ep1"), *box))


def test_a_squeezed_canvas_falls_back_to_a_small_window() -> None:
    """viser keeps its canvas at least 120 px wide by narrowing both docks when they ask for more (a window
    estimated too wide, from a canvas report sent before the page docked its panels): the canvas size then
    says nothing about the window, so the views fall back to a small one until the widened canvas reports."""
    client = _Client()
    client.camera = type("Squeezed", (), {"image_width": 121, "image_height": 1080})()  # type: ignore[misc]
    cv = ClientViews(client, placed=Placement(("base", "wrist"), 3082, 1243, "row"))  # type: ignore[arg-type]
    assert CameraViews._window_of(None, cv) == (SQUEEZED_WINDOW_W, 1080)  # type: ignore[arg-type]


def test_3d_updates_stop_only_while_every_page_shows_the_cameras_layout() -> None:
    views = CameraViews.__new__(CameraViews)  # no viser server: only the clients' layouts matter here
    views._lock, views._clients = threading.RLock(), {}
    assert views.shows_3d()  # no page: a page that connects gets the scene as it is
    strip = ClientViews(_Client(), layout="cameras")  # type: ignore[arg-type]
    views._clients = {0: strip}
    assert not views.shows_3d()
    views._clients = {0: strip, 1: ClientViews(_Client())}  # type: ignore[arg-type]
    assert views.shows_3d()


class _SlowStorage:
    """A page's localStorage that answers `delay` seconds after the request (a reload on a busy machine
    answered in 3.6 s here; the 5 s the restore once waited lost a CI run's saved layout)."""

    def __init__(self, value: str, delay: float) -> None:
        self.value, self.delay = value, delay

    def get_item(self, _key: str, timeout: float | None = None) -> str:
        if timeout is not None and timeout < self.delay:
            raise TimeoutError("localStorage request timed out")
        return self.value


def test_a_page_slow_to_answer_still_gets_its_saved_layout() -> None:
    views = CameraViews.__new__(CameraViews)
    applied: list[str] = []
    views._apply = lambda cv: applied.append(cv.layout)  # type: ignore[method-assign]
    client = type("C", (), {"client_id": 0, "local_storage": _SlowStorage("cameras", delay=20.0)})()
    cv = ClientViews(client)  # type: ignore[arg-type]
    views._restore(cv)
    assert cv.layout == "cameras" and applied == ["cameras"]
