"""Set-of-mark overlays and masked reference crops: the visual prompts the VLM reads (paper section IV).

Conventions (docs/platform-notes.md, set-of-mark conventions): a number from 1 inside every proposal mask, placed at the maximum of the
distance transform of the 1-px zero-padded mask so it lands inside concave shapes and away from image
borders; a 2-px inner outline (mask minus its erosion) and a light fill (alpha 0.15) in the mask colour;
white bold text on a dark box (alpha 0.8); a tab10 + tab20-light palette indexed by mark number, so a
mark keeps its colour from frame to frame. All work is done inside each mask's bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from obeyed_core.types import Proposals

#: matplotlib's tab10, then the light halves of tab20 (RGB).
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213),
    (196, 156, 148), (247, 182, 210), (199, 199, 199), (219, 219, 141), (158, 218, 229),
)  # fmt: skip

FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class MarkStyle:
    """Drawing parameters; the defaults follow microsoft/SoM and the authors' code (docs/platform-notes.md, set-of-mark conventions)."""

    fill_alpha: float = 0.15
    outline_px: int = 2
    box_alpha: float = 0.8
    highlight_fill_alpha: float = 0.35
    highlight_outline_px: int = 4


def mark_color(mark: int) -> tuple[int, int, int]:
    """RGB colour of a 1-based mark number."""
    return PALETTE[(mark - 1) % len(PALETTE)]


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1), exclusive ends, of a boolean mask; None when empty."""
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))
    return None if w == 0 or h == 0 else (x, y, x + w, y + h)


Box = tuple[int, int, int, int]
#: Per proposal, in mark order: its bounding box and where its number goes (both None for an empty mask).
Layout = tuple[tuple[Box | None, tuple[int, int] | None], ...]


def _label_position(crop: np.ndarray, x0: int, y0: int) -> tuple[int, int]:
    """Where the number of the mask whose bounding-box crop (bool, non-empty) starts at (x0, y0) goes: the
    maximum of the distance transform of the 1-px zero-padded crop (the image border counts as outside)."""
    pad = cv2.copyMakeBorder(np.ascontiguousarray(crop).view(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(pad, cv2.DIST_L2, cv2.DIST_MASK_5)
    # Long shapes have a ridge of equal maxima: take the ridge point nearest the mask's centroid (the first
    # in row-major order on a tie). flatnonzero + divmod gives np.nonzero's order at half its cost.
    ys, xs = np.divmod(np.flatnonzero(dist >= dist.max() - 0.5), dist.shape[1])
    mom = cv2.moments(pad, binaryImage=True)
    k = int(np.argmin((xs - mom["m10"] / mom["m00"]) ** 2 + (ys - mom["m01"] / mom["m00"]) ** 2))
    return int(x0 + xs[k] - 1), int(y0 + ys[k] - 1)


def _compute_layout(proposals: Proposals) -> Layout:
    masks = proposals.masks.astype(bool, copy=False)
    out = []
    for mask in masks:
        box = _bbox(mask)
        pos = None if box is None else _label_position(mask[box[1]:box[3], box[0]:box[2]], box[0], box[1])
        out.append((box, pos))
    return tuple(out)


def mark_layout(proposals: Proposals) -> Layout:
    """Bounding box and number position of every proposal, computed once per `Proposals` however many
    consumers draw it (the VLM prompt, the studio's layers, the recorder's annotations)."""
    return proposals.derived("marks.layout", _compute_layout)


def label_positions(proposals: Proposals) -> list[tuple[int, int] | None]:
    """(x, y) pixel where each proposal's number is drawn (None for an empty mask), in mark order."""
    return [pos for _, pos in mark_layout(proposals)]


def _text_metrics(height: int, width: int) -> tuple[float, int]:
    """Font scale and thickness that read the same at any image size (0.6 / 2 px at 540 rows)."""
    s = min(height, width) / 540.0
    return max(0.35, 0.6 * s), max(1, round(2 * s))


