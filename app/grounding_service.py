"""`obeyed serve grounding`: the perception-grounding module as an HTTP service (FastAPI, OpenAPI at /docs).

A robot-side client posts both camera frames and the instruction; the service returns the grounded views
the policy should see and the selections. Frames travel as multipart files: RGB as PNG / JPEG or `.npy`,
depth as `.npy` float32 metres (or uint16 millimetres). A `session` keeps one rollout's tracking state
between calls, so the gate works across a rollout: `reset=true` starts one (parses the instruction and
calls the VLM), later calls step it.

The backends (segmenter, VLM, depth) are built once, when the service is created: a bad spec fails there,
and `--vlm hf:PATH` loads its model once for every session. Grounding runs in a worker thread (one request
at a time, since the backends are shared), so the event loop keeps answering `/healthz` and new uploads.

Limits, checked before any work: the body and each field have a byte limit and unknown fields are refused
while the body streams in; image sizes are read from the PNG / JPEG / .npy header and refused over
`MAX_SIDE` or `MAX_PIXELS` before decoding; JSON fields nested deeper than `MAX_JSON_DEPTH` are refused.

Why one module of ~400 lines: it is one service; its upload decoders exist for these limits (sizes read from
headers before decoding, bounded JSON) and are tested through its routes. The byte limits shared with the
other upload routes are in app/upload_limits.py.
"""

from __future__ import annotations

import base64
import io
import json
import re
import struct
import threading
from collections import OrderedDict
from typing import Any

import cv2
import numpy as np
from fastapi import FastAPI, File, Form, HTTPException, UploadFile
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from app.errors import install_error_handlers
from app.security import Access, install
from app.upload_limits import UploadLimits
from obeyed_core.geometry.depth import DepthBackend, make_depth
from obeyed_core.grounded_json import grounded_to_dict
from obeyed_core.pipeline import GrounderConfig, GroundingSession, PerceptionGrounder
from obeyed_core.segment import Segmenter, make_segmenter
from obeyed_core.types import CameraFrame, GroundedObservation, Observation, SegInfo
from obeyed_core.vlm import VlmClient, make_vlm
from obeyed_core.vlm.base import VlmError

MAX_SIDE = 4096
MAX_PIXELS = 4096 * 2304  # a 4K frame; what one view may hold, read from the header before decoding
MAX_FILE_BYTES = 48 * 1024 * 1024  # MAX_PIXELS float32 depth as .npy, plus its header
MAX_TEXT_BYTES = 64 * 1024  # a JSON matrix or seg_ids map; the instruction is limited to 500 characters
MAX_JSON_DEPTH = 4  # seg_ids {id: {name, kind}} is 2 deep, a 4x4 matrix 2: more is not one of these fields
MAX_SESSIONS = 8
FILE_FIELDS = ("base_rgb", "wrist_rgb", "base_depth", "wrist_depth", "base_seg", "wrist_seg")
TEXT_FIELDS = ("instruction", "base_K", "wrist_K", "base_T_world_cam", "wrist_T_world_cam", "seg_ids", "q",
               "session", "reset")
MAX_BODY_BYTES = len(FILE_FIELDS) * MAX_FILE_BYTES + len(TEXT_FIELDS) * MAX_TEXT_BYTES


class ViewResult(BaseModel):
    selection: dict[str, list[int]] = Field(description="task object name -> mark ids (1-based) in this view")
    confidence: dict[str, float] = Field(default_factory=dict)
    source: str
    marks: int = Field(description="number of proposals (valid mark ids are 1..marks)")
    grounded_png: str = Field(description="base64 PNG: masked colorized depth (or masked RGB)")
    policy_png: str = Field(description="base64 PNG: the 224 x 224 policy image (openpi resize-with-pad)")


