"""Camera maths, depth colorization + masking, and openpi's resize-with-pad."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from obeyed_core.geometry import (
    backproject,
    colorize_depth,
    grounded_image,
    intrinsics_from_fovy,
    look_at,
    mask_image,
    project,
    resize_with_pad,
)

W, H = 720, 540


def test_intrinsics_fovy_maps_half_angle_to_the_image_edge() -> None:
    K = intrinsics_from_fovy(W, H, 42.5)
    assert K[0, 0] == K[1, 1]
    # A ray at +fovy/2 below the optical axis lands on the bottom edge of the last pixel row.
    v = K[1, 1] * np.tan(np.deg2rad(42.5 / 2)) + K[1, 2]
    assert v == pytest.approx(H - 0.5)
    with pytest.raises(ValueError):
        intrinsics_from_fovy(W, H, 0.0)


def test_look_at_is_opencv_convention() -> None:
    eye, target = np.array([-0.3, -0.55, 0.85]), np.array([0.72, 0.05, 0.0])
    T = look_at(eye, target)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    K = intrinsics_from_fovy(W, H, 42.5)
    uv, z, ok = project(np.stack([target, target + [0, 0, 0.1]]), K, T, W, H)
    np.testing.assert_allclose(uv[0], [(W - 1) / 2, (H - 1) / 2], atol=1e-9)
    assert z[0] == pytest.approx(np.linalg.norm(target - eye))
    assert uv[1, 1] < uv[0, 1]  # world up is image up (y down)
    # Looking along +x with z up, world -y is image right.
    uv_r, _, _ = project(
        np.array([[1.0, -0.1, 0.5]]), K, look_at(np.array([0.0, 0, 0.5]), np.array([1.0, 0, 0.5])), W, H
    )
    assert uv_r[0, 0] > (W - 1) / 2
    assert ok.all()
    with pytest.raises(ValueError):
        look_at(np.zeros(3), np.array([0, 0, -1.0]))


@settings(max_examples=20, deadline=None)
@given(st.floats(0.2, 3.0), st.floats(-0.5, 0.5), st.integers(0, 2**31 - 1))
def test_backproject_then_project_round_trips(base: float, tilt: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    w, h = 64, 48
    K = intrinsics_from_fovy(w, h, 50.0)
    T = look_at(np.array([0.1, -0.2, 1.0]), np.array([0.8, tilt, 0.0]))
    depth = (base + rng.random((h, w))).astype(np.float32)
    depth[rng.random((h, w)) < 0.1] = 0.0
    depth[0, 0] = np.nan
    pts = backproject(depth, K, T)
    valid = np.isfinite(depth) & (depth > 0)
    assert len(pts) == valid.sum()
    uv, z, ok = project(pts, K, T, w, h)
    vs, us = np.nonzero(valid)
    np.testing.assert_allclose(uv, np.stack([us, vs], 1), atol=1e-6)
    np.testing.assert_allclose(z, depth[valid], rtol=1e-6)
    assert ok.all()


def test_backproject_mask_and_project_flags() -> None:
    K = intrinsics_from_fovy(32, 24, 60.0)
    T = np.eye(4)
    depth = np.ones((24, 32), np.float32)
    mask = np.zeros((24, 32), bool)
    mask[5, 7] = True
    pts = backproject(depth, K, T, mask)
    np.testing.assert_allclose(pts, [[(7 - K[0, 2]) / K[0, 0], (5 - K[1, 2]) / K[1, 1], 1.0]])
    uv, z, ok = project(np.array([[0, 0, 1.0], [0, 0, -1.0], [100.0, 0, 1.0]]), K, T, 32, 24)
    assert ok.tolist() == [True, False, False]
    assert np.isnan(uv[1]).all() and z[1] == -1.0
    with pytest.raises(ValueError):
        backproject(depth, K, T, np.ones((2, 2), bool))


def test_colorize_metric_near_is_warm_fixed_range_and_invalid_black() -> None:
    d = np.array([[0.2, 1.8, 0.0, np.nan, 5.0]], np.float32)
    c = colorize_depth(d)
    assert c.dtype == np.uint8 and c.shape == (1, 5, 3)
    assert c[0, 0, 0] > c[0, 0, 2]  # near: red over blue
    assert c[0, 1, 2] > c[0, 1, 0]  # far: blue over red
    assert (c[0, 2] == 0).all() and (c[0, 3] == 0).all()
    # Fixed range: a pixel's colour does not depend on the rest of the frame.
    d2 = np.full((1, 5), 1.0, np.float32)
    d2[0, 0] = 0.2
    np.testing.assert_array_equal(colorize_depth(d2)[0, 0], c[0, 0])
    np.testing.assert_array_equal(c[0, 4], colorize_depth(np.array([[2.0]], np.float32))[0, 0])  # clipped
    # A different range changes it.
    assert not np.array_equal(colorize_depth(d, range_m=(0.0, 1.0))[0, 0], c[0, 0])


def test_colorize_relative_is_per_frame_min_max() -> None:
    rng = np.random.default_rng(0)
    d = (1.0 + rng.random((20, 30))).astype(np.float32)
    a = colorize_depth(d, metric=False)
    np.testing.assert_array_equal(a, colorize_depth(d * 7.0 + 0.0, metric=False))  # scale-invariant
    i_near, i_far = np.unravel_index(np.argmin(d), d.shape), np.unravel_index(np.argmax(d), d.shape)
    assert a[i_near][0] > a[i_near][2] and a[i_far][2] > a[i_far][0]
    assert (a.reshape(-1, 3).sum(1) > 0).all()


def test_mask_image_and_grounded_modes() -> None:
    rng = np.random.default_rng(1)
    rgb = rng.integers(1, 255, (40, 50, 3), dtype=np.uint8)
    depth = (0.5 + rng.random((40, 50))).astype(np.float32)
    keep = np.zeros((40, 50), bool)
    keep[10:20, 5:30] = True
    m = mask_image(rgb, keep)
    assert (m[~keep] == 0).all()
    np.testing.assert_array_equal(m[keep], rgb[keep])
    np.testing.assert_array_equal(grounded_image(rgb, depth, keep, mode="rgb"), m)
    g = grounded_image(rgb, depth, keep)
    np.testing.assert_array_equal(g, mask_image(colorize_depth(depth), keep))
    assert (g[keep].sum(1) > 0).all()
    with pytest.raises(ValueError):
        grounded_image(rgb, None, keep)
    with pytest.raises(ValueError):
        mask_image(rgb, keep[:10])


def test_resize_with_pad_landscape_matches_openpi_layout() -> None:
    img = np.full((H, W, 3), 200, np.uint8)
    img[:, : W // 2] = 50
    out = resize_with_pad(img, 224, 224)
    assert out.shape == (224, 224, 3) and out.dtype == np.uint8
    # 720x540 -> 224x168, pasted at row int((224 - 168) / 2) = 28.
    assert (out[:28] == 0).all() and (out[196:] == 0).all()
    expected = np.asarray(Image.fromarray(img).resize((224, 168), resample=Image.Resampling.BILINEAR))
    np.testing.assert_array_equal(out[28:196], expected)
    assert out[100, 10, 0] == 50 and out[100, 210, 0] == 200


def test_resize_with_pad_portrait_odd_padding_batch_and_identity() -> None:
    img = np.full((300, 101, 3), 90, np.uint8)  # ratio 300/224: 75 columns, left pad int(149 / 2) = 74
    out = resize_with_pad(img, 224, 224)
    assert (out[:, :74] == 0).all() and (out[:, 149:] == 0).all() and (out[:, 74:149] == 90).all()
    batch = np.stack([img, img])[None]
    ob = resize_with_pad(batch, 224, 224)
    assert ob.shape == (1, 2, 224, 224, 3)
    np.testing.assert_array_equal(ob[0, 1], out)
    same = np.zeros((224, 224, 3), np.uint8)
    assert resize_with_pad(same, 224, 224) is same
    with pytest.raises(TypeError):
        resize_with_pad(img.astype(np.float32), 224, 224)
