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
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import threading
import time
import uuid
import zlib
from collections import OrderedDict
from collections.abc import Callable, Coroutine
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.routing import APIRoute
from mcap.exceptions import McapError
from pydantic import BaseModel, BeforeValidator, Field, StrictBool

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
#: Seconds between two progress reports of an export process (a report per frame-view would flood the pipe).
EXPORT_PROGRESS_EVERY_S = 0.2
_NAME = re.compile(r"^[A-Za-z0-9._-]{1,120}$")
_MEDIA = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".svg": "image/svg+xml"}
ViewName = Literal["base", "wrist"]
#: Instances one frame may hold (a recorded frame has tens; each costs a decoded H x W mask per save).
MAX_INSTANCES = 128
#: Largest request body (bytes): 128 instances of a noisy 720 x 540 mask as uncompressed RLE fit.
MAX_BODY_BYTES = 32 * 2**20
#: What a damaged or foreign episode file raises while it is read.
EPISODE_READ_ERRORS = (McapError, ValueError, struct.error, zlib.error, EOFError)


# --- request and answer models -------------------------------------------------------------------------
def _json_number(v: Any) -> Any:
    """JSON Schema's number types: no strings, no booleans (pydantic's lax mode would take "3" and true);
    an integral float such as 3.0 stays a valid integer, as JSON Schema says."""
    if isinstance(v, str | bool):
        raise ValueError(f"expected a JSON number, got {type(v).__name__}")
    return v


JsonInt = Annotated[int, BeforeValidator(_json_number)]
JsonFloat = Annotated[float, BeforeValidator(_json_number)]


class RleBody(BaseModel):

    size: list[JsonInt] = Field(min_length=2, max_length=2)
    counts: list[JsonInt] | str


class InstanceBody(BaseModel):

    id: JsonInt = Field(ge=1)
    cls: Literal["robot_arm", "object"] = Field(alias="class")
    name: str = ""
    rle: RleBody


class SaveBody(BaseModel):

    base_revision: JsonInt = Field(ge=0)
    instances: list[InstanceBody] = Field(max_length=MAX_INSTANCES)
    reviewed: StrictBool | None = None


class AcceptBody(BaseModel):

    base_revision: JsonInt = Field(ge=0)
    # None: accept what is there (the saved or recorded masks)
    instances: list[InstanceBody] | None = Field(default=None, max_length=MAX_INSTANCES)
    reviewed: StrictBool = True


class PropagateBody(BaseModel):

    n: JsonInt = Field(default=10, ge=1, le=500)


class ExportBody(BaseModel):

    format: Literal["yolo", "coco"] = "yolo"
    classes: Literal["two", "names"] = "two"
    val_fraction: JsonFloat = Field(default=0.2, ge=0.0, lt=1.0)
    reviewed_only: StrictBool = False
    every_n: JsonInt = Field(default=1, ge=1)
    views: list[ViewName] = Field(default_factory=lambda: list(VIEWS))
    # folder name under the exports folder; default seg-<format>-<time>
    name: str | None = Field(default=None, pattern=r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,119}$")
    overwrite: StrictBool = False


class Reason(BaseModel):
    detail: str


class ConflictDetail(BaseModel):
    message: str
    current_revision: int | None = None
    base_revision: int | None = None


class Conflict(BaseModel):
    detail: ConflictDetail


class RleOut(BaseModel):
    size: list[int]
    counts: list[int]


class InstanceOut(BaseModel):
    id: int
    cls: Literal["robot_arm", "object"] = Field(alias="class")
    name: str
    rle: RleOut


class FrameOut(BaseModel):
    episode: str
    view: ViewName
    frame: int
    width: int
    height: int
    revision: int
    reviewed: bool
    source: str
    recorded_sources: list[str]
    record_source: str | None
    instances: list[InstanceOut]


class JobOut(BaseModel):
    job: str
    out: str
    state: Literal["running", "done", "failed"]
    phase: Literal["starting", "reading frames", "writing files", "done", "failed"]
    done: int
    total: int
    elapsed_s: float
    eta_s: float | None  # seconds left of the frame reading (None until a rate is known)
    pid: int | None  # the export process (not the studio's: the export runs off its control loop)
    error: str
    report: dict[str, Any] | None


def _responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    models: dict[int, tuple[type[BaseModel], str]] = {
        400: (Reason, "a body that is not JSON, or a request that cannot be carried out (the reason says why)"),
        404: (Reason, "no such episode, frame, view image or job"),
        409: (Conflict, "made from a stale revision, or the same export is already running"),
        403: (Reason, "a link in the episodes or exports folder leads out of it: refused"),
        413: (Reason, f"request body over {MAX_BODY_BYTES} bytes"),
    }
    return {c: {"model": models[c][0], "description": models[c][1]} for c in codes}


