"""The mask-correction page and its JSON API, as one FastAPI router the studio mounts.

    app.include_router(create_annotation_router(episodes_dir))

Routes (episode = the file name without ".mcap"; view = base | wrist):
  GET  /annotate                                          the page (frontend_assets/annotate/)
  GET  /annotate/assets/{file}                            its JS / CSS
  GET  /api/annotate/episodes                             catalog + reviewed / edited counts
  GET  /api/annotate/episodes/{ep}                        frames, views, per-frame status (the timeline)
  GET  /api/annotate/episodes/{ep}/frames/{i}/{view}/image   the recorded JPEG, as recorded
  GET  /api/annotate/episodes/{ep}/frames/{i}/{view}      instances (uncompressed COCO RLE), revision
  PUT  /api/annotate/episodes/{ep}/frames/{i}/{view}      save {base_revision, instances, reviewed?}
  POST /api/annotate/episodes/{ep}/frames/{i}/{view}/accept     mark reviewed (optionally with instances)
  POST /api/annotate/episodes/{ep}/frames/{i}/{view}/propagate  {n}: unreviewed suggestions for i+1..i+n
  GET  /api/annotate/episodes/{ep}/frames/{i}/{view}/history
  POST /api/annotate/export                               start an export job {format, classes, ...}
  GET  /api/annotate/export/{job}                         its progress and report

A save made from a stale revision answers 409 with {"detail": {"message", "current_revision",
"base_revision"}}; nothing is written and the page keeps the operator's edits. A save or accept answers
with the record it wrote (its revision and masks), never with a re-read another save may have replaced.
Every 422 has FastAPI's validation shape ({"detail": [{"loc", "msg", "type"}]}), the hand-raised ones
(a bad RLE, an unreadable or corrupt episode) included; 404 / 400 / 413 answer {"detail": "<reason>"}.
A body over MAX_BODY_BYTES is refused with 413 before it is parsed; a frame holds at most MAX_INSTANCES.

Why one module of ~400 lines: it is the one router of the page above, each group of routes a function of its
own; the store, the suggestions, the export and the request models are modules of their own
(obeyed_core.annotate, app/annotate_suggest.py, app/annotate_export.py, app/annotate_models.py).
"""

from __future__ import annotations

import re
import struct
import threading
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable, Coroutine
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.routing import APIRoute
from mcap.exceptions import McapError

from app.annotate_export import ExportJobs, plain_json, run_export
from app.annotate_models import (
    MAX_BODY_BYTES,
    AcceptBody,
    ExportBody,
    FrameOut,
    InstanceBody,
    JobOut,
    PropagateBody,
    SaveBody,
    ViewName,
    invalid,
    responses,
)
from app.annotate_suggest import suggest_routes
from obeyed_core.annotate.propagate import propagate
from obeyed_core.annotate.store import (
    AnnotationStore,
    ConflictError,
    FrameAnnotation,
    Instance,
    frame_annotation,
    image_size,
    saved_annotation,
)
from obeyed_core.atomic import OutsideFolderError, contained
from obeyed_core.masks import RleError, rle_decode, rle_uncompressed
from obeyed_core.record import foxglove as fg
from obeyed_core.record.reader import EpisodeReader
from obeyed_core.types import VIEWS

ROOT = Path(__file__).resolve().parent.parent
ASSETS = ROOT / "frontend_assets" / "annotate"
_NAME = re.compile(r"^[A-Za-z0-9._-]{1,120}$")
_MEDIA = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".svg": "image/svg+xml"}
#: What a damaged or foreign episode file raises while it is read.
EPISODE_READ_ERRORS = (McapError, ValueError, struct.error, zlib.error, EOFError)