class GroundingResponse(BaseModel):
    session: str
    names: list[str]
    rejected: bool
    reason: str
    vlm: str
    regrounded: bool
    vlm_calls: int
    base: ViewResult
    wrist: ViewResult
    timings_ms: dict[str, float]
    gate_reason: str = Field("", description="why the re-grounding gate fired this call, or empty")
    gate_state: dict[str, str] = Field(default_factory=dict,
                                       description="view -> regrounded | tracked | lost (a grounded object unseen)")
    lost_names: dict[str, list[str]] = Field(default_factory=dict,
                                             description="view -> task names whose grounded tracks are unseen")


class HealthResponse(BaseModel):
    ok: bool = Field(description="true once the backends are built (the service answers only then)")
    ready: bool
    segmenter: str
    vlm: str
    depth: str
    mode: str
    crossview: str


class ErrorResponse(BaseModel):
    detail: str = Field(description="what was wrong with the request and how to fix it")


class ValidationErrorResponse(BaseModel):
    detail: str | list[dict[str, Any]] = Field(
        description="a sentence naming the field, or FastAPI's list of field errors")


_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "Host not allowed, or a malformed multipart body"},
    401: {"model": ErrorResponse, "description": "access token missing or wrong (servers bound beyond loopback)"},
    409: {"model": ErrorResponse, "description": "reset=false for a session that was never started"},
    413: {"model": ErrorResponse, "description": "body, field or image over its limit (checked before decoding)"},
    422: {"model": ValidationErrorResponse, "description": "a field is missing, unreadable or the wrong shape"},
    502: {"model": ErrorResponse, "description": "the VLM backend failed to answer"},
}


def _png_b64(img: np.ndarray) -> str:
    ok, enc = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise HTTPException(500, "could not encode the grounded image")
    return base64.b64encode(enc.tobytes()).decode()


async def _read(upload: UploadFile | None, field: str) -> bytes | None:
    if upload is None:
        return None
    data = await upload.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise HTTPException(413, f"{field}: larger than {MAX_FILE_BYTES // (1024 * 1024)} MB")
    if not data:
        raise HTTPException(422, f"{field}: empty file")
    return data


def _check_size(w: int, h: int, field: str, *, min_side: int = 8) -> None:
    if w * h > MAX_PIXELS or max(w, h) > MAX_SIDE:
        raise HTTPException(413, f"{field}: image size {w}x{h} over the limit ({MAX_SIDE} px a side, "
                                 f"{MAX_PIXELS:,} pixels); send a smaller frame")
    if min(w, h) < min_side:
        raise HTTPException(422, f"{field}: image size {w}x{h} below {min_side} px a side")


def image_header_size(data: bytes, field: str) -> tuple[int, int]:
    """(width, height) of PNG / JPEG bytes from the header alone (the PNG IHDR chunk, the JPEG SOF marker)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    if data[:2] == b"\xff\xd8":
        size = _jpeg_size(data)
        if size is not None:
            return size
        raise HTTPException(422, f"{field}: a JPEG without a readable frame header")
    raise HTTPException(422, f"{field}: not a PNG / JPEG image nor an .npy array")


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        i += 2 + struct.unpack(">H", data[i + 2 : i + 4])[0]
    return None


def decode_rgb(data: bytes, field: str) -> np.ndarray:
    """An RGB uint8 H x W x 3 image from PNG / JPEG bytes or an .npy array; sizes checked before decoding."""
    if data[:6] == b"\x93NUMPY":
        arr = _load_npy(data, field, image=True)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise HTTPException(422, f"{field}: expected uint8 H x W x 3, got {arr.dtype} {arr.shape}")
        _check_size(arr.shape[1], arr.shape[0], field)
        return np.ascontiguousarray(arr)
    w, h = image_header_size(data, field)
    _check_size(w, h, field)
    try:
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as e:
        raise HTTPException(422, f"{field}: the image does not decode ({e.err})") from e
    if bgr is None or bgr.shape[:2] != (h, w):
        raise HTTPException(422, f"{field}: the {w}x{h} image does not decode (truncated or corrupt)")
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def decode_depth(data: bytes, field: str, shape: tuple[int, int]) -> np.ndarray:
    arr = _load_npy(data, field, image=True)
    if arr.shape != shape:
        raise HTTPException(422, f"{field}: shape {arr.shape} does not match the RGB image {shape}")
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / 1000.0
    if arr.dtype not in (np.float32, np.float64):
        raise HTTPException(422, f"{field}: expected float32 metres or uint16 millimetres, got {arr.dtype}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise HTTPException(422, f"{field}: depth must be finite and >= 0 (0 = no return)")
    return arr


def _npy_header(data: bytes, field: str) -> tuple[tuple[int, ...], np.dtype]:
    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(f)
    except Exception as e:  # noqa: BLE001 - any header failure is the client's bad input
        raise HTTPException(422, f"{field}: not a readable .npy array ({e})") from e
    return shape, dtype


def _load_npy(data: bytes, field: str, *, image: bool = False) -> np.ndarray:
    """An .npy array; its header's shape and dtype are checked first, so a lying header costs nothing."""
    shape, dtype = _npy_header(data, field)
    if dtype.hasobject or not shape or len(shape) > 3:
        raise HTTPException(422, f"{field}: expected a numeric H x W (x C) array, got {dtype} {shape}")
    if image:
        _check_size(shape[1] if len(shape) > 1 else 1, shape[0], field, min_side=1)
    if int(np.prod(shape)) * dtype.itemsize > len(data):
        raise HTTPException(422, f"{field}: the .npy header promises {shape} {dtype} but the file is shorter")
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any parse failure is the client's bad input
        raise HTTPException(422, f"{field}: not a readable .npy array ({e})") from e


