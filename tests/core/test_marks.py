"""Set-of-mark overlays and masked reference crops."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from obeyed_core.marks import MarkStyle, draw_marks, label_positions, mark_color, masked_crop
from obeyed_core.types import Proposals

W, H = 720, 540


def _props(masks: list[np.ndarray], classes: list[str] | None = None) -> Proposals:
    cls = classes or ["object"] * len(masks)
    return Proposals(np.stack(masks), cls, np.ones(len(masks), np.float32))  # type: ignore[arg-type]


def _rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_label_positions_sit_deep_inside_even_concave_and_border_masks() -> None:
    ring = np.zeros((H, W), np.uint8)
    cv2.circle(ring, (300, 300), 80, 1, thickness=30)
    u_shape = _rect(450, 100, 650, 300) & ~_rect(490, 100, 610, 260)
    border = _rect(0, 0, 120, 540)  # touches three image borders
    props = _props([_rect(100, 100, 200, 140), ring > 0, u_shape, border])
    pos = label_positions(props)
    assert pos[0] == pytest.approx((150, 120), abs=1)
    for (x, y), m in zip(pos, props.masks, strict=True):
        assert m[y, x]
    dist = cv2.distanceTransform(np.pad(props.masks[1].view(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    assert dist[pos[1][1], pos[1][0]] >= 14  # the middle of the 30-px band
    assert 55 <= pos[3][0] <= 65  # padding: the image border counts as outside
    empty = Proposals(np.zeros((1, H, W), bool), ["object"], np.ones(1, np.float32))
    assert label_positions(empty) == [None]


def test_draw_marks_outline_fill_and_numbers() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(40, 200, (H, W, 3), dtype=np.uint8)
    before = rgb.copy()
    props = _props([_rect(100, 100, 300, 260), _rect(400, 200, 500, 400)], ["object", "robot_arm"])
    out = draw_marks(rgb, props)
    np.testing.assert_array_equal(rgb, before)  # input untouched
    assert out.shape == rgb.shape and out.dtype == np.uint8
    c1 = np.array(mark_color(1))
    # Inner outline of MarkStyle().outline_px = 2 pixels in the mask colour, exactly on the mask side.
    assert (out[150, 100] == c1).all() and (out[150, 101] == c1).all() and not (out[150, 102] == c1).all()
    np.testing.assert_array_equal(out[150, 99], rgb[150, 99])  # just outside: untouched
    # Light fill: alpha 0.15 towards the mask colour.
    expect = rgb[110, 200].astype(float) * 0.85 + c1 * 0.15
    np.testing.assert_allclose(out[110, 200], expect, atol=1.01)
    # The number sits on a dark box with white text at the label position.
    (x, y) = label_positions(props)[0]
    patch = out[y - 8 : y + 8, x - 12 : x + 12].astype(int)
    assert (patch.sum(-1) >= 600).any()  # white text
    assert np.median(patch.sum(-1)) < np.median(rgb[y - 8 : y + 8, x - 12 : x + 12].astype(int).sum(-1)) * 0.6
    # Pixels far from every mask are unchanged.
    np.testing.assert_array_equal(out[500:, 600:], rgb[500:, 600:])
    # Colours follow the mark number.
    assert (out[300, 400] == np.array(mark_color(2))).all()


def test_highlight_emphasises_and_names_the_selected_marks() -> None:
    rgb = np.full((H, W, 3), 128, np.uint8)
    props = _props([_rect(100, 100, 300, 260), _rect(400, 200, 600, 400)])
    plain = draw_marks(rgb, props)
    hl = draw_marks(rgb, props, highlight={2: "ketchup bottle"})
    c2 = np.array(mark_color(2))
    st = MarkStyle()
    # Thicker outline on the highlighted mark.
    assert (hl[300, 400 + st.highlight_outline_px - 1] == c2).all()
    assert not (plain[300, 400 + st.highlight_outline_px - 1] == c2).all()
    # A wider label box (the name) than the bare number, on the mask colour.
    changed_hl = np.any(hl[200:400, 400:600] != plain[200:400, 400:600], axis=-1)
    assert changed_hl.sum() > 2000
    x, y = label_positions(props)[1]
    row = hl[y - 12 : y + 12, 400:600].reshape(-1, 3).astype(int)
    under = 0.65 * 128 + 0.35 * c2  # the highlight fill, then the box at alpha 0.9
    near_c2 = np.abs(row - (0.1 * under + 0.9 * c2)).max(axis=1) <= 2
    assert near_c2.sum() > 500
    # Mark 1 is drawn as usual.
    np.testing.assert_array_equal(hl[100:260, 100:300], plain[100:260, 100:300])


def test_draw_marks_scales_text_with_the_image() -> None:
    small = np.zeros((270, 360, 3), np.uint8)
    big = np.zeros((1080, 1440, 3), np.uint8)
    m_s = np.zeros((270, 360), bool)
    m_s[50:200, 50:300] = True
    m_b = cv2.resize(m_s.view(np.uint8), (1440, 1080), interpolation=cv2.INTER_NEAREST) > 0
    white_s = (draw_marks(small, _props([m_s])).sum(-1) >= 600).sum()
    white_b = (draw_marks(big, _props([m_b])).sum(-1) >= 600).sum()
    assert white_b > 6 * white_s


def test_draw_marks_rejects_bad_input_and_handles_no_proposals() -> None:
    rgb = np.zeros((H, W, 3), np.uint8)
    np.testing.assert_array_equal(draw_marks(rgb, Proposals.empty(H, W)), rgb)
    with pytest.raises(ValueError):
        draw_marks(rgb.astype(np.float32), Proposals.empty(H, W))
    with pytest.raises(ValueError):
        draw_marks(rgb, _props([np.ones((10, 10), bool)]))  # masks of another size


def test_masked_crop_is_tight_and_suppresses_clutter_inside_the_box() -> None:
    rng = np.random.default_rng(2)
    rgb = rng.integers(1, 255, (H, W, 3), dtype=np.uint8)
    disc = np.zeros((H, W), np.uint8)
    cv2.circle(disc, (200, 150), 40, 1, -1)
    mask = disc > 0
    crop = masked_crop(rgb, mask, pad=8)
    assert crop.shape == (81 + 16, 81 + 16, 3)
    sub = mask[150 - 48 : 150 + 49, 200 - 48 : 200 + 49]
    np.testing.assert_array_equal(crop[sub], rgb[150 - 48 : 150 + 49, 200 - 48 : 200 + 49][sub])
    assert (crop[~sub] == 0).all()  # box corners (other objects' pixels) are suppressed
    grey = masked_crop(rgb, mask, pad=0, background=(127, 127, 127))
    assert grey.shape == (81, 81, 3) and (grey[0, 0] == 127).all()
    edge = masked_crop(rgb, _rect(0, 0, 30, 20), pad=8)  # clipped at the image border
    assert edge.shape == (28, 38, 3)
    with pytest.raises(ValueError):
        masked_crop(rgb, np.zeros((H, W), bool))


def _pinned_proposals(h: int = 90, w: int = 120) -> Proposals:
    """Ridged, concave, border-touching, tiny, split and empty masks: the shapes where label placement and
    outlines have edge cases."""
    ms = [np.zeros((h, w), np.uint8) for _ in range(11)]
    cv2.circle(ms[0], (40, 45), 25, 1, thickness=9)  # ring: a circular ridge
    ms[1][10:60, 70:110] = 1  # U shape
    ms[1][10:48, 80:100] = 0
    ms[2][70:76, 5:115] = 1  # long bar: a straight ridge
    ms[3][:, :12] = 1  # touches three image borders
    ms[4][80:, 100:] = 1  # bottom-right corner
    ms[5][3, 60] = 1  # one pixel
    ms[6][20, 20:22] = 1  # two pixels
    cv2.line(ms[7], (15, 85), (60, 55), 1, 1)  # thin diagonal
    ms[8][30:36, 55:61] = 1  # two parts
    ms[8][40:44, 90:118] = 1
    # ms[9] stays empty
    ms[10][0, :] = 1  # one border row
    return _props([x.astype(bool) for x in ms], ["object"] * (len(ms) - 1) + ["robot_arm"])


def _digest(img: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(img).tobytes()).hexdigest()[:16]


def test_label_positions_and_pixels_are_pinned_on_edge_case_masks() -> None:
    """Exact label positions and overlay pixels, recorded from the straightforward per-mask implementation
    (full-image bounding box, padded crop, distance transform, ridge point nearest the centroid) before it
    was made faster: any change to where numbers land or what is drawn fails here. The pixel digests also
    pin OpenCV's text rasterisation, so an OpenCV upgrade that changes it shows up here too."""
    props = _pinned_proposals()
    rgb = np.random.default_rng(3).integers(0, 256, (90, 120, 3), dtype=np.uint8)
    assert label_positions(props) == [(61, 58), (77, 53), (59, 72), (5, 44), (109, 84), (60, 3), (20, 20),
                                      (37, 70), (58, 33), None, (59, 0)]
    assert _digest(draw_marks(rgb, props)) == "fd74bd7fe8f3c623"
    assert _digest(draw_marks(rgb, props, highlight={2: "bin", 4: "a / b"})) == "349a25415b1bbe0d"
    # The same shapes at 720 x 540 (other text metrics, bigger distance transforms).
    big = Proposals(np.stack([cv2.resize(m.view(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
                              for m in props.masks]), props.classes, props.scores)
    assert label_positions(big) == [(386, 233), (461, 321), (359, 437), (35, 269), (659, 509), (362, 20),
                                    (125, 122), (227, 422), (348, 198), None, (359, 2)]
    big_rgb = np.random.default_rng(3).integers(0, 256, (H, W, 3), dtype=np.uint8)
    assert _digest(draw_marks(big_rgb, big, highlight={1: "ketchup bottle"})) == "8cb758ec4cadaff5"


def test_mark_layout_is_computed_once_per_proposals(monkeypatch: pytest.MonkeyPatch) -> None:
    """The VLM prompt, the studio's layers and the recorder's annotations draw the same proposals: the
    number positions are computed once for all of them, and again only for other masks."""
    import obeyed_core.marks as marks

    calls: list[tuple[int, int]] = []
    real = marks._label_position

    def counting(crop: np.ndarray, x0: int, y0: int) -> tuple[int, int]:
        calls.append((x0, y0))
        return real(crop, x0, y0)

    monkeypatch.setattr(marks, "_label_position", counting)
    props = _props([_rect(100, 100, 200, 140), np.zeros((H, W), bool), _rect(400, 200, 500, 400)])
    rgb = np.zeros((H, W, 3), np.uint8)
    first = label_positions(props)
    draw_marks(rgb, props)
    draw_marks(rgb, props, highlight={1: "ketchup bottle"})
    assert label_positions(props) == first and first[1] is None
    assert len(calls) == 2  # two non-empty masks, each placed once
    props.masks = np.stack([_rect(10, 10, 30, 30)])  # other masks: placed anew
    props.classes, props.scores, props.labels = ["object"], np.ones(1, np.float32), [None]
    assert label_positions(props) == [(19, 19)] and len(calls) == 3
    # A new Proposals over the same arrays starts with nothing computed.
    again = Proposals(props.masks, props.classes, props.scores)
    assert label_positions(again) == [(19, 19)] and len(calls) == 4


def test_draw_marks_into_a_given_array_matches_a_fresh_copy() -> None:
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    props = _props([_rect(100, 100, 300, 260), _rect(0, 200, 50, 540)])
    canvas = np.zeros((H + 30, W, 3), np.uint8)
    body = canvas[30:]
    assert draw_marks(rgb, props, highlight={2: "bin"}, out=body) is body
    np.testing.assert_array_equal(canvas[30:], draw_marks(rgb, props, highlight={2: "bin"}))
    assert not canvas[:30].any()  # nothing outside `out` is touched
    with pytest.raises(ValueError, match="out is"):
        draw_marks(rgb, props, out=np.zeros((H, W, 4), np.uint8))
    with pytest.raises(ValueError, match="overlaps"):
        draw_marks(rgb, props, out=rgb)
