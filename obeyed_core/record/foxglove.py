"""Foxglove's JSON schemas (embedded verbatim) and ours, message builders and decoders.

Foxglove only recognises a JSON message when its channel's schema carries Foxglove's exact name
(`foxglove.CompressedImage`, `foxglove.RawImage`, ...), so every image, annotation, calibration and
transform channel uses the files under `schemas/`, copied byte for byte from github.com/foxglove/schemas (`schemas/jsonschema/`). Data Foxglove
has no schema for (joint states, actions, the grounding record, the proposals' masks) uses documented
schemas of ours under `schemas/obeyed/`, named `obeyed.*`. Binary fields are base64 strings, as
Foxglove's JSON schemas declare (`"contentEncoding": "base64"`).

Why one module of ~400 lines: it is the wire format of every message the recorder writes and the reader reads,
each builder beside its decoder, so an encoding changes in one place for both sides.
"""

from __future__ import annotations

import base64
import json
from functools import cache
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Any

import cv2
import numpy as np

from obeyed_core.marks import label_positions, mark_color
from obeyed_core.masks import pack_label_layers
from obeyed_core.types import Proposals, Selection

COMPRESSED_IMAGE = "foxglove.CompressedImage"
RAW_IMAGE = "foxglove.RawImage"
IMAGE_ANNOTATIONS = "foxglove.ImageAnnotations"
CAMERA_CALIBRATION = "foxglove.CameraCalibration"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
GROUNDING = "obeyed.Grounding"
PROPOSALS = "obeyed.Proposals"
JOINT_STATE = "obeyed.JointState"
ACTION = "obeyed.Action"
INSTRUCTION = "obeyed.Instruction"
SEGMENTATION_INFO = "obeyed.SegmentationInfo"

FOXGLOVE_SCHEMAS: tuple[str, ...] = (
    COMPRESSED_IMAGE, RAW_IMAGE, IMAGE_ANNOTATIONS, CAMERA_CALIBRATION, FRAME_TRANSFORMS,
)  # fmt: skip
OBEYED_SCHEMAS: tuple[str, ...] = (GROUNDING, PROPOSALS, JOINT_STATE, ACTION, INSTRUCTION, SEGMENTATION_INFO)
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

#: UR10e joint names (URDF), then the Robotiq 2F-85 as one binary joint (1 = closed).
JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint", "gripper",
)  # fmt: skip
#: Marks the VLM selected are drawn in this colour (RGB 0-1), every other mark in its palette colour.
SELECTED_RGBA: tuple[float, float, float, float] = (0.1, 1.0, 0.2, 1.0)


def _schema_file(name: str) -> Traversable:
    if name not in FOXGLOVE_SCHEMAS + OBEYED_SCHEMAS:
        raise KeyError(f"unknown schema {name!r}")
    ns, short = name.split(".", 1)
    root = resources.files("obeyed_core.record").joinpath("schemas")
    return root.joinpath(f"{short}.json") if ns == "foxglove" else root.joinpath("obeyed", f"{short}.json")


@cache
def schema_bytes(name: str) -> bytes:
    """The schema file exactly as stored (what goes into the MCAP Schema record)."""
    return _schema_file(name).read_bytes()


@cache
def schema(name: str) -> dict[str, Any]:
    """The parsed JSON schema of `name` (e.g. "foxglove.RawImage")."""
    return json.loads(schema_bytes(name))


# --- validation ---------------------------------------------------------------------------------------
_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,), "array": (list,), "string": (str,), "boolean": (bool,),
    "integer": (int,), "number": (int, float), "null": (type(None),),
}  # fmt: skip