def decode_seg(data: bytes, field: str, shape: tuple[int, int]) -> np.ndarray:
    arr = _load_npy(data, field, image=True)
    if arr.shape != shape or arr.dtype.kind not in "iu":
        raise HTTPException(422, f"{field}: expected integer ids of shape {shape}, got {arr.dtype} {arr.shape}")
    return arr.astype(np.int32)


_JSON_STRUCT = re.compile(r'[\[\]{}"\\]')


def loads_bounded(text: str, field: str) -> Any:
    """json.loads after checking the nesting depth (no RecursionError on `[` x 100,000)."""
    depth, in_str, escaped_at = 0, False, -2
    for m in _JSON_STRUCT.finditer(text):
        i, c = m.start(), m.group()
        if in_str:
            if escaped_at == i - 1:
                escaped_at = -2
            elif c == "\\":
                escaped_at = i
            elif c == '"':
                in_str = False
        elif c == '"':
            in_str = True
        elif c in "[{":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                raise HTTPException(422, f"{field}: JSON nested deeper than {MAX_JSON_DEPTH} levels")
        else:
            depth -= 1
    try:
        return json.loads(text)
    except ValueError as e:
        raise HTTPException(422, f"{field}: not valid JSON ({e})") from e


def parse_seg_ids(text: str) -> dict[int, SegInfo]:
    raw = loads_bounded(text, "seg_ids")
    try:
        return {int(k): SegInfo(str(v["name"]), v["kind"]) for k, v in raw.items()}
    except (ValueError, TypeError, KeyError, AttributeError) as e:
        raise HTTPException(422, f'seg_ids: expected JSON {{id: {{"name", "kind"}}}} ({e})') from e


def parse_matrix(text: str, shape: tuple[int, ...], field: str) -> np.ndarray:
    """A JSON array of the given shape (a 3x3 K, a 4x4 pose, a 7-vector q), finite, or a 422."""
    want = "x".join(map(str, shape))
    raw = loads_bounded(text, field)
    try:
        m = np.asarray(raw, dtype=np.float64)
    except (ValueError, TypeError, OverflowError) as e:
        raise HTTPException(422, f"{field}: expected a JSON {want} array of numbers ({e})") from e
    if m.shape != shape or not np.isfinite(m).all():
        raise HTTPException(422, f"{field}: expected a finite {want} array, got shape {m.shape}")
    return m


