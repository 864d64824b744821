"""Mask <-> RLE / polygon conversions shared by the exporters, the annotation store and the page's API.

RLE is COCO's (pycocotools): column-major run lengths starting with a run of zeros. The compressed form
(`counts` a string) goes into COCO files; the uncompressed form (`counts` a list of ints) is what the
annotation page reads and writes, because it decodes in a few lines of plain JS.

Polygons come from `cv2.findContours(RETR_CCOMP)`: each outer contour is one part and its children are
its holes. Neither YOLO-seg rows nor plain COCO polygons can hold a hole, so every hole is *bridged* into
its outer contour by a zero-width cut at the closest pair of points (the outline walks in along the cut,
round the hole and back out). A polygon filled with an even-odd rule (cv2.fillPoly, pycocotools,
ultralytics' polygon2mask) then leaves the hole empty and costs only the one-pixel cut.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from pycocotools import mask as mask_util
from scipy.spatial import cKDTree


# --- RLE ----------------------------------------------------------------------------------------------
def rle_encode(mask: np.ndarray) -> dict[str, Any]:
    """Compressed COCO RLE of an H x W mask, `counts` as a str so it goes straight into JSON."""
    m = np.asfortranarray(np.asarray(mask, dtype=bool).astype(np.uint8))
    rle = mask_util.encode(m)
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def rle_counts(mask: np.ndarray) -> list[int]:
    """Uncompressed COCO RLE counts (column-major, first run = zeros) of an H x W mask."""
    flat = np.asarray(mask, dtype=bool).ravel(order="F")
    if flat.size == 0:
        return []
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    return ([0] + runs) if flat[0] else runs


def rle_uncompressed(mask: np.ndarray) -> dict[str, Any]:
    h, w = np.asarray(mask).shape
    return {"size": [int(h), int(w)], "counts": rle_counts(mask)}


def _to_coco_rle(rle: dict[str, Any]) -> dict[str, Any]:
    h, w = (int(v) for v in rle["size"])
    counts = rle["counts"]
    if isinstance(counts, list):
        if sum(int(c) for c in counts) != h * w:
            raise ValueError(f"RLE counts sum to {sum(counts)}, expected {h} x {w} = {h * w}")
        return mask_util.frPyObjects({"size": [h, w], "counts": [int(c) for c in counts]}, h, w)
    if isinstance(counts, str):
        counts = counts.encode("ascii")
    return {"size": [h, w], "counts": counts}


def rle_decode(rle: dict[str, Any]) -> np.ndarray:
    """H x W bool mask from a COCO RLE, compressed (str/bytes counts) or uncompressed (list counts)."""
    with warnings.catch_warnings():  # pycocotools 2.0.11 under numpy 2: a harmless __array__(copy=) notice
        warnings.filterwarnings("ignore", message="__array__ implementation", category=DeprecationWarning)
        return mask_util.decode(_to_coco_rle(rle)).astype(bool)


def rle_area(rle: dict[str, Any]) -> int:
    return int(mask_util.area(_to_coco_rle(rle)))


def rle_bbox(rle: dict[str, Any]) -> list[float]:
    """COCO bbox [x, y, w, h] of the mask (pixel edges, as pycocotools computes it)."""
    return [float(v) for v in mask_util.toBbox(_to_coco_rle(rle))]


# --- polygons -----------------------------------------------------------------------------------------
@dataclass
class MaskPolygons:
    """Polygons of one mask: one per connected part, holes already bridged in (pixel-index coordinates)."""

    parts: list[np.ndarray]  # each K x 2 float64 (x, y) on the centres of boundary pixels
    dropped_pixels: int = 0  # pixels of parts too thin to outline (< 3 contour points)


def _bridge(poly: np.ndarray, other: np.ndarray) -> np.ndarray:
    """`poly` with `other` spliced in through a zero-width cut between their closest points."""
    dist, idx = cKDTree(poly).query(other)
    j = int(np.argmin(dist))
    i = int(idx[j])
    loop = np.concatenate([other[j:], other[: j + 1]])
    return np.concatenate([poly[: i + 1], loop, poly[i:]])


def mask_to_polygons(mask: np.ndarray, *, tolerance: float = 0.0) -> MaskPolygons:
    """Outer contours (8-connected parts) of `mask`, largest first, each with its holes bridged in.

    `tolerance` > 0 simplifies each contour with Douglas-Peucker (pixels); 0 keeps every corner, which
    refills to the exact mask up to the bridge cuts.
    """
    m8 = np.ascontiguousarray(np.asarray(mask, dtype=bool).astype(np.uint8))
    contours, hierarchy = cv2.findContours(m8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return MaskPolygons([])
    hier = hierarchy[0]

    def pts(k: int) -> np.ndarray:
        c = contours[k]
        if tolerance > 0:
            c = cv2.approxPolyDP(c, tolerance, True)
        return c.reshape(-1, 2).astype(np.float64)

    parts: list[tuple[float, np.ndarray]] = []
    dropped = 0
    for k in range(len(contours)):
        if hier[k][3] != -1:
            continue  # a hole: handled with its parent
        outer = pts(k)
        if len(outer) < 3:
            _, _, w, h = cv2.boundingRect(contours[k])
            dropped += max(w, h)  # a lone pixel or a straight 1-px line: no area to outline
            continue
        poly = outer
        child = hier[k][2]
        while child != -1:
            hole = pts(child)
            if len(hole) >= 3:
                poly = _bridge(poly, hole)
            child = hier[child][0]
        parts.append((float(cv2.contourArea(contours[k])), poly))
    parts.sort(key=lambda ap: -ap[0])
    return MaskPolygons([p for _, p in parts], dropped)


def join_parts(parts: Sequence[np.ndarray]) -> np.ndarray:
    """One outline through every part (zero-width bridges), so a split-up object stays one instance.

    This is what ultralytics' own COCO converter does for multi-segment objects (`merge_multi_segment`):
    one YOLO row per object, one box per object.
    """
    if not parts:
        raise ValueError("no parts to join")
    poly = np.asarray(parts[0], np.float64)
    for p in parts[1:]:
        poly = _bridge(poly, np.asarray(p, np.float64))
    return poly


def polygons_to_mask(polygons: Sequence[np.ndarray], height: int, width: int) -> np.ndarray:
    """Fill pixel-index polygons (each separately, then the union) as cv2.fillPoly does."""
    out = np.zeros((height, width), np.uint8)
    for p in polygons:
        arr = np.round(np.asarray(p, np.float64)).astype(np.int32).reshape(-1, 1, 2)
        if len(arr) >= 3:
            cv2.fillPoly(out, [arr], 1)
    return out.astype(bool)


# --- YOLO-seg rows ------------------------------------------------------------------------------------
def to_normalized(poly: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel-index polygon -> [0, 1] coordinates on the pixel centres ((x + 0.5) / W), the continuous
    convention COCO polygons and ultralytics' converters use; refilling with ultralytics' truncating
    `(xy * [W, H]).astype(int)` gives back the exact pixel indices."""
    p = (np.asarray(poly, np.float64) + 0.5) / np.array([width, height], np.float64)
    return np.clip(p, 0.0, 1.0)


