"""Camera-view geometry and the rollout helpers that need no browser."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.rollouts import resolve_episode, with_playhead
from app.views import CameraViews, ClientViews, Placement, fit_box, placement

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