class _Sessions:
    """A small LRU of per-rollout grounding sessions keyed by session id, all over the service's one grounder."""

    def __init__(self, grounder: PerceptionGrounder) -> None:
        self.grounder = grounder
        self._items: OrderedDict[str, GroundingSession] = OrderedDict()
        #: One grounding at a time: the backends (a loaded model, a CUDA context) are shared.
        self.lock = threading.Lock()

    def get(self, sid: str, *, reset: bool, instruction: str) -> GroundingSession:
        """The session `sid`; `reset` begins it afresh (parse + ground on its first step)."""
        if reset:
            self._items[sid] = self.grounder.begin(instruction)
            while len(self._items) > MAX_SESSIONS:
                self._items.popitem(last=False)
        elif sid not in self._items:
            raise HTTPException(409, f"session {sid!r} has not been started: send reset=true first")
        self._items.move_to_end(sid)
        return self._items[sid]


def _response(session: str, g: GroundedObservation) -> GroundingResponse:
    """The answer: the grounding result as the one serialiser writes it, plus each view's images as PNG."""
    d = grounded_to_dict(g)
    views = {v: ViewResult(selection=vd["marks"], confidence=vd["confidence"], source=vd["source"],
                           marks=vd["proposals"], grounded_png=_png_b64(g.view(v).image),
                           policy_png=_png_b64(g.view(v).policy_image)) for v, vd in d["views"].items()}
    return GroundingResponse(session=session, names=d["names"], rejected=d["rejected"], reason=d["reason"],
                             vlm=d["vlm_label"], regrounded=d["regrounded"], vlm_calls=d["vlm_calls"],
                             base=views["base"], wrist=views["wrist"], timings_ms=d["timings_ms"],
                             gate_reason=d["gate_reason"], gate_state=d["gate_state"], lost_names=d["lost_names"])


def _label(backend: Any, spec: Any) -> str:
    return spec if isinstance(spec, str) else str(getattr(backend, "name", None) or type(backend).__name__)


def _limits() -> dict[str, int]:
    return {**dict.fromkeys(FILE_FIELDS, MAX_FILE_BYTES), **dict.fromkeys(TEXT_FIELDS, MAX_TEXT_BYTES)}


def create_service(*, segmenter: Segmenter | str = "tabletop", vlm: VlmClient | str = "oracle",
                   depth: DepthBackend | str = "sensor", config: GrounderConfig | None = None,
                   access: Access | None = None) -> FastAPI:
    """The FastAPI app. Builds the backends now (a bad spec raises ValueError / FileNotFoundError here);
    one grounder for the service, one grounding session per client session over it. `access`: token and
    Host rules (default: loopback only)."""
    cfg = config or GrounderConfig()
    seg_b = make_segmenter(segmenter) if isinstance(segmenter, str) else segmenter
    vlm_b = make_vlm(vlm) if isinstance(vlm, str) else vlm
    depth_b = make_depth(depth) if isinstance(depth, str) else depth
    grounder = PerceptionGrounder(segmenter=seg_b, vlm=vlm_b, depth=depth_b, config=cfg)  # checks mode, crossview
    app = FastAPI(title="OBEYED grounding service",
                  description="Perception grounding (OBEYED-VLA): set-of-mark VLM selection, cross-view "
                              "matching and masked colorized depth for a VLA policy.")
    install_error_handlers(app)  # a NaN in a body is a 422 that serialises, not a 500
    sessions = _Sessions(grounder)
    app.state.sessions = sessions
    health = HealthResponse(ok=True, ready=True, segmenter=_label(seg_b, segmenter),
                            vlm=vlm_b.label, depth=_label(depth_b, depth), mode=cfg.mode, crossview=cfg.crossview)

    @app.get("/healthz", response_model=HealthResponse, responses={k: _ERRORS[k] for k in (400, 401)})
    def healthz() -> HealthResponse:
        return health

    _add_ground_route(app, sessions)
    app.add_middleware(UploadLimits, path="/ground", limits=_limits(), max_body=MAX_BODY_BYTES)
    install(app, access)
    return app