def yolo_row(class_id: int, poly_normalized: np.ndarray, decimals: int = 6) -> str:
    xy = np.asarray(poly_normalized, np.float64).reshape(-1)
    if len(xy) < 6:
        raise ValueError("a YOLO-seg row needs at least 3 points")
    return f"{int(class_id)} " + " ".join(f"{v:.{decimals}f}" for v in xy)


def parse_yolo_row(line: str) -> tuple[int, np.ndarray]:
    """(class id, K x 2 normalised polygon) of one label row; ValueError when it is not one."""
    fields = line.split()
    if len(fields) < 7 or (len(fields) - 1) % 2:
        raise ValueError(f"not a YOLO-seg row (class + >= 3 points): {line[:60]!r}")
    cls = int(fields[0])
    xy = np.asarray([float(v) for v in fields[1:]], np.float64).reshape(-1, 2)
    if (xy < 0).any() or (xy > 1).any():
        raise ValueError(f"YOLO-seg coordinates outside [0, 1]: {line[:60]!r}")
    return cls, xy


def rasterize_normalized(poly_normalized: np.ndarray, height: int, width: int) -> np.ndarray:
    """Fill a normalised polygon the way ultralytics' polygon2mask does (scale, truncate, cv2.fillPoly)."""
    pts = (np.asarray(poly_normalized, np.float64) * np.array([width, height])).astype(np.int32)
    out = np.zeros((height, width), np.uint8)
    cv2.fillPoly(out, [pts.reshape(-1, 1, 2)], 1)
    return out.astype(bool)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = int(np.logical_or(a, b).sum())
    return float(np.logical_and(a, b).sum()) / union if union else 1.0
