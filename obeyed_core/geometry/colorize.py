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


def colorize_depth(
    depth: np.ndarray, *, metric: bool = True, range_m: tuple[float, float] = DEFAULT_RANGE_M
) -> np.ndarray:
    """H x W x 3 uint8 RGB: TURBO with near = red, far = blue; invalid depth is black."""
    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if metric:
        lo, hi = float(range_m[0]), float(range_m[1])
    elif valid.any():
        lo, hi = float(d[valid].min()), float(d[valid].max())
    else:
        lo, hi = 0.0, 1.0
    span = hi - lo if hi > lo else 1.0
    # Near = 255 (the warm end of TURBO); clip keeps out-of-range metric depth at the range ends.
    gray = np.clip((hi - np.where(valid, d, hi)) * (255.0 / span), 0.0, 255.0).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(gray, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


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
    return mask_image(colorize_depth(depth, metric=metric, range_m=range_m), keep_mask)