def _frames(raw: dict[str, bytes | None], texts: dict[str, str]) -> Observation:
    """Decode and check every field (in a worker thread: PNG decoding is real work)."""
    ids = parse_seg_ids(texts["seg_ids"])
    frames = {}
    for view in ("base", "wrist"):
        rgb = decode_rgb(raw[f"{view}_rgb"] or b"", f"{view}_rgb")
        d_bytes, s_bytes = raw[f"{view}_depth"], raw[f"{view}_seg"]
        d = decode_depth(d_bytes, f"{view}_depth", rgb.shape[:2]) if d_bytes is not None else None
        seg = decode_seg(s_bytes, f"{view}_seg", rgb.shape[:2]) if s_bytes is not None else None
        frames[view] = CameraFrame(rgb=rgb, depth=d, K=parse_matrix(texts[f"{view}_K"], (3, 3), f"{view}_K"),
                                   T_world_cam=parse_matrix(texts[f"{view}_T_world_cam"], (4, 4),
                                                            f"{view}_T_world_cam"),
                                   seg=seg, seg_ids=ids if seg is not None else None)
    qv = parse_matrix(texts["q"], (7,), "q")
    return Observation(base=frames["base"], wrist=frames["wrist"], q=qv, instruction=texts["instruction"])


def _ground_blocking(sessions: _Sessions, raw: dict[str, bytes | None], texts: dict[str, str], session: str,
                     reset: bool) -> GroundingResponse:
    obs = _frames(raw, texts)
    with sessions.lock:
        grounding = sessions.get(session, reset=reset, instruction=texts["instruction"])
        try:
            g = grounding.step(obs)
        except VlmError as e:
            raise HTTPException(502, f"the VLM failed: {e}") from e
        except ValueError as e:  # a backend that cannot use these frames (e.g. no depth)
            raise HTTPException(422, str(e)) from e
    return _response(session, g)


def _add_ground_route(app: FastAPI, sessions: _Sessions) -> None:
    @app.post("/ground", response_model=GroundingResponse, responses=_ERRORS)
    async def ground(
        instruction: str = Form(..., min_length=1, max_length=500),
        base_rgb: UploadFile = File(..., description="PNG / JPEG or .npy uint8 HxWx3"),
        wrist_rgb: UploadFile = File(...),
        base_K: str = Form(..., description="JSON 3x3 intrinsics"),
        wrist_K: str = Form(...),
        base_T_world_cam: str = Form(..., description="JSON 4x4 world-from-camera, OpenCV convention"),
        wrist_T_world_cam: str = Form(...),
        base_depth: UploadFile | None = File(None, description=".npy float32 metres or uint16 mm"),
        wrist_depth: UploadFile | None = File(None),
        base_seg: UploadFile | None = File(None, description="sim only: .npy int32 ground-truth instance ids"),
        wrist_seg: UploadFile | None = File(None),
        seg_ids: str = Form("{}", description='sim only: JSON {id: {"name", "kind"}} for the seg images'),
        q: str = Form("[0, 0, 0, 0, 0, 0, 0]", description="JSON 7: six joint angles (rad) + gripper"),
        session: str = Form("default", max_length=64),
        reset: bool = Form(True, description="start a new rollout (parse + ground) instead of stepping"),
    ) -> GroundingResponse:
        uploads = {"base_rgb": base_rgb, "wrist_rgb": wrist_rgb, "base_depth": base_depth,
                   "wrist_depth": wrist_depth, "base_seg": base_seg, "wrist_seg": wrist_seg}
        raw = {k: await _read(u, k) for k, u in uploads.items()}
        texts = {"instruction": instruction, "base_K": base_K, "wrist_K": wrist_K, "seg_ids": seg_ids, "q": q,
                 "base_T_world_cam": base_T_world_cam, "wrist_T_world_cam": wrist_T_world_cam}
        # Segmentation and the VLM run in a worker thread: the event loop stays free for /healthz.
        return await run_in_threadpool(_ground_blocking, sessions, raw, texts, session, reset)
