"""The image layers: each shows what it claims, and the display enlargement keeps the policy's pixels exact."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from app.layers import LAYERS, ViewLayers, highlight_of, render_layer
from obeyed_core.geometry.resize import resize_with_pad
from obeyed_core.types import Proposals


def _view(h: int = 270, w: int = 360) -> ViewLayers:
    rng = np.random.default_rng(0)
    rgb = rng.integers(60, 200, (h, w, 3), dtype=np.uint8)
    masks = np.zeros((3, h, w), bool)
    masks[0, 100:160, 40:100] = True  # task object
    masks[1, 120:200, 200:260] = True  # receptacle
    masks[2, 20:60, 300:340] = True  # distractor
    props = Proposals(masks, ["object", "object", "object"], np.ones(3, np.float32),
                      ["ketchup bottle", "grey bin", "spam tin"])
    grounded = np.zeros_like(rgb)
    grounded[masks[0] | masks[1]] = (255, 0, 0)
    return ViewLayers(rgb=rgb, proposals=props, selection={"ketchup bottle": [1], "grey bin": [2]},
                      grounded=grounded, policy=resize_with_pad(grounded, 224, 224), source="sim oracle")


def test_rgb_layer_is_the_camera_image() -> None:
    v = _view()
    assert render_layer(v, "rgb") is v.rgb


def _body(img: np.ndarray, v: ViewLayers) -> np.ndarray:
    """The camera part of a captioned layer: the caption strip is stacked on top, never drawn over pixels."""
    top = img.shape[0] - v.rgb.shape[0]
    assert 10 <= top <= 40 and img.shape[1] == v.rgb.shape[1]
    return img[top:]


def test_marks_change_only_pixels_near_proposals() -> None:
    v = _view()
    img = _body(render_layer(v, "marks", caption="base"), v)
    changed = np.any(img != v.rgb, axis=2)
    near = np.zeros(changed.shape, bool)
    for m in v.proposals.masks:  # type: ignore[union-attr]
        ys, xs = np.nonzero(m)
        near[max(0, ys.min() - 12): ys.max() + 13, max(0, xs.min() - 12): xs.max() + 13] = True
    assert changed[100:160, 40:100].mean() > 0.05  # the fill / outline is drawn on the object
    assert not changed[~near].any()


def test_selection_layer_highlights_the_selected_marks_not_the_distractor() -> None:
    v = _view()
    marks = _body(render_layer(v, "marks"), v)
    sel = _body(render_layer(v, "selection"), v)
    diff = np.any(marks != sel, axis=2)
    assert diff[100:160, 40:100].mean() > 0.1  # ketchup bottle: stronger fill, name label
    assert diff[120:200, 200:260].mean() > 0.1  # grey bin
    assert diff[25:58, 302:338].mean() < 0.02  # spam tin (not selected) looks the same in both


def test_selection_layer_shows_a_rejection_in_red() -> None:
    v = _view()
    v.selection = {"nutella jar": []}
    plain = render_layer(v, "selection")
    img = render_layer(v, "selection", rejected="'nutella jar' is not in the base view")
    assert img.shape[0] > plain.shape[0]
    np.testing.assert_array_equal(img[: plain.shape[0]], plain)  # stacked below, the image untouched
    bottom = img[plain.shape[0]:].reshape(-1, 3).astype(int)
    assert (bottom[:, 0] - bottom[:, 1]).mean() > 60  # a red strip


def test_depth_and_policy_layers_are_the_grounded_images() -> None:
    v = _view()
    assert render_layer(v, "depth") is v.grounded
    pol = render_layer(v, "policy")
    assert pol.shape == (224, 224, 3)  # 270 rows: factor 1
    np.testing.assert_array_equal(pol, v.policy)


def test_missing_grounding_gives_a_placeholder_not_an_error() -> None:
    v = ViewLayers(rgb=np.zeros((270, 360, 3), np.uint8))
    for layer in LAYERS:
        img = render_layer(v, layer)
        assert img.shape[1:] == (360, 3) and img.shape[0] >= 270
    assert render_layer(v, "marks").max() > 0  # the "not grounded yet" caption


def test_unknown_layer_raises() -> None:
    with pytest.raises(ValueError, match="unknown layer"):
        render_layer(_view(), "thermal")  # type: ignore[arg-type]


def test_highlight_of_names_every_selected_mark() -> None:
    assert highlight_of({"a": [1, 3], "b": [3]}) == {1: "a", 3: "a / b"}


def _digest(img: np.ndarray) -> tuple[str, tuple[int, ...]]:
    return hashlib.sha256(np.ascontiguousarray(img).tobytes()).hexdigest()[:16], img.shape


def test_captioned_layers_are_pinned() -> None:
    """Exact pixels of the captioned layers (marks, selection, rejection strip, placeholders), recorded from
    the implementation that stacked separately drawn strips and overlays before it drew into one canvas:
    a change to what the operator sees fails here. The digests also pin OpenCV's text rasterisation."""
    v, bare = _view(), ViewLayers(rgb=_view().rgb)
    got = [_digest(render_layer(v, "marks", caption="base t=1.0s")),
           _digest(render_layer(bare, "marks", caption="wrist")),
           _digest(render_layer(v, "selection", caption="base t=1.0s")),
           _digest(render_layer(bare, "selection", caption="wrist")),
           _digest(render_layer(v, "selection", rejected="'nutella jar' is not in the base view")),
           _digest(render_layer(bare, "depth")),
           _digest(render_layer(bare, "policy", caption="x")),
           _digest(render_layer(_view(540, 720), "selection", caption="base", rejected="why"))]
    assert got == [("5c43b465d91fa543", (292, 360, 3)), ("cf59362c26bf0e88", (292, 360, 3)),
                   ("c90e8fba76c415ab", (292, 360, 3)), ("83fef68d0251801d", (292, 360, 3)),
                   ("278bf9820a614c33", (314, 360, 3)), ("b3642d22f6c0c833", (292, 360, 3)),
                   ("b8447fedbcb612dd", (292, 360, 3)), ("0951140e50341b24", (595, 720, 3))]
