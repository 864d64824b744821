"""Depth colorization and masking: the images the policy actually sees (paper section IV, "Geometric Grounding").

Colormap: OpenCV's TURBO (a high-dynamic-range rainbow), reversed so that near is warm (red) and far is
cool (blue). Metric depth uses a fixed range (0-2 m by default, as the authors' code) so colours mean the
same distance in every frame; relative depth has no units, so it is stretched per frame (min-max).
Pixels with no depth (0 / NaN / inf) are black, like everything outside the kept mask.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

GroundingMode = Literal["depth", "rgb"]
DEFAULT_RANGE_M: tuple[float, float] = (0.0, 2.0)


def _turbo_lut() -> np.ndarray:
    """256 x 3 uint8 RGB of OpenCV's TURBO, index 255 = warm end."""
    bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_TURBO)
    return np.ascontiguousarray(bgr[:, 0, ::-1])


TURBO_RGB = _turbo_lut()


def depth_range(depth: np.ndarray, *, metric: bool, range_m: tuple[float, float]) -> tuple[float, float]:
    """The colormap's (near, far) ends: fixed for metric depth, the frame's own min-max for relative depth."""
    if metric:
        return float(range_m[0]), float(range_m[1])
    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        return 0.0, 1.0
    return float(d[valid].min()), float(d[valid].max())


def colorize_depth(
    depth: np.ndarray,
    *,
    metric: bool = True,
    range_m: tuple[float, float] = DEFAULT_RANGE_M,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """H x W x 3 uint8 RGB: TURBO with near = red, far = blue; invalid depth is black.

    With `mask`, only those pixels are coloured (the rest black): the same result as colorizing then
    masking, without paying for the pixels the policy never sees. Relative depth is still stretched over
    the whole frame.
    """
    d = np.asarray(depth, np.float32)
    lo, hi = depth_range(d, metric=metric, range_m=range_m)
    span = hi - lo if hi > lo else 1.0
    out = np.zeros((*d.shape, 3), np.uint8)
    if mask is not None:
        if mask.shape != d.shape:
            raise ValueError(f"colorize_depth: mask {mask.shape} does not match depth {d.shape}")
        idx = np.flatnonzero(mask)
        vals = d.reshape(-1)[idx]
    else:
        idx, vals = None, d.reshape(-1)
    valid = np.isfinite(vals) & (vals > 0)
    # Near = 255 (the warm end of TURBO); clip keeps out-of-range metric depth at the range ends.
    gray = np.clip((hi - np.where(valid, vals, hi)) * (255.0 / span), 0.0, 255.0).astype(np.uint8)
    rgb = TURBO_RGB[gray]
    rgb[~valid] = 0
    flat = out.reshape(-1, 3)
    if idx is None:
        flat[:] = rgb
    else:
        flat[idx] = rgb
    return out


def mask_image(image: np.ndarray, keep_mask: np.ndarray) -> np.ndarray:
    """Copy of `image` with everything outside `keep_mask` black (the paper's clutter suppression)."""
    if keep_mask.shape != image.shape[:2]:
        raise ValueError(f"mask_image: mask {keep_mask.shape} does not match image {image.shape[:2]}")
    out = np.zeros_like(image)
    keep = keep_mask.astype(bool)
    out[keep] = image[keep]
    return out


def grounded_image(
    rgb: np.ndarray,
    depth: np.ndarray | None,
    keep_mask: np.ndarray,
    *,
    mode: GroundingMode = "depth",
    metric: bool = True,
    range_m: tuple[float, float] = DEFAULT_RANGE_M,
) -> np.ndarray:
    """The policy image of one view: masked colorized depth, or masked RGB for the RGB-only ablation.

    Colorize first, then mask, in the paper's order: relative depth is stretched over the whole frame.
    """
    if mode == "rgb":
        return mask_image(rgb, keep_mask)
    if mode != "depth":
        raise ValueError(f"grounded_image: unknown mode '{mode}', expected 'depth' or 'rgb'")
    if depth is None:
        raise ValueError("grounded_image: depth mode needs a depth image")
    return colorize_depth(depth, metric=metric, range_m=range_m, mask=keep_mask.astype(bool))