def _invalid(loc: list[str | int], msg: str) -> HTTPException:
    """A hand-raised 422 in FastAPI's own validation shape, as the OpenAPI spec documents it."""
    return HTTPException(422, [{"loc": loc, "msg": msg, "type": "value_error"}])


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
@dataclass
class _Job:
    id: str
    out: Path
    state: str = "running"  # running | done | failed
    phase: str = "starting"  # starting | reading frames | writing files | done | failed
    done: int = 0
    total: int = 0
    error: str = ""
    report: dict[str, Any] | None = None
    started: float = field(default_factory=time.monotonic)
    first_progress: tuple[float, int] | None = None  # (time, done) of the first progress report
    pid: int | None = None

    def progress(self, done: int, total: int, now: float) -> None:
        self.done, self.total = done, total
        if self.first_progress is None:
            self.first_progress = (now, done)
        self.phase = "writing files" if total and done >= total else "reading frames"

    def eta_s(self, now: float) -> float | None:
        """Seconds left of the frame reading at the rate since the first report (the writing after it
        has no count: the phase says when it runs)."""
        if self.first_progress is None or self.phase != "reading frames":
            return 0.0 if self.phase in ("writing files", "done") else None
        t0, d0 = self.first_progress
        rate = (self.done - d0) / max(now - t0, 1e-6)
        return round((self.total - self.done) / rate, 1) if rate > 0 else None

    def json(self) -> dict[str, Any]:
        now = time.monotonic()
        return {"job": self.id, "out": str(self.out), "state": self.state, "phase": self.phase,
                "done": self.done, "total": self.total, "elapsed_s": round(now - self.started, 1),
                "eta_s": self.eta_s(now), "pid": self.pid, "error": self.error, "report": self.report}