def validate(message: Any, sch: dict[str, Any], path: str = "$") -> list[str]:
    """Problems of `message` against the JSON-schema subset Foxglove's and our schemas use; [] = valid.

    Stricter than JSON schema on one point, on purpose: an object key the schema does not declare is a
    problem (unless `additionalProperties` allows it), because a misspelt field is silently ignored by
    Foxglove and would only show up as a blank panel.
    """
    out: list[str] = []
    if "oneOf" in sch:
        consts = [s.get("const") for s in sch["oneOf"]]
        if message not in consts or isinstance(message, bool):
            out.append(f"{path}: {message!r} not one of {consts}")
        return out
    typ = sch.get("type")
    if typ is not None:
        types = typ if isinstance(typ, list) else [typ]
        ok = any(
            isinstance(message, _JSON_TYPES[t]) and not (t in ("integer", "number") and isinstance(message, bool))
            for t in types
        )
        if not ok:
            return [f"{path}: expected {typ}, got {type(message).__name__}"]
    if "enum" in sch and message not in sch["enum"]:
        out.append(f"{path}: {message!r} not in {sch['enum']}")
    if isinstance(message, (int, float)) and not isinstance(message, bool):
        if "minimum" in sch and message < sch["minimum"]:
            out.append(f"{path}: {message} < minimum {sch['minimum']}")
        if "maximum" in sch and message > sch["maximum"]:
            out.append(f"{path}: {message} > maximum {sch['maximum']}")
    if isinstance(message, str) and sch.get("contentEncoding") == "base64":
        try:
            base64.b64decode(message, validate=True)
        except ValueError:
            out.append(f"{path}: not base64")
    if isinstance(message, list):
        if "minItems" in sch and len(message) < sch["minItems"]:
            out.append(f"{path}: {len(message)} items < minItems {sch['minItems']}")
        if "maxItems" in sch and len(message) > sch["maxItems"]:
            out.append(f"{path}: {len(message)} items > maxItems {sch['maxItems']}")
        if "items" in sch:
            for i, item in enumerate(message):
                out += validate(item, sch["items"], f"{path}[{i}]")
    if isinstance(message, dict):
        props: dict[str, Any] = sch.get("properties", {})
        extra = sch.get("additionalProperties", not props)
        for key in sch.get("required", []):
            if key not in message:
                out.append(f"{path}: missing required field {key!r}")
        for key, value in message.items():
            if key in props:
                out += validate(value, props[key], f"{path}.{key}")
            elif isinstance(extra, dict):
                out += validate(value, extra, f"{path}.{key}")
            elif not extra:
                out.append(f"{path}: field {key!r} is not in the schema")
    return out


# --- encoding helpers ---------------------------------------------------------------------------------
def b64(data: bytes | memoryview) -> str:
    """Base64 of bytes or of a C-contiguous array's memory (`arr.data`: no copy of the array first)."""
    return base64.b64encode(data).decode("ascii")


def unb64(text: str) -> bytes:
    return base64.b64decode(text)