# --- the route class: body size limit, damaged episodes as 422 -----------------------------------------
class _AnnotationRoute(APIRoute):
    """Refuses a body over MAX_BODY_BYTES before it is parsed (streamed, so a chunked body is counted
    too) and answers a damaged episode found while a route reads it with a 422, never a 500."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def limited(request: Request) -> Response:
            if request.method in ("PUT", "POST", "PATCH"):
                too_big = await _read_limited(request)
                if too_big:
                    return JSONResponse({"detail": too_big}, status_code=413)
            try:
                return await handler(request)
            except OutsideFolderError as e:
                return JSONResponse({"detail": str(e)}, status_code=403)
            except EPISODE_READ_ERRORS as e:
                name = request.path_params.get("name", "?")
                return JSONResponse({"detail": [{"loc": ["path", "name"], "type": "value_error",
                                                 "msg": f"episode {name!r} cannot be read: {e}"}]},
                                    status_code=422)

        return limited


async def _read_limited(request: Request) -> str:
    """Reads the body into the request (FastAPI then parses that copy); the reason when it is too big."""
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > MAX_BODY_BYTES:
        return f"request body of {declared} bytes is over the limit of {MAX_BODY_BYTES} bytes"
    chunks, total = [], 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > MAX_BODY_BYTES:
            return f"request body is over the limit of {MAX_BODY_BYTES} bytes"
        chunks.append(chunk)
    request._body = b"".join(chunks)  # starlette's cache of the body: the route's parser reads it
    return ""


# --- state of one router: readers, export jobs -------------------------------------------------------
class _Readers:
    """Open EpisodeReaders by path (re-opened when the file changes); readers are thread-safe."""

    def __init__(self, size: int = 8) -> None:
        self._lock = threading.Lock()
        self._open: OrderedDict[Path, tuple[tuple[int, int], EpisodeReader]] = OrderedDict()
        self._size = size

    def get(self, path: Path) -> EpisodeReader:
        st = path.stat()
        key = (st.st_mtime_ns, st.st_size)
        with self._lock:
            hit = self._open.get(path)
            if hit is not None and hit[0] == key:
                self._open.move_to_end(path)
                return hit[1]
            reader = EpisodeReader(path)
            self._open[path] = (key, reader)
            while len(self._open) > self._size:
                _, (_, old) = self._open.popitem(last=False)
                old.close()
            return reader


@dataclass
class _Ctx:
    episodes_dir: Path
    exports_root: Path
    readers: _Readers = field(default_factory=_Readers)
    jobs: ExportJobs = field(default_factory=ExportJobs)


@dataclass
class OpenEpisode:
    name: str
    path: Path
    reader: EpisodeReader
    store: AnnotationStore


@dataclass
class OpenFrame:
    ep: OpenEpisode
    view: ViewName
    i: int

    def size(self) -> tuple[int, int]:
        """(width, height) of the recorded view."""
        return image_size(self.ep.reader, self.view, self.i)


# --- the router ---------------------------------------------------------------------------------------
def create_annotation_router(episodes_dir: Path, *, exports_dir: Path | None = None) -> APIRouter:
    """The page at /annotate and its API under /api/annotate; exports go to `exports_dir`
    (default: an "exports" folder beside `episodes_dir`)."""
    episodes_dir = Path(episodes_dir)
    ctx = _Ctx(episodes_dir, Path(exports_dir) if exports_dir is not None else episodes_dir.parent / "exports")
    router = APIRouter(route_class=_AnnotationRoute)
    episode_dep, frame_dep = _dependencies(ctx)
    _page_routes(router)
    _episode_routes(router, ctx, episode_dep, frame_dep)
    _save_routes(router, frame_dep)
    suggest_routes(router, frame_dep, _frame_json, responses, episodes_dir.parent)  # POST .../{view}/suggest
    _export_routes(router, ctx)
    return router


def _dependencies(ctx: _Ctx) -> tuple[Callable[..., OpenEpisode], Callable[..., OpenFrame]]:
    def open_episode(name: str) -> OpenEpisode:
        path = _episode_path(ctx.episodes_dir, name)
        try:
            reader = ctx.readers.get(path)
        except (OSError, *EPISODE_READ_ERRORS) as e:
            raise invalid(["path", "name"], f"episode {name!r} is not readable: {e}") from e
        return OpenEpisode(name, path, reader, AnnotationStore(path))

    def open_frame(i: int, view: ViewName, ep: OpenEpisode = Depends(open_episode)) -> OpenFrame:  # noqa: B008
        if not 0 <= i < len(ep.reader):
            raise HTTPException(404, f"frame {i} out of range (the episode has {len(ep.reader)} frames)")
        return OpenFrame(ep, view, i)

    return open_episode, open_frame


def _episode_path(episodes_dir: Path, name: str) -> Path:
    if not _NAME.match(name):
        raise HTTPException(404, f"no episode {name!r}")
    for cand in (episodes_dir / f"{name}.mcap", episodes_dir / f"{name}.mcap.part"):
        if cand.is_file():
            try:
                contained(cand, episodes_dir)
            except OutsideFolderError as e:
                raise HTTPException(404, f"episode {name!r}: {e}") from e
            return cand
    raise HTTPException(404, f"no episode {name!r} in {episodes_dir}")


def _page_routes(router: APIRouter) -> None:
    @router.get("/annotate", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(ASSETS / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})

    @router.get("/annotate/assets/{file}", include_in_schema=False)
    def asset(file: str) -> FileResponse:
        path = (ASSETS / file).resolve()
        if not _NAME.match(file) or path.parent != ASSETS.resolve() or not path.is_file():
            raise HTTPException(404, f"no asset {file!r}")
        return FileResponse(path, media_type=_MEDIA.get(path.suffix, "application/octet-stream"),
                            headers={"Cache-Control": "no-cache"})


def _episode_routes(router: APIRouter, ctx: _Ctx, episode_dep: Callable[..., OpenEpisode],
                    frame_dep: Callable[..., OpenFrame]) -> None:
    @router.get("/api/annotate/episodes")
    def episodes() -> JSONResponse:
        return JSONResponse({"dir": str(ctx.episodes_dir), "episodes": _catalog_rows(ctx.episodes_dir)})

    @router.get("/api/annotate/episodes/{name}", responses=responses(403, 404))
    def episode(ep: OpenEpisode = Depends(episode_dep)) -> JSONResponse:  # noqa: B008
        return JSONResponse(_episode_json(ep))

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}/image", response_class=Response,
                responses={200: {"content": {"image/jpeg": {}, "image/png": {}, "image/webp": {}},
                                 "description": "the recorded image"}, **responses(404)})
    def image(fr: OpenFrame = Depends(frame_dep)) -> Response:  # noqa: B008
        msg = fr.ep.reader.step_message(f"/{fr.view}/rgb", fr.i)
        if msg is None:
            raise HTTPException(404, f"frame {fr.i} has no {fr.view} image")
        media = {"png": "image/png", "webp": "image/webp"}.get(str(msg.get("format")), "image/jpeg")
        return Response(fg.unb64(msg["data"]), media_type=media, headers={"Cache-Control": "max-age=3600"})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}", response_model=FrameOut,
                responses=responses(403, 404))
    def get_frame(fr: OpenFrame = Depends(frame_dep),  # noqa: B008
                  source: Literal["correction", "auto", "proposals", "ground_truth"] = "correction",
                  ) -> JSONResponse:
        return JSONResponse(_frame_json(fr.ep.name, frame_annotation(fr.ep.reader, fr.ep.store, fr.view, fr.i,
                                                                     source=source)))

    @router.post("/api/annotate/episodes/{name}/frames/{i}/{view}/propagate",
                 responses=responses(400, 403, 404, 413))
    def propagate_frame(body: PropagateBody, fr: OpenFrame = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        try:
            result = propagate(fr.ep.path, fr.view, fr.i, body.n, reader=fr.ep.reader)
        except ValueError as e:
            raise HTTPException(400, str(e)) from e
        return JSONResponse({"source_frame": result.source_frame, "frames": result.frames,
                             "stopped_at": result.stopped_at, "reason": result.reason,
                             "methods": {str(k): v for k, v in result.methods.items()}})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}/history", responses=responses(403, 404))
    def history(fr: OpenFrame = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        return JSONResponse({"revisions": [asdict(s) for s in fr.ep.store.history(fr.view, fr.i)]})


def _save_routes(router: APIRouter, frame_dep: Callable[..., OpenFrame]) -> None:
    @router.put("/api/annotate/episodes/{name}/frames/{i}/{view}", response_model=FrameOut,
                responses=responses(400, 403, 404, 409, 413))
    def save_frame(body: SaveBody, fr: OpenFrame = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        w, h = fr.size()
        items = _decode_instances(body.instances, w, h)
        try:
            rec = fr.ep.store.save(fr.view, fr.i, items, base_revision=body.base_revision, width=w, height=h,
                                   reviewed=body.reviewed, source="edit")
        except ConflictError as e:
            raise _conflict(e) from e
        return JSONResponse(_frame_json(fr.ep.name, saved_annotation(fr.ep.reader, rec)))

    @router.post("/api/annotate/episodes/{name}/frames/{i}/{view}/accept", response_model=FrameOut,
                 responses=responses(400, 403, 404, 409, 413))
    def accept_frame(body: AcceptBody, fr: OpenFrame = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        w, h = fr.size()
        store, view, i = fr.ep.store, fr.view, fr.i
        items = _decode_instances(body.instances, w, h) if body.instances is not None else None
        try:
            if items is not None:
                rec = store.save(view, i, items, base_revision=body.base_revision, width=w, height=h,
                                 reviewed=body.reviewed, source="accept")
            elif store.revision(view, i) > 0 or body.base_revision > 0:
                rec = store.set_reviewed(view, i, body.reviewed, base_revision=body.base_revision)
            else:  # accept the recording as it is: it becomes revision 1
                ann = frame_annotation(fr.ep.reader, store, view, i)
                rec = store.save(view, i, ann.instances, base_revision=0, width=w, height=h,
                                 reviewed=body.reviewed, source="accept")
        except ConflictError as e:
            raise _conflict(e) from e
        return JSONResponse(_frame_json(fr.ep.name, saved_annotation(fr.ep.reader, rec)))


def _export_routes(router: APIRouter, ctx: _Ctx) -> None:
    @router.post("/api/annotate/export", status_code=202, response_model=JobOut,
                 responses=responses(400, 403, 409, 413))
    def start_export(body: ExportBody) -> JSONResponse:
        name = body.name or f"seg-{body.format}-{time.strftime('%Y%m%d-%H%M%S')}"
        if not _NAME.match(name) or name.startswith("."):
            raise invalid(["body", "name"], f"export name {name!r}: use letters, digits, '.', '_' or '-'")
        out = ctx.exports_root / name
        try:
            contained(out, ctx.exports_root)
        except OutsideFolderError as e:
            raise HTTPException(403, str(e)) from e
        job = ctx.jobs.start(out)
        if job is None:
            raise HTTPException(409, {"message": f"an export to {out} is already running"})
        threading.Thread(target=run_export, args=(ctx.episodes_dir, body, job), name=f"export-{job.id}", daemon=True).start()
        return JSONResponse(job.json(), status_code=202)

    @router.get("/api/annotate/export/{job_id}", response_model=JobOut, responses=responses(404))
    def export_status(job_id: str) -> JSONResponse:
        job = ctx.jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no export job {job_id!r}")
        return JSONResponse(job.json())


# --- JSON of what the routes answer -------------------------------------------------------------------
def _catalog_rows(episodes_dir: Path) -> list[dict[str, Any]]:
    """Openable episodes with their reviewed / edited counts (corrupt ones, and ones whose annotations
    folder links out of the episodes folder, are left out; /api/episodes lists them with the reason)."""
    from obeyed_core.record.catalog import list_episodes

    if not episodes_dir.is_dir():
        return []
    rows = []
    for s in list_episodes(episodes_dir):
        if s.status == "corrupt":
            continue
        try:
            frames = {v: AnnotationStore(s.path).frames(v) for v in VIEWS}
        except OutsideFolderError:
            continue  # its annotations folder links elsewhere: its routes answer 403
        rows.append({
            "name": s.name, "frames": s.frames, "status": s.status, "scenario": s.scenario, "seed": s.seed,
            "reviewed": {v: sum(1 for st in frames[v].values() if st.reviewed) for v in VIEWS},
            "edited": {v: len(frames[v]) for v in VIEWS},
        })  # fmt: skip
    return rows


def _episode_json(ep: OpenEpisode) -> dict[str, Any]:
    reader, views = ep.reader, {}
    for v in VIEWS:
        if reader.counts.get(f"/{v}/rgb", 0) == 0:
            continue
        w, h = image_size(reader, v, 0) if len(reader) else (0, 0)
        views[v] = {"width": w, "height": h,
                    "frames": {str(i): asdict(st) for i, st in ep.store.frames(v).items()}}
    return {"name": ep.name, "frames": len(reader), "meta": plain_json(reader.meta), "views": views,
            "stamps": [round(float(t), 3) for t in reader.stamps]}


def _frame_json(episode: str, ann: FrameAnnotation) -> dict[str, Any]:
    """One frame's annotation; revision and masks both come from `ann` (one read, or the save's record)."""
    return {
        "episode": episode, "view": ann.view, "frame": ann.frame, "width": ann.width, "height": ann.height,
        "revision": ann.revision, "reviewed": ann.reviewed, "source": ann.source,
        "recorded_sources": ann.recorded_sources, "record_source": ann.record.source if ann.record else None,
        "instances": [{"id": x.id, "class": x.cls, "name": x.name, "rle": rle_uncompressed(x.mask)}
                      for x in ann.instances],
    }  # fmt: skip


def _decode_instances(items: list[InstanceBody], width: int, height: int) -> list[Instance]:
    """The body's instances as masks; a 422 naming the instance and the reason for a bad RLE or id."""
    out = []
    for k, it in enumerate(items):
        rle = {"size": list(it.rle.size), "counts": it.rle.counts}
        try:
            mask = rle_decode(rle, height=height, width=width)
        except RleError as e:
            raise invalid(["body", "instances", k, "rle"], f"instance {it.id}: {e}") from e
        out.append(Instance(it.id, it.cls, it.name.strip(), mask))
    ids = [x.id for x in out]
    if len(ids) != len(set(ids)):
        raise invalid(["body", "instances"], f"instance ids must be unique, got {ids}")
    return out


def _conflict(e: ConflictError) -> HTTPException:
    return HTTPException(409, {"message": str(e), "current_revision": e.current_revision,
                               "base_revision": e.base_revision})
