"""`obeyed serve grounding`: the perception-grounding module as an HTTP service (FastAPI, OpenAPI at /docs).

A robot-side client posts both camera frames and the instruction; the service returns the grounded views
the policy should see and the selections. Frames travel as multipart files: RGB as PNG / JPEG or `.npy`,
depth as `.npy` float32 metres (or uint16 millimetres). A `session` keeps a grounder's tracking state
between calls, so the gate works across a rollout: `reset=true` starts one (parses the instruction and
calls the VLM), later calls step it.
"""

from __future__ import annotations

import base64
import io
import json
import threading
from collections import OrderedDict
from collections.abc import Callable

import cv2
import numpy as np
from fastapi import FastAPI, File, Form, HTTPException, UploadFile
from pydantic import BaseModel, Field

from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
from obeyed_core.types import CameraFrame, GroundedObservation, Observation, SegInfo

MAX_FILE_BYTES = 32 * 1024 * 1024
MAX_SIDE = 4096
MAX_SESSIONS = 8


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


def decode_rgb(data: bytes, field: str) -> np.ndarray:
    """An RGB uint8 H x W x 3 image from PNG / JPEG bytes or an .npy array."""
    if data[:6] == b"\x93NUMPY":
        arr = _load_npy(data, field)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise HTTPException(422, f"{field}: expected uint8 H x W x 3, got {arr.dtype} {arr.shape}")
    else:
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise HTTPException(422, f"{field}: not a PNG / JPEG image nor an .npy array")
        arr = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if max(arr.shape[:2]) > MAX_SIDE or min(arr.shape[:2]) < 8:
        raise HTTPException(422, f"{field}: size {arr.shape[1]}x{arr.shape[0]} outside 8..{MAX_SIDE} px")
    return np.ascontiguousarray(arr)


def decode_depth(data: bytes, field: str, shape: tuple[int, int]) -> np.ndarray:
    arr = _load_npy(data, field)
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


def _load_npy(data: bytes, field: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any parse failure is the client's bad input
        raise HTTPException(422, f"{field}: not a readable .npy array ({e})") from e


def decode_seg(data: bytes, field: str, shape: tuple[int, int]) -> np.ndarray:
    arr = _load_npy(data, field)
    if arr.shape != shape or arr.dtype.kind not in "iu":
        raise HTTPException(422, f"{field}: expected integer ids of shape {shape}, got {arr.dtype} {arr.shape}")
    return arr.astype(np.int32)


def parse_seg_ids(text: str) -> dict[int, SegInfo]:
    try:
        raw = json.loads(text)
        return {int(k): SegInfo(str(v["name"]), v["kind"]) for k, v in raw.items()}
    except (ValueError, TypeError, KeyError, AttributeError) as e:
        raise HTTPException(422, f'seg_ids: expected JSON {{id: {{"name", "kind"}}}} ({e})') from e


def parse_matrix(text: str, shape: tuple[int, ...], field: str) -> np.ndarray:
    """A JSON array of the given shape (a 3x3 K, a 4x4 pose, a 7-vector q), finite, or a 422."""
    want = "x".join(map(str, shape))
    try:
        m = np.asarray(json.loads(text), dtype=np.float64)
    except (ValueError, TypeError) as e:
        raise HTTPException(422, f"{field}: expected a JSON {want} array of numbers ({e})") from e
    if m.shape != shape or not np.isfinite(m).all():
        raise HTTPException(422, f"{field}: expected a finite {want} array, got shape {m.shape}")
    return m


class _Sessions:
    """A small LRU of grounders keyed by session id (each one holds tracking state)."""

    def __init__(self, factory: Callable[[], PerceptionGrounder]) -> None:
        self._factory = factory
        self._items: OrderedDict[str, PerceptionGrounder] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, sid: str, *, create: bool) -> PerceptionGrounder:
        if sid in self._items:
            self._items.move_to_end(sid)
            return self._items[sid]
        if not create:
            raise HTTPException(409, f"session {sid!r} has not been started: send reset=true first")
        g = self._factory()
        self._items[sid] = g
        while len(self._items) > MAX_SESSIONS:
            _, old = self._items.popitem(last=False)
            old.close()
        return g


def _view_result(g: GroundedObservation, view: str) -> ViewResult:
    gv = g.view(view)  # type: ignore[arg-type]
    return ViewResult(selection=gv.selection.marks, confidence=gv.selection.confidence, source=gv.selection.source,
                      marks=len(gv.proposals), grounded_png=_png_b64(gv.image), policy_png=_png_b64(gv.policy_image))


def create_service(*, segmenter: str = "tabletop", vlm: str = "oracle", depth: str = "sensor",
                   config: GrounderConfig | None = None) -> FastAPI:
    """The FastAPI app; one grounder per session, all sharing the configured backends."""
    cfg = config or GrounderConfig()
    app = FastAPI(title="OBEYED grounding service",
                  description="Perception grounding (OBEYED-VLA): set-of-mark VLM selection, cross-view "
                              "matching and masked colorized depth for a VLA policy.")
    sessions = _Sessions(lambda: PerceptionGrounder(segmenter=segmenter, vlm=vlm, depth=depth, config=cfg))
    app.state.sessions = sessions

    @app.get("/healthz")
    def healthz() -> dict:
        return {"ok": True, "segmenter": segmenter, "vlm": "sim oracle" if vlm == "oracle" else vlm,
                "depth": depth, "mode": cfg.mode, "crossview": cfg.crossview}

    @app.post("/ground", response_model=GroundingResponse)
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
        ids = parse_seg_ids(seg_ids)
        frames = {}
        for view, rgb_f, depth_f, seg_f, k_s, t_s in (
                ("base", base_rgb, base_depth, base_seg, base_K, base_T_world_cam),
                ("wrist", wrist_rgb, wrist_depth, wrist_seg, wrist_K, wrist_T_world_cam)):
            rgb = decode_rgb(await _read(rgb_f, f"{view}_rgb") or b"", f"{view}_rgb")
            d_bytes = await _read(depth_f, f"{view}_depth")
            d = decode_depth(d_bytes, f"{view}_depth", rgb.shape[:2]) if d_bytes is not None else None
            s_bytes = await _read(seg_f, f"{view}_seg")
            seg = decode_seg(s_bytes, f"{view}_seg", rgb.shape[:2]) if s_bytes is not None else None
            frames[view] = CameraFrame(rgb=rgb, depth=d, K=parse_matrix(k_s, (3, 3), f"{view}_K"),
                                       T_world_cam=parse_matrix(t_s, (4, 4), f"{view}_T_world_cam"),
                                       seg=seg, seg_ids=ids if seg is not None else None)
        qv = parse_matrix(q, (7,), "q")
        obs = Observation(base=frames["base"], wrist=frames["wrist"], q=qv, instruction=instruction)
        with sessions.lock:
            grounder = sessions.get(session, create=reset)
            try:
                g = grounder.start(instruction, obs) if reset else grounder.step(obs)
            except ValueError as e:  # a backend that cannot use these frames (e.g. no depth)
                raise HTTPException(422, str(e)) from e
        return GroundingResponse(session=session, names=g.names, rejected=g.rejected, reason=g.reason,
                                 vlm=g.vlm_label, regrounded=g.regrounded, vlm_calls=g.vlm_calls,
                                 base=_view_result(g, "base"), wrist=_view_result(g, "wrist"),
                                 timings_ms=g.timings.ms)

    return app