class _Jobs:
    """Export jobs by id; starting one and checking that its folder is free is one step under a lock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._jobs: dict[str, _Job] = {}

    def start(self, out: Path) -> _Job | None:
        with self._lock:
            if any(j.state == "running" and j.out == out for j in self._jobs.values()):
                return None
            job = _Job(id=uuid.uuid4().hex[:12], out=out)
            self._jobs[job.id] = job
            return job

    def get(self, job_id: str) -> _Job | None:
        with self._lock:
            return self._jobs.get(job_id)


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
    jobs: _Jobs = field(default_factory=_Jobs)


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
    suggest_routes(router, frame_dep, _frame_json, _responses, episodes_dir.parent)  # POST .../{view}/suggest
    _export_routes(router, ctx)
    return router


def _dependencies(ctx: _Ctx) -> tuple[Callable[..., OpenEpisode], Callable[..., OpenFrame]]:
    def open_episode(name: str) -> OpenEpisode:
        path = _episode_path(ctx.episodes_dir, name)
        try:
            reader = ctx.readers.get(path)
        except (OSError, *EPISODE_READ_ERRORS) as e:
            raise _invalid(["path", "name"], f"episode {name!r} is not readable: {e}") from e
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

    @router.get("/api/annotate/episodes/{name}", responses=_responses(403, 404))
    def episode(ep: OpenEpisode = Depends(episode_dep)) -> JSONResponse:  # noqa: B008
        return JSONResponse(_episode_json(ep))

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}/image", response_class=Response,
                responses={200: {"content": {"image/jpeg": {}, "image/png": {}, "image/webp": {}},
                                 "description": "the recorded image"}, **_responses(404)})
    def image(fr: OpenFrame = Depends(frame_dep)) -> Response:  # noqa: B008
        msg = fr.ep.reader.step_message(f"/{fr.view}/rgb", fr.i)
        if msg is None:
            raise HTTPException(404, f"frame {fr.i} has no {fr.view} image")
        media = {"png": "image/png", "webp": "image/webp"}.get(str(msg.get("format")), "image/jpeg")
        return Response(fg.unb64(msg["data"]), media_type=media, headers={"Cache-Control": "max-age=3600"})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}", response_model=FrameOut,
                responses=_responses(403, 404))
    def get_frame(fr: OpenFrame = Depends(frame_dep),  # noqa: B008
                  source: Literal["correction", "auto", "proposals", "ground_truth"] = "correction",
                  ) -> JSONResponse:
        return JSONResponse(_frame_json(fr.ep.name, frame_annotation(fr.ep.reader, fr.ep.store, fr.view, fr.i,
                                                                     source=source)))

    @router.post("/api/annotate/episodes/{name}/frames/{i}/{view}/propagate",
                 responses=_responses(400, 403, 404, 413))
    def propagate_frame(body: PropagateBody, fr: OpenFrame = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        try:
            result = propagate(fr.ep.path, fr.view, fr.i, body.n, reader=fr.ep.reader)
        except ValueError as e:
            raise HTTPException(400, str(e)) from e
        return JSONResponse({"source_frame": result.source_frame, "frames": result.frames,
                             "stopped_at": result.stopped_at, "reason": result.reason,
                             "methods": {str(k): v for k, v in result.methods.items()}})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}/history", responses=_responses(403, 404))
    def history(fr: OpenFrame = Depends(frame_dep)) -> JSONResponse:  # noqa: B008
        return JSONResponse({"revisions": [asdict(s) for s in fr.ep.store.history(fr.view, fr.i)]})


def _save_routes(router: APIRouter, frame_dep: Callable[..., OpenFrame]) -> None:
    @router.put("/api/annotate/episodes/{name}/frames/{i}/{view}", response_model=FrameOut,
                responses=_responses(400, 403, 404, 409, 413))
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
                 responses=_responses(400, 403, 404, 409, 413))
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
                 responses=_responses(400, 403, 409, 413))
    def start_export(body: ExportBody) -> JSONResponse:
        name = body.name or f"seg-{body.format}-{time.strftime('%Y%m%d-%H%M%S')}"
        if not _NAME.match(name) or name.startswith("."):
            raise _invalid(["body", "name"], f"export name {name!r}: use letters, digits, '.', '_' or '-'")
        out = ctx.exports_root / name
        try:
            contained(out, ctx.exports_root)
        except OutsideFolderError as e:
            raise HTTPException(403, str(e)) from e
        job = ctx.jobs.start(out)
        if job is None:
            raise HTTPException(409, {"message": f"an export to {out} is already running"})
        threading.Thread(target=_run_export, args=(ctx, body, job), name=f"export-{job.id}", daemon=True).start()
        return JSONResponse(job.json(), status_code=202)

    @router.get("/api/annotate/export/{job_id}", response_model=JobOut, responses=_responses(404))
    def export_status(job_id: str) -> JSONResponse:
        job = ctx.jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no export job {job_id!r}")
        return JSONResponse(job.json())


def _run_export(ctx: _Ctx, body: ExportBody, job: _Job) -> None:
    """Run the export in its own process and follow its reports: the studio's control loop shares the GIL
    with this server, so an export in a thread here slows the live sim and itself. A fresh interpreter
    (not multiprocessing, which re-runs an unguarded main script) that reads its arguments from stdin and
    writes one JSON line per report to stdout."""
    args = {"episodes_dir": str(ctx.episodes_dir), "out": str(job.out), "fmt": body.format,
            "val_fraction": body.val_fraction, "classes": body.classes, "reviewed_only": body.reviewed_only,
            "views": list(body.views), "every_n": body.every_n, "overwrite": body.overwrite}
    cmd = [sys.executable, "-c", "from app.annotate import export_process_main; export_process_main()"]
    path = [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]  # the child imports this same `app`
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    except OSError as e:
        job.error, job.phase, job.state = f"the export process did not start: {e}", "failed", "failed"
        return
    job.pid = proc.pid
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write(json.dumps(args))
    proc.stdin.close()
    for line in proc.stdout:
        _apply_report(job, line)
    code = proc.wait()
    if job.state == "running":
        job.error = f"the export process ended without a result (exit code {code})"
        job.phase, job.state = "failed", "failed"


def _apply_report(job: _Job, line: str) -> None:
    try:
        msg = json.loads(line)
    except ValueError:
        return  # not a report (a library printed to stdout)
    kind = msg.get("kind") if isinstance(msg, dict) else None
    if kind == "progress":
        job.progress(int(msg["done"]), int(msg["total"]), time.monotonic())
    elif kind == "done":
        job.report, job.phase, job.state = msg["report"], "done", "done"
    elif kind == "failed":
        job.error, job.phase, job.state = str(msg["error"]), "failed", "failed"


def export_process_main() -> None:
    """The export process: export_seg with its arguments from stdin, its reports as JSON lines on stdout."""
    from obeyed_core.export.seg import export_seg

    args = json.loads(sys.stdin.read())
    out = sys.stdout
    sys.stdout = sys.stderr  # anything else printed must not mix with the reports
    last = 0.0

    def send(msg: dict[str, Any]) -> None:
        out.write(json.dumps(msg) + "\n")
        out.flush()

    def progress(done: int, total: int) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= EXPORT_PROGRESS_EVERY_S or done >= total:
            last = now
            send({"kind": "progress", "done": done, "total": total})

    try:
        report = export_seg(args.pop("episodes_dir"), args.pop("out"), progress=False, on_progress=progress,
                            views=tuple(args.pop("views")), **args)
        send({"kind": "done", "report": _plain(report.to_json())})
    except Exception as e:
        send({"kind": "failed", "error": f"{type(e).__name__}: {e}"})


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
    return {"name": ep.name, "frames": len(reader), "meta": _plain(reader.meta), "views": views,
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
            raise _invalid(["body", "instances", k, "rle"], f"instance {it.id}: {e}") from e
        out.append(Instance(it.id, it.cls, it.name.strip(), mask))
    ids = [x.id for x in out]
    if len(ids) != len(set(ids)):
        raise _invalid(["body", "instances"], f"instance ids must be unique, got {ids}")
    return out


def _conflict(e: ConflictError) -> HTTPException:
    return HTTPException(409, {"message": str(e), "current_revision": e.current_revision,
                               "base_revision": e.base_revision})


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x if isinstance(x, str | int | float | bool) or x is None else str(x)
