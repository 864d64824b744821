"""The mask codec shared by the annotation store, the page's API, the exporters and the evals: RLE (validated
before anything is decoded), uint16 label layers, polygons, YOLO-seg rows and the one IoU.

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
MAX_COUNT = 2**32 - 1  # pycocotools holds counts as uint32


class RleError(ValueError):
    """An RLE that does not describe exactly one H x W mask; the message says what is wrong."""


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


def _rle_size(rle: Any) -> tuple[int, int]:
    size = rle.get("size") if isinstance(rle, dict) else None
    if (not isinstance(size, list | tuple) or len(size) != 2
            or not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in size)
            or min(size) < 1):
        raise RleError(f"RLE size must be [height, width], two integers >= 1; got {size!r}")
    return int(size[0]), int(size[1])


def _list_counts(counts: list[Any]) -> np.ndarray:
    if not all(isinstance(c, int | np.integer) and not isinstance(c, bool) for c in counts):
        raise RleError("RLE counts must be integers")
    if any(c < 0 for c in counts):
        raise RleError("RLE counts must not be negative")
    if any(c > MAX_COUNT for c in counts):
        raise RleError("RLE counts must be below 2^32")
    return np.asarray(counts, np.int64)


def _string_counts(counts: str | bytes) -> np.ndarray:
    """The counts of a compressed COCO string (maskApi.c rleFrString), checked as they are read: each
    count is 5-bit groups (char - 48), bit 0x20 = another group follows, bit 0x10 of the last = negative;
    from the 4th count on each is a delta on the count two before."""
    raw = np.frombuffer(counts.encode("ascii", "replace") if isinstance(counts, str) else bytes(counts),
                        np.uint8).astype(np.int64) - 48
    if raw.size == 0:
        return np.zeros(0, np.int64)
    if ((raw < 0) | (raw > 63)).any():
        raise RleError("RLE counts string holds a character outside '0'..'o'")
    last = (raw & 0x20) == 0
    if not last[-1]:
        raise RleError("RLE counts string ends inside a count")
    ends = np.flatnonzero(last)
    starts = np.concatenate([[0], ends[:-1] + 1])
    group = np.repeat(np.arange(len(ends)), ends - starts + 1)
    pos = np.arange(raw.size) - starts[group]
    if pos.max() > 6:  # 7 groups = 35 bits, more than any valid count needs
        raise RleError("RLE counts string holds a count of 2^32 or more")
    x = np.zeros(len(ends), np.int64)
    np.add.at(x, group, (raw & 0x1F) << (5 * pos))
    negative = (raw[ends] & 0x10) != 0
    x[negative] -= np.int64(1) << (5 * (pos[ends][negative] + 1))
    out = x.copy()
    if len(x) > 3:  # odd counts from the 4th on: deltas on counts[1]
        out[3::2] = x[1] + np.cumsum(x[3::2])
    if len(x) > 4:
        out[4::2] = x[2] + np.cumsum(x[4::2])
    if (out < 0).any():
        raise RleError("RLE counts must not be negative")
    if (out > MAX_COUNT).any():
        raise RleError("RLE counts must be below 2^32")
    return out


def validate_rle(rle: Any, *, height: int | None = None, width: int | None = None) -> np.ndarray:
    """The run lengths of a COCO RLE (compressed string or uncompressed list), or RleError saying why it
    is not one H x W mask: size [h, w] (and the frame's, when given), no negative count, none >= 2^32,
    counts summing to exactly h x w. Nothing is decoded before this passes, so a short string can never
    become uninitialised pixels."""
    h, w = _rle_size(rle)
    if height is not None and width is not None and (h, w) != (int(height), int(width)):
        raise RleError(f"RLE size {[h, w]} != frame {[int(height), int(width)]}")
    counts = rle.get("counts")
    if isinstance(counts, list | tuple):
        runs = _list_counts(list(counts))
    elif isinstance(counts, str | bytes):
        runs = _string_counts(counts)
    else:
        raise RleError(f"RLE counts must be a list of integers or a COCO string, got {type(counts).__name__}")
    total = int(runs.sum())
    if total != h * w:
        raise RleError(f"RLE counts sum to {total}, expected {h} x {w} = {h * w}")
    return runs


def _runs_to_mask(runs: np.ndarray, h: int, w: int) -> np.ndarray:
    values = (np.arange(len(runs)) % 2).astype(bool)  # runs alternate zeros, ones, zeros, ...
    return np.repeat(values, runs).reshape(w, h).T.copy()


def rle_decode(rle: dict[str, Any], *, height: int | None = None, width: int | None = None) -> np.ndarray:
    """H x W bool mask from a COCO RLE, compressed (str/bytes counts) or uncompressed (list counts);
    RleError when it is not a valid one, or not of the frame's size when that is given (`validate_rle`)."""
    runs = validate_rle(rle, height=height, width=width)
    h, w = _rle_size(rle)
    return _runs_to_mask(runs, h, w)


def rle_area(rle: dict[str, Any]) -> int:
    return int(validate_rle(rle)[1::2].sum())


def rle_bbox(rle: dict[str, Any]) -> list[float]:
    """COCO bbox [x, y, w, h] of the mask (pixel edges, as pycocotools computes it)."""
    m = rle_decode(rle)
    with warnings.catch_warnings():  # pycocotools 2.0.11 under numpy 2: a harmless __array__(copy=) notice
        warnings.filterwarnings("ignore", message="__array__ implementation", category=DeprecationWarning)
        return [float(v) for v in mask_util.toBbox(mask_util.encode(np.asfortranarray(m.astype(np.uint8))))]


# --- label layers -------------------------------------------------------------------------------------
def pack_label_layers(masks: np.ndarray) -> list[np.ndarray]:
    """N x H x W bool -> uint16 label images (pixel value i + 1 = mask i), as few as keep every layer
    overlap-free: mask i goes to the first layer none of its pixels is taken in (first fit).

    Which layers a pixel is taken in is kept as a bitset per pixel, so placing a mask costs its own
    pixels once, not a scan of every layer: 300 full-frame masks pack in linear time. Disjoint masks (the
    common case: one segmenter's instances) first try one layer written box by box, which gives the same
    single layer without the full-image index work per mask.
    """
    masks = np.asarray(masks, bool)
    n = len(masks)
    if n > 65535:
        raise ValueError(f"{n} masks do not fit in uint16 labels")
    single = _single_layer(masks) if n else None
    if single is not None:
        return [single]
    words = max(1, (n + 63) // 64)  # at most n layers
    taken = np.zeros((masks[0].size if n else 0, words), np.uint64)
    layers: list[np.ndarray] = []
    for i in range(n):
        idx = np.flatnonzero(masks[i])
        used = np.bitwise_or.reduce(taken[idx], axis=0) if idx.size else np.zeros(words, np.uint64)
        layer = _first_free(used)
        if layer == len(layers):
            layers.append(np.zeros(masks.shape[1:], np.uint16))
        layers[layer].reshape(-1)[idx] = i + 1
        taken[idx, layer // 64] |= np.uint64(1) << np.uint64(layer % 64)
    return layers


def _single_layer(masks: np.ndarray) -> np.ndarray | None:
    """The one label image of pairwise disjoint masks, or None at the first overlap."""
    layer = np.zeros(masks.shape[1:], np.uint16)
    for i, mask in enumerate(masks):
        x, y, w, h = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))
        crop, labels = mask[y : y + h, x : x + w], layer[y : y + h, x : x + w]
        if labels[crop].any():
            return None
        labels[crop] = i + 1
    return layer


def _first_free(used: np.ndarray) -> int:
    for word, bits in enumerate(used.tolist()):
        if bits != 2**64 - 1:
            free = ~bits & (bits + 1)  # lowest zero bit
            return word * 64 + free.bit_length() - 1
    raise AssertionError("more layers than masks")


# --- IoU ----------------------------------------------------------------------------------------------
def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two H x W masks; two empty masks score 1.0.

    Empty-vs-empty is 1.0 so that IoU stays a similarity: iou(m, m) == 1 for every mask, "nothing" agrees
    exactly with "nothing", and any non-empty mask against an empty one scores 0.0. (pycocotools answers
    0.0 for two empty masks only because it skips pairs whose boxes do not overlap.) A caller that must
    not count an empty truth as a hit checks for it first, as the grounding eval does for the wrist view.
    """
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / union if union else 1.0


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
