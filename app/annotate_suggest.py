"""Segmenter suggestions on the mask-correction page: run a chosen segmenter on a recorded frame and save
its proposals as an unreviewed suggestion.

    POST /api/annotate/episodes/{ep}/frames/{i}/{view}/suggest   {segmenter, base_revision}

The segmenter ("sim", "tabletop" or "yolo:PATH") sees the frame as it was recorded: the image, the depth,
the calibration, the camera pose and the joint angles (the tabletop segmenter labels the robot from them).
Its proposals become a new revision of the frame in the annotation store, `reviewed = false`, source
"suggested", the segmenter's spec in the record's extra, so the timeline shows them as suggestions.

A suggestion never replaces an operator's work: a frame whose current record is a human save (an edit or
an accept) answers 409, as does a `base_revision` that is no longer current (the store's own check);
nothing is written then. Earlier suggestions and propagated masks may be replaced (their revisions stay
in the history). A bad segmenter spec, a missing weights file, or a frame the segmenter cannot read
(no depth for `tabletop`, no sim segmentation for `sim`) answers 400 with the reason.

The routes are added to the annotation router by `suggest_routes`; they take its dependencies and JSON
helpers as arguments, so this module does not import app.annotate (no import cycle).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, HTTPException
from fastapi.responses import JSONResponse
from pydantic import BaseModel, BeforeValidator, Field

from obeyed_core.annotate.propagate import PROPAGATED
from obeyed_core.annotate.store import (
    ConflictError,
    FrameAnnotation,
    instances_from_proposals,
    recorded_frame,
    saved_annotation,
)
from obeyed_core.atomic import OutsideFolderError, contained
from obeyed_core.segment import Segmenter, make_segmenter
from obeyed_core.types import CameraFrame, View

#: The record source of a segmenter suggestion.
SUGGESTED = "suggested"
#: Record sources that are machine suggestions (a suggestion may replace them); anything else is a human save.
SUGGESTION_SOURCES = (SUGGESTED, PROPAGATED)
#: Segmenters kept built between requests (YOLO weights take seconds to load).
CACHED_SEGMENTERS = 4
_LAYERS = ("rgb", "depth", "seg", "calibration", "tf", "joint_states")


def _json_int(v: Any) -> Any:
    if isinstance(v, str | bool):
        raise ValueError(f"expected a JSON integer, got {type(v).__name__}")
    return v


class SuggestBody(BaseModel):

    segmenter: str = Field(min_length=1, max_length=500, description='"sim", "tabletop" or "yolo:PATH"')
    base_revision: Annotated[int, BeforeValidator(_json_int)] = Field(ge=0)


class _Segmenters:
    """Built segmenters by spec (least recently used dropped); each used by one request at a time."""

    def __init__(self, size: int = CACHED_SEGMENTERS) -> None:
        self._lock = threading.Lock()
        self._items: OrderedDict[str, tuple[Segmenter, threading.Lock]] = OrderedDict()
        self._size = size

    def get(self, spec: str) -> tuple[Segmenter, threading.Lock]:
        with self._lock:
            hit = self._items.get(spec)
            if hit is not None:
                self._items.move_to_end(spec)
                return hit
        try:
            seg = make_segmenter(spec)  # outside the lock: loading weights must not block other specs
        except Exception as e:  # noqa: BLE001 - any file the spec names may fail to load: the operator's input
            raise HTTPException(400, f"segmenter {spec!r}: {e}") from e
        with self._lock:
            item = self._items.setdefault(spec, (seg, threading.Lock()))
            while len(self._items) > self._size:
                self._items.popitem(last=False)
            return item


def recorded_camera_frame(reader: Any, frame: int, view: View) -> tuple[CameraFrame, np.ndarray | None]:
    """One recorded view as the segmenters take it (image, depth, sim segmentation, pose) and the joint angles."""
    fr = reader.frame(frame, include=_LAYERS)
    rv = fr.view(view)
    if rv.rgb is None:
        raise HTTPException(404, f"frame {frame} has no {view} image")
    if rv.seg is not None and not rv.seg_ids:  # the id map can be shadowed; the metadata keeps it
        rv.seg_ids = recorded_frame(reader, frame).view(view).seg_ids
    try:
        cam = rv.camera_frame(fr.stamp)
    except ValueError as e:
        raise HTTPException(400, f"{view} frame {frame} cannot be segmented: {e}") from e
    return cam, fr.q


def _human_save(store: Any, view: View, frame: int, base_revision: int) -> HTTPException | None:
    """A 409 when the frame's current record is an operator's save (a suggestion never replaces one)."""
    current = store.load(view, frame)
    if current is None or current.source in SUGGESTION_SOURCES:
        return None
    what = "accepted" if current.reviewed else "saved"
    return HTTPException(409, {
        "message": f"{view} frame {frame} holds an operator's {what} masks (revision {current.revision}, "
                   f"{current.source}): a suggestion never replaces them. To start over, load the "
                   "recorded masks on the page and save.",
        "current_revision": current.revision, "base_revision": base_revision})  # fmt: skip


def _check_weights_path(spec: str, root: Path) -> None:
    kind, _, arg = spec.partition(":")
    if kind != "yolo" or not arg:
        return
    try:
        contained(Path(arg).expanduser().resolve(), root.resolve())
    except OutsideFolderError as e:
        raise HTTPException(403, f"segmenter {spec!r}: weights are loaded only from under {root} (copy them "
                                 f"there, or start the studio with --episodes inside their folder)") from e


def suggest_routes(
    router: APIRouter,
    frame_dep: Callable[..., Any],
    frame_json: Callable[[str, FrameAnnotation], dict[str, Any]],
    responses: Callable[..., dict[int | str, dict[str, Any]]],
    weights_root: Path,
) -> None:
    """Add the suggestion route to the annotation `router` (its frame dependency and JSON helpers given).

    A `yolo:PATH` must lie under `weights_root` (the folder holding the episodes folder, where `obeyed train
    seg` runs usually go): loading weights unpickles them, so a request may not name any file on the machine.
    """
    segmenters = _Segmenters()

    @router.post("/api/annotate/episodes/{name}/frames/{i}/{view}/suggest",
                 responses=responses(400, 403, 404, 409, 413))
    def suggest(body: SuggestBody, fr: Any = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        spec, store, view, i = body.segmenter.strip(), fr.ep.store, fr.view, fr.i
        refused = _human_save(store, view, i, body.base_revision)
        if refused is not None:
            raise refused
        _check_weights_path(spec, weights_root)
        seg, lock = segmenters.get(spec)
        cam, q = recorded_camera_frame(fr.ep.reader, i, view)
        try:
            with lock:
                props = seg.segment(cam, q)
        except ValueError as e:
            raise HTTPException(400, f"segmenter {spec!r} cannot segment {view} frame {i}: {e}") from e
        w, h = fr.size()
        if props.masks.shape[1:] != (h, w):
            raise HTTPException(400, f"segmenter {spec!r} answered {props.masks.shape[2]} x "
                                     f"{props.masks.shape[1]} masks for a {w} x {h} frame")
        try:
            rec = store.save(view, i, instances_from_proposals(props), base_revision=body.base_revision,
                             width=w, height=h, reviewed=False, source=SUGGESTED, extra={"segmenter": spec})
        except ConflictError as e:
            raise HTTPException(409, {"message": str(e), "current_revision": e.current_revision,
                                      "base_revision": e.base_revision}) from e
        return JSONResponse({**frame_json(fr.ep.name, saved_annotation(fr.ep.reader, rec)), "segmenter": spec})