def _draw_label(
    out: np.ndarray,
    text: str,
    center: tuple[int, int],
    *,
    scale: float,
    thickness: int,
    box_color: tuple[int, int, int],
    box_alpha: float,
) -> None:
    """A text label centred on `center` on a translucent box, kept inside the image."""
    h, w = out.shape[:2]
    (tw, th), base = cv2.getTextSize(text, FONT, scale, thickness)
    pad = max(2, thickness + 1)
    bw, bh = tw + 2 * pad, th + base + 2 * pad
    x0 = max(0, min(center[0] - bw // 2, w - bw))  # clipped into the image (plain ints: np.clip costs more)
    y0 = max(0, min(center[1] - bh // 2, h - bh))
    x1, y1 = min(w, x0 + bw), min(h, y0 + bh)
    roi = out[y0:y1, x0:x1]
    color = np.array(box_color, np.float32)
    roi[:] = (roi.astype(np.float32) * (1.0 - box_alpha) + color * box_alpha).astype(np.uint8)
    cv2.putText(out, text, (x0 + pad, y0 + pad + th), FONT, scale, (255, 255, 255), thickness, cv2.LINE_AA)


def draw_marks(
    rgb: np.ndarray,
    proposals: Proposals,
    *,
    highlight: dict[int, str] | None = None,
    style: MarkStyle | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Set-of-mark overlay: every proposal numbered from 1; `highlight` (mark -> name) emphasised and named.

    The highlighted marks (the studio's "VLM selection" layer) get a thicker outline, a stronger fill and
    a "<mark>: <name>" label on a box in the mask colour, drawn last so they stay on top.
    `out` (H x W x 3 uint8, e.g. the image rows of a captioned canvas) receives a copy of `rgb` and the
    overlay, saving a copy of the whole image; by default a new array does. `rgb` itself is never changed.
    """
    st = style or MarkStyle()
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"draw_marks: expected H x W x 3 uint8, got {rgb.shape} {rgb.dtype}")
    if len(proposals) and proposals.masks.shape[1:] != rgb.shape[:2]:
        raise ValueError(f"draw_marks: masks {proposals.masks.shape[1:]} do not match image {rgb.shape[:2]}")
    hl = highlight or {}
    if out is None:
        out = rgb.copy()
    elif out.shape != rgb.shape or out.dtype != np.uint8:
        raise ValueError(f"draw_marks: out is {out.shape} {out.dtype}, expected {rgb.shape} uint8")
    elif np.may_share_memory(out, rgb):
        raise ValueError("draw_marks: out overlaps rgb; pass a separate array")
    else:
        np.copyto(out, rgb)
    h, w = out.shape[:2]
    scale, thickness = _text_metrics(h, w)
    masks = proposals.masks.astype(bool, copy=False)
    items = [(i + 1, box, pos, masks[i]) for i, (box, pos) in enumerate(mark_layout(proposals)) if box and pos]
    # Normal marks first, highlighted ones on top.
    items.sort(key=lambda it: it[0] in hl)
    kerns = {emph: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2)
             for emph, px in ((False, st.outline_px), (True, st.highlight_outline_px))}
    for mark, box, _, mask in items:
        emph = mark in hl
        _fill_and_outline(out, mark, box, mask, st.highlight_fill_alpha if emph else st.fill_alpha, kerns[emph],
                          grow=st.highlight_outline_px + 1)
    for mark, _, pos, _ in items:
        if mark in hl:
            text, box_color, box_alpha = f"{mark}: {hl[mark]}", mark_color(mark), 0.9
        else:
            text, box_color, box_alpha = str(mark), (0, 0, 0), st.box_alpha
        _draw_label(
            out, text, pos, scale=scale, thickness=thickness, box_color=box_color, box_alpha=box_alpha
        )
    return out


def _fill_and_outline(out: np.ndarray, mark: int, box: tuple[int, int, int, int], mask: np.ndarray, alpha: float,
                      kern: np.ndarray, *, grow: int) -> None:
    """Blend mark `mark`'s colour into `out` over `mask` at `alpha` and draw its inner outline (width of
    `kern`), working inside `box` grown by `grow` px only."""
    h, w = out.shape[:2]
    # Grow the box so the erosion sees the mask's edge; crop edges then coincide only with image edges.
    x0, y0, x1, y1 = max(0, box[0] - grow), max(0, box[1] - grow), min(w, box[2] + grow), min(h, box[3] + grow)
    m = mask[y0:y1, x0:x1]
    roi = out[y0:y1, x0:x1]
    solid = np.empty_like(roi)
    cv2.rectangle(solid, (0, 0), (x1 - x0, y1 - y0), mark_color(mark), -1)  # 6x faster than solid[:] = colour
    # Blend the whole box in C, then keep the blend only on mask pixels (no per-pixel fancy indexing).
    m8 = m.view(np.uint8)
    cv2.copyTo(cv2.addWeighted(roi, 1.0 - alpha, solid, alpha, 0.0), m8, roi)
    # Inner outline = mask minus its erosion; the border is treated as inside so masks cut by the image
    # edge get no outline along it (the edge is not the object's boundary).
    inner = cv2.erode(m8, kern, borderType=cv2.BORDER_REPLICATE)
    cv2.copyTo(solid, cv2.subtract(m8, inner), roi)


def masked_crop(
    rgb: np.ndarray, mask: np.ndarray, *, pad: int = 8, background: tuple[int, int, int] = (0, 0, 0)
) -> np.ndarray:
    """Tight crop around `mask` (+ `pad` px, clipped to the image) with every pixel outside the mask set to `background`.

    This is the paper's object-centric reference view for cross-view matching: the mask is applied inside
    the crop, so neighbouring clutter in the bounding box does not leak into the reference.
    """
    if mask.shape != rgb.shape[:2]:
        raise ValueError(f"masked_crop: mask {mask.shape} does not match image {rgb.shape[:2]}")
    box = _bbox(mask.astype(bool))
    if box is None:
        raise ValueError("masked_crop: empty mask")
    h, w = mask.shape
    x0, y0 = max(0, box[0] - pad), max(0, box[1] - pad)
    x1, y1 = min(w, box[2] + pad), min(h, box[3] + pad)
    crop = rgb[y0:y1, x0:x1].copy()
    crop[~mask[y0:y1, x0:x1].astype(bool)] = np.asarray(background, dtype=rgb.dtype)
    return crop
