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
"base_revision"}}; nothing is written and the page keeps the operator's edits.
"""

from __future__ import annotations

import re
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, JSONResponse, Response
from pydantic import BaseModel, Field

from obeyed_core.annotate.propagate import propagate
from obeyed_core.annotate.store import AnnotationStore, ConflictError, Instance, frame_annotation, image_size
from obeyed_core.masks import rle_decode, rle_uncompressed
from obeyed_core.record import foxglove as fg
from obeyed_core.record.reader import EpisodeReader
from obeyed_core.types import VIEWS

ASSETS = Path(__file__).resolve().parent.parent / "frontend_assets" / "annotate"
_NAME = re.compile(r"^[A-Za-z0-9._-]{1,120}$")
_MEDIA = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".svg": "image/svg+xml"}
ViewName = Literal["base", "wrist"]


class RleBody(BaseModel):
    size: list[int] = Field(min_length=2, max_length=2)
    counts: list[int] | str


class InstanceBody(BaseModel):
    id: int = Field(ge=1)
    cls: Literal["robot_arm", "object"] = Field(alias="class")
    name: str = ""
    rle: RleBody


class SaveBody(BaseModel):
    base_revision: int = Field(ge=0)
    instances: list[InstanceBody]
    reviewed: bool | None = None


class AcceptBody(BaseModel):
    base_revision: int = Field(ge=0)
    instances: list[InstanceBody] | None = None  # None: accept what is there (the saved or recorded masks)
    reviewed: bool = True


class PropagateBody(BaseModel):
    n: int = Field(default=10, ge=1, le=500)


class ExportBody(BaseModel):
    format: Literal["yolo", "coco"] = "yolo"
    classes: Literal["two", "names"] = "two"
    val_fraction: float = Field(default=0.2, ge=0.0, lt=1.0)
    reviewed_only: bool = False
    every_n: int = Field(default=1, ge=1)
    views: list[ViewName] = Field(default_factory=lambda: list(VIEWS))
    name: str | None = None  # folder name under the exports folder; default seg-<format>-<time>
    overwrite: bool = False


@dataclass
class _Job:
    id: str
    out: Path
    state: str = "running"  # running | done | failed
    done: int = 0
    total: int = 0
    error: str = ""
    report: dict[str, Any] | None = None
    started: float = field(default_factory=time.time)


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


def create_annotation_router(episodes_dir: Path, *, exports_dir: Path | None = None) -> APIRouter:
    """The page at /annotate and its API under /api/annotate; exports go to `exports_dir`
    (default: an "exports" folder beside `episodes_dir`)."""
    episodes_dir = Path(episodes_dir)
    exports_root = Path(exports_dir) if exports_dir is not None else episodes_dir.parent / "exports"
    router = APIRouter()
    readers = _Readers()
    jobs: dict[str, _Job] = {}

    def episode_path(name: str) -> Path:
        if not _NAME.match(name):
            raise HTTPException(404, f"no episode {name!r}")
        for cand in (episodes_dir / f"{name}.mcap", episodes_dir / f"{name}.mcap.part"):
            if cand.is_file():
                return cand
        raise HTTPException(404, f"no episode {name!r} in {episodes_dir}")

    def reader_of(name: str) -> tuple[Path, EpisodeReader]:
        path = episode_path(name)
        try:
            return path, readers.get(path)
        except (OSError, ValueError) as e:
            raise HTTPException(422, f"episode {name!r} is not readable: {e}") from e

    def check_frame(reader: EpisodeReader, i: int) -> None:
        if not 0 <= i < len(reader):
            raise HTTPException(404, f"frame {i} out of range (the episode has {len(reader)} frames)")

    def frame_json(reader: EpisodeReader, store: AnnotationStore, view: ViewName, i: int,
                   source: str) -> dict[str, Any]:
        ann = frame_annotation(reader, store, view, i, source=source)  # type: ignore[arg-type]
        return {
            "episode": store.root.name[: -len(".annotations")], "view": view, "frame": i,
            "width": ann.width, "height": ann.height, "revision": store.revision(view, i),
            "reviewed": ann.reviewed, "source": ann.source, "recorded_sources": ann.recorded_sources,
            "record_source": ann.record.source if ann.record else None,
            "instances": [{"id": x.id, "class": x.cls, "name": x.name, "rle": rle_uncompressed(x.mask)}
                          for x in ann.instances],
        }  # fmt: skip

    def decode_instances(items: list[InstanceBody], width: int, height: int) -> list[Instance]:
        out = []
        for it in items:
            if list(it.rle.size) != [height, width]:
                raise HTTPException(422, f"instance {it.id}: mask size {it.rle.size} != frame "
                                         f"{[height, width]}")
            try:
                mask = rle_decode({"size": it.rle.size, "counts": it.rle.counts})
            except (ValueError, TypeError) as e:
                raise HTTPException(422, f"instance {it.id}: bad RLE: {e}") from e
            out.append(Instance(it.id, it.cls, it.name.strip(), mask))
        ids = [x.id for x in out]
        if len(ids) != len(set(ids)):
            raise HTTPException(422, f"instance ids must be unique, got {ids}")
        return out

    def conflict(e: ConflictError) -> HTTPException:
        return HTTPException(409, {"message": str(e), "current_revision": e.current_revision,
                                   "base_revision": e.base_revision})

    # --- the page -------------------------------------------------------------------------------------
    @router.get("/annotate", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(ASSETS / "index.html", media_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    @router.get("/annotate/assets/{file}", include_in_schema=False)
    def asset(file: str) -> FileResponse:
        path = (ASSETS / file).resolve()
        if not _NAME.match(file) or path.parent != ASSETS.resolve() or not path.is_file():
            raise HTTPException(404, f"no asset {file!r}")
        return FileResponse(path, media_type=_MEDIA.get(path.suffix, "application/octet-stream"),
                            headers={"Cache-Control": "no-cache"})

    # --- episodes and frames --------------------------------------------------------------------------
    @router.get("/api/annotate/episodes")
    def episodes() -> JSONResponse:
        from obeyed_core.record.catalog import list_episodes

        if not episodes_dir.is_dir():
            return JSONResponse({"dir": str(episodes_dir), "episodes": []})
        rows = []
        for s in list_episodes(episodes_dir):
            if s.status == "corrupt":
                continue
            store = AnnotationStore(s.path)
            frames = {v: store.frames(v) for v in VIEWS}
            rows.append({
                "name": s.name, "frames": s.frames, "status": s.status, "scenario": s.scenario,
                "seed": s.seed,
                "reviewed": {v: sum(1 for st in frames[v].values() if st.reviewed) for v in VIEWS},
                "edited": {v: len(frames[v]) for v in VIEWS},
            })  # fmt: skip
        return JSONResponse({"dir": str(episodes_dir), "episodes": rows})

    @router.get("/api/annotate/episodes/{name}")
    def episode(name: str) -> JSONResponse:
        path, reader = reader_of(name)
        store = AnnotationStore(path)
        views = {}
        for v in VIEWS:
            if reader.counts.get(f"/{v}/rgb", 0) == 0:
                continue
            w, h = image_size(reader, v, 0) if len(reader) else (0, 0)
            views[v] = {"width": w, "height": h,
                        "frames": {str(i): asdict(st) for i, st in store.frames(v).items()}}
        return JSONResponse({"name": name, "frames": len(reader), "meta": _plain(reader.meta), "views": views,
                             "stamps": [round(float(t), 3) for t in reader.stamps]})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}/image")
    def image(name: str, i: int, view: ViewName) -> Response:
        _, reader = reader_of(name)
        check_frame(reader, i)
        msg = reader.step_message(f"/{view}/rgb", i)
        if msg is None:
            raise HTTPException(404, f"frame {i} has no {view} image")
        media = {"png": "image/png", "webp": "image/webp"}.get(str(msg.get("format")), "image/jpeg")
        return Response(fg.unb64(msg["data"]), media_type=media, headers={"Cache-Control": "max-age=3600"})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}")
    def get_frame(
        name: str, i: int, view: ViewName,
        source: Literal["correction", "auto", "proposals", "ground_truth"] = "correction",
    ) -> JSONResponse:
        path, reader = reader_of(name)
        check_frame(reader, i)
        return JSONResponse(frame_json(reader, AnnotationStore(path), view, i, source))

    @router.put("/api/annotate/episodes/{name}/frames/{i}/{view}")
    def save_frame(name: str, i: int, view: ViewName, body: SaveBody) -> JSONResponse:
        path, reader = reader_of(name)
        check_frame(reader, i)
        w, h = image_size(reader, view, i)
        store = AnnotationStore(path)
        try:
            store.save(view, i, decode_instances(body.instances, w, h), base_revision=body.base_revision,
                       width=w, height=h, reviewed=body.reviewed, source="edit")
        except ConflictError as e:
            raise conflict(e) from e
        return JSONResponse(frame_json(reader, store, view, i, "correction"))

    @router.post("/api/annotate/episodes/{name}/frames/{i}/{view}/accept")
    def accept_frame(name: str, i: int, view: ViewName, body: AcceptBody) -> JSONResponse:
        path, reader = reader_of(name)
        check_frame(reader, i)
        w, h = image_size(reader, view, i)
        store = AnnotationStore(path)
        try:
            if body.instances is not None:
                items = decode_instances(body.instances, w, h)
                store.save(view, i, items, base_revision=body.base_revision, width=w, height=h,
                           reviewed=body.reviewed, source="accept")
            elif store.revision(view, i) > 0 or body.base_revision > 0:
                store.set_reviewed(view, i, body.reviewed, base_revision=body.base_revision)
            else:  # accept the recording as it is: it becomes revision 1
                ann = frame_annotation(reader, store, view, i)
                store.save(view, i, ann.instances, base_revision=0, width=w, height=h, reviewed=body.reviewed,
                           source="accept")
        except ConflictError as e:
            raise conflict(e) from e
        return JSONResponse(frame_json(reader, store, view, i, "correction"))

    @router.post("/api/annotate/episodes/{name}/frames/{i}/{view}/propagate")
    def propagate_frame(name: str, i: int, view: ViewName, body: PropagateBody) -> JSONResponse:
        path, reader = reader_of(name)
        check_frame(reader, i)
        try:
            result = propagate(path, view, i, body.n, reader=reader)
        except ValueError as e:
            raise HTTPException(400, str(e)) from e
        return JSONResponse({"source_frame": result.source_frame, "frames": result.frames,
                             "stopped_at": result.stopped_at, "reason": result.reason,
                             "methods": {str(k): v for k, v in result.methods.items()}})

    @router.get("/api/annotate/episodes/{name}/frames/{i}/{view}/history")
    def history(name: str, i: int, view: ViewName) -> JSONResponse:
        path, reader = reader_of(name)
        check_frame(reader, i)
        return JSONResponse({"revisions": [asdict(s) for s in AnnotationStore(path).history(view, i)]})

    # --- export ---------------------------------------------------------------------------------------
    @router.post("/api/annotate/export")
    def start_export(body: ExportBody) -> JSONResponse:
        from obeyed_core.export.seg import export_seg

        name = body.name or f"seg-{body.format}-{time.strftime('%Y%m%d-%H%M%S')}"
        if not _NAME.match(name) or name.startswith("."):
            raise HTTPException(422, f"export name {name!r}: use letters, digits, '.', '_' or '-'")
        out = exports_root / name
        if any(j.state == "running" and j.out == out for j in jobs.values()):
            raise HTTPException(409, {"message": f"an export to {out} is already running"})
        job = _Job(id=uuid.uuid4().hex[:12], out=out)
        jobs[job.id] = job

        def progress(done: int, total: int) -> None:
            job.done, job.total = done, total

        def run() -> None:
            try:
                report = export_seg(episodes_dir, out, fmt=body.format, val_fraction=body.val_fraction,
                                    classes=body.classes, reviewed_only=body.reviewed_only,
                                    views=tuple(body.views), progress=False, every_n=body.every_n,
                                    overwrite=body.overwrite, on_progress=progress)
                job.report = report.to_json()
                job.state = "done"
            except Exception as e:  # reported to the page, which shows it
                job.error, job.state = f"{type(e).__name__}: {e}", "failed"

        threading.Thread(target=run, name=f"export-{job.id}", daemon=True).start()
        return JSONResponse(_job_json(job), status_code=202)

    @router.get("/api/annotate/export/{job_id}")
    def export_status(job_id: str) -> JSONResponse:
        job = jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no export job {job_id!r}")
        return JSONResponse(_job_json(job))

    return router


def _job_json(job: _Job) -> dict[str, Any]:
    return {"job": job.id, "out": str(job.out), "state": job.state, "done": job.done, "total": job.total,
            "error": job.error, "report": job.report}


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x if isinstance(x, str | int | float | bool) or x is None else str(x)