def stamp(log_time_ns: int) -> dict[str, int]:
    """Foxglove `time` ({sec, nsec}) of a nanosecond timestamp."""
    return {"sec": int(log_time_ns // 1_000_000_000), "nsec": int(log_time_ns % 1_000_000_000)}


def stamp_ns(t: dict[str, int]) -> int:
    return int(t["sec"]) * 1_000_000_000 + int(t["nsec"])


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(_rgb8(rgb), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


#: PNG settings (zlib level, row filter, zlib strategy) per kind of image; all lossless, they differ only in
#: CPU time and size, measured by `obeyed bench record` on grounded sim steps. The payload is zstd-chunked
#: afterwards, so what counts is the size after zstd.
#: Masked colour (the grounded image: mostly black, the rest smooth colorized depth): no row filter at zlib
#: level 3, the strongest of zlib's fast levels; 2-3x faster than level 6 for 1.5-1.7x the size after zstd.
#: ("none" is both the fastest filter and the smallest output on these images: 2x faster, 3x smaller than
#: libpng's default adaptive filter.)
PNG_MASKED_RGB: tuple[int, int, int] = (3, cv2.IMWRITE_PNG_FILTER_NONE, cv2.IMWRITE_PNG_STRATEGY_DEFAULT)
#: Label images (a few flat regions of uint16 ids): the "up" filter turns every row inside a region into
#: zeros and run-length deflate codes them; 2x faster than level 6 with no filter, 7-20 % larger.
PNG_LABELS: tuple[int, int, int] = (6, cv2.IMWRITE_PNG_FILTER_UP, cv2.IMWRITE_PNG_STRATEGY_RLE)


def encode_png(image: np.ndarray, settings: tuple[int, int, int] = PNG_MASKED_RGB) -> bytes:
    """PNG of an RGB uint8 image or a single-channel uint8 / uint16 image (lossless).

    `settings` = (zlib level, row filter, zlib strategy): PNG_MASKED_RGB or PNG_LABELS.
    """
    img = cv2.cvtColor(_rgb8(image), cv2.COLOR_RGB2BGR) if image.ndim == 3 else np.ascontiguousarray(image)
    level, row_filter, strategy = settings
    params = [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_FILTER, row_filter,
              cv2.IMWRITE_PNG_STRATEGY, strategy]
    ok, buf = cv2.imencode(".png", img, params)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def decode_image_bytes(data: bytes) -> np.ndarray:
    """JPEG / PNG bytes -> RGB uint8 (colour) or the stored single-channel array (uint8 / uint16)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("image bytes do not decode")
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB
        img = cv2.cvtColor(img, code)
    return img


def _rgb8(image: np.ndarray) -> np.ndarray:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected H x W x 3 uint8, got {image.shape} {image.dtype}")
    return np.ascontiguousarray(image)


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """Metres (float) -> uint16 millimetres, rounded; no return (0, NaN, inf, < 0.5 mm) and >= 65.5355 m -> 0."""
    d = np.asarray(depth, np.float32) * np.float32(1000.0)  # float32 is exact to 0.5 mm below 65.5 m
    with np.errstate(invalid="ignore"):
        d[~((d >= 0.5) & (d < 65535.5))] = 0.0  # also catches NaN
    return np.rint(d, out=d).astype(np.uint16)


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    return mm.astype(np.float32) * np.float32(0.001)


def seg_to_u16(seg: np.ndarray) -> np.ndarray:
    s = np.asarray(seg)
    if s.size and (int(s.min()) < 0 or int(s.max()) > 65535):
        raise ValueError(f"segmentation ids must be in 0..65535 for 16UC1, got {int(s.min())}..{int(s.max())}")
    return s.astype(np.uint16)


_PLACEHOLDER = "\x00obeyed:data\x00"
_PLACEHOLDER_JSON = json.dumps(_PLACEHOLDER).encode()


def to_json_bytes(msg: dict[str, Any]) -> bytes:
    """Compact JSON of a message. A base64 "data" field (megabytes for raw images) is spliced in rather
    than scanned by the encoder: base64 never needs escaping, and this halves the cost of a step."""
    data = msg.get("data")
    if not isinstance(data, str) or len(data) < 4096:
        return json.dumps(msg, separators=(",", ":")).encode()
    head = json.dumps({**msg, "data": _PLACEHOLDER}, separators=(",", ":")).encode()
    before, after = head.split(_PLACEHOLDER_JSON, 1)
    return b"".join((before, b'"', data.encode("ascii"), b'"', after))  # one copy of the payload, not three


# --- Foxglove messages --------------------------------------------------------------------------------
def compressed_image(t_ns: int, frame_id: str, data: bytes, fmt: str) -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "data": b64(data), "format": fmt}


_RAW_ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    "16UC1": (np.dtype("<u2"), 1), "mono16": (np.dtype("<u2"), 1), "32FC1": (np.dtype("<f4"), 1),
    "8UC1": (np.dtype("u1"), 1), "mono8": (np.dtype("u1"), 1), "rgb8": (np.dtype("u1"), 3),
    "bgr8": (np.dtype("u1"), 3), "8UC3": (np.dtype("u1"), 3), "rgba8": (np.dtype("u1"), 4),
}  # fmt: skip


def raw_image(t_ns: int, frame_id: str, image: np.ndarray, encoding: str) -> dict[str, Any]:
    """foxglove.RawImage; multi-byte encodings are little endian, as Foxglove's schema requires."""
    dtype, channels = _RAW_ENCODINGS[encoding]
    arr = np.ascontiguousarray(image, dtype=dtype)
    if arr.ndim != (2 if channels == 1 else 3):
        raise ValueError(f"{encoding}: unexpected shape {arr.shape}")
    h, w = arr.shape[:2]
    return {
        "timestamp": stamp(t_ns), "frame_id": frame_id, "width": int(w), "height": int(h),
        "encoding": encoding, "step": int(w * channels * dtype.itemsize), "data": b64(arr.data),
    }  # fmt: skip


def decode_raw_image(msg: dict[str, Any]) -> np.ndarray:
    dtype, channels = _RAW_ENCODINGS[msg["encoding"]]
    h, w, step = int(msg["height"]), int(msg["width"]), int(msg["step"])
    buf = np.frombuffer(unb64(msg["data"]), np.uint8)
    if buf.size != h * step:
        raise ValueError(f"RawImage: {buf.size} bytes, expected height * step = {h * step}")
    rows = buf.reshape(h, step)[:, : w * channels * dtype.itemsize]
    arr = np.ascontiguousarray(rows).view(dtype)
    return arr.reshape(h, w) if channels == 1 else arr.reshape(h, w, channels)


def decode_compressed_image(msg: dict[str, Any]) -> np.ndarray:
    return decode_image_bytes(unb64(msg["data"]))


def camera_calibration(t_ns: int, frame_id: str, K: np.ndarray, width: int, height: int) -> dict[str, Any]:
    """foxglove.CameraCalibration of an ideal pinhole: no distortion, R = I, P = [K | 0]."""
    K = np.asarray(K, np.float64).reshape(3, 3)
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "timestamp": stamp(t_ns), "frame_id": frame_id, "width": int(width), "height": int(height),
        "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": K.ravel().tolist(),
        "R": np.eye(3).ravel().tolist(), "P": P.ravel().tolist(),
    }  # fmt: skip


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method, stable near 180°)."""
    m = np.asarray(R, np.float64)[:3, :3]
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (m[j, i] + m[i, j]) / s
        v[k] = (m[k, i] + m[i, k]) / s
        q = (v[0], v[1], v[2], (m[k, j] - m[j, k]) / s)
    qa = np.asarray(q) / np.linalg.norm(q)
    if qa[3] < 0:
        qa = -qa
    return float(qa[0]), float(qa[1]), float(qa[2]), float(qa[3])


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def frame_transforms(t_ns: int, transforms: list[tuple[str, str, np.ndarray]]) -> dict[str, Any]:
    """foxglove.FrameTransforms of (parent, child, T_parent_child 4 x 4) triples, one message per step."""
    items = []
    for parent, child, T in transforms:
        T = np.asarray(T, np.float64)
        qx, qy, qz, qw = quaternion_xyzw(T[:3, :3])
        items.append({
            "timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
            "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
        })  # fmt: skip
    return {"transforms": items}


def transforms_from_message(msg: dict[str, Any]) -> dict[str, np.ndarray]:
    """child frame -> 4 x 4 parent-from-child, from a foxglove.FrameTransforms message."""
    out: dict[str, np.ndarray] = {}
    for tf in msg["transforms"]:
        T = np.eye(4)
        r, p = tf["rotation"], tf["translation"]
        T[:3, :3] = quaternion_to_matrix(r["x"], r["y"], r["z"], r["w"])
        T[:3, 3] = (p["x"], p["y"], p["z"])
        out[tf["child_frame_id"]] = T
    return out


def _color(rgb: tuple[float, ...], a: float = 1.0) -> dict[str, float]:
    r, g, b = (float(c) for c in rgb[:3])
    return {"r": r, "g": g, "b": b, "a": float(a)}


def _outline(mask: np.ndarray, max_points: int = 200) -> list[dict[str, float]]:
    """Outer boundary of the largest component, simplified (Douglas-Peucker), at pixel centres.

    Traced in the mask's bounding box grown by a pixel of background (the image edge stays the edge), which
    gives the full-image contours point for point without a full-image copy and scan per proposal.
    """
    m = np.ascontiguousarray(mask, dtype=bool).view(np.uint8)
    x, y, w, h = cv2.boundingRect(m)
    if w == 0:
        return []
    x0, y0 = max(x - 1, 0), max(y - 1, 0)
    crop = np.ascontiguousarray(m[y0 : y + h + 1, x0 : x + w + 1])
    contours, _ = cv2.findContours(crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x0, y0))
    if not contours:
        return []
    c = max(contours, key=cv2.contourArea)
    eps = 1.0
    poly = cv2.approxPolyDP(c, eps, True)
    while len(poly) > max_points:
        eps *= 1.5
        poly = cv2.approxPolyDP(c, eps, True)
    return [{"x": float(p[0][0]) + 0.5, "y": float(p[0][1]) + 0.5} for p in poly]


def image_annotations(
    t_ns: int, proposals: Proposals, selection: Selection | None, *, font_size: float | None = None
) -> dict[str, Any]:
    """foxglove.ImageAnnotations of a set-of-mark prompt: an outline and a number per proposal.

    Outlines use the mark's palette colour (marks.mark_color, the same as the studio overlay); marks the
    VLM selected get a thicker outline, a translucent fill and a "<mark>: <name>" label in SELECTED_RGBA.
    Numbers sit at marks.label_positions, so they match the overlay the VLM was shown.
    """
    selected: dict[int, str] = {}
    if selection is not None:
        for name, marks in selection.marks.items():
            for m in marks:
                selected.setdefault(int(m), name)
    h = proposals.masks.shape[1] if proposals.masks.ndim == 3 else 540
    fs = float(font_size or max(10.0, round(16.0 * h / 540.0)))
    points, texts = [], []
    ts = stamp(t_ns)
    for i, pos in enumerate(label_positions(proposals)):
        if pos is None:
            continue
        mark = i + 1
        sel = mark in selected
        color = SELECTED_RGBA[:3] if sel else tuple(c / 255.0 for c in mark_color(mark))
        points.append({
            "timestamp": ts, "type": 2, "points": _outline(proposals.masks[i]),
            "outline_color": _color(color), "outline_colors": [],
            "fill_color": _color(color, 0.3 if sel else 0.0), "thickness": 4.0 if sel else 2.0,
        })  # fmt: skip
        text = f"{mark}: {selected[mark]}" if sel else str(mark)
        # Foxglove anchors text at its bottom-left corner; centre it roughly on the label position.
        x = pos[0] + 0.5 - 0.3 * fs * len(text)
        y = pos[1] + 0.5 + 0.35 * fs
        texts.append({
            "timestamp": ts, "position": {"x": float(x), "y": float(y)}, "text": text, "font_size": fs,
            "text_color": _color((0.0, 0.0, 0.0) if sel else (1.0, 1.0, 1.0)),
            "background_color": _color(SELECTED_RGBA[:3] if sel else (0.0, 0.0, 0.0), 0.8),
        })  # fmt: skip
    return {"circles": [], "points": points, "texts": texts}


# --- our messages -------------------------------------------------------------------------------------
def encode_label_layers(masks: np.ndarray) -> list[bytes]:
    """N x H x W bool -> PNG uint16 label images; pixel value i + 1 = proposal i.

    Proposal masks may overlap, which one label image cannot hold, so proposals are packed greedily into
    as few layers as keep every layer overlap-free (one layer in the common case). Lossless.
    """
    return [encode_png(layer, PNG_LABELS) for layer in pack_label_layers(masks)]


def decode_label_layers(layers: list[bytes], n: int, height: int, width: int) -> np.ndarray:
    out = np.zeros((n, height, width), bool)
    for data in layers:
        lab = decode_image_bytes(data)
        if lab.shape != (height, width):
            raise ValueError(f"label layer {lab.shape} != {(height, width)}")
        ys, xs = np.nonzero((lab > 0) & (lab <= n))
        out[lab[ys, xs].astype(np.intp) - 1, ys, xs] = True
    return out


def proposals_message(t_ns: int, frame_id: str, proposals: Proposals) -> dict[str, Any]:
    n = len(proposals)
    h, w = (int(s) for s in proposals.masks.shape[1:3])
    return {
        "timestamp": stamp(t_ns), "frame_id": frame_id, "width": w, "height": h,
        "classes": list(proposals.classes), "scores": [float(s) for s in np.asarray(proposals.scores)],
        "labels": list(proposals.labels), "mask_encoding": "png16-labels",
        "mask_layers": [b64(d) for d in encode_label_layers(proposals.masks)] if n else [],
    }  # fmt: skip


def proposals_from_message(msg: dict[str, Any]) -> Proposals:
    n, h, w = len(msg["classes"]), int(msg["height"]), int(msg["width"])
    masks = decode_label_layers([unb64(s) for s in msg["mask_layers"]], n, h, w)
    return Proposals(masks, list(msg["classes"]), np.asarray(msg["scores"], np.float32), list(msg["labels"]))
