"""The studio's HTTP side (FastAPI): health, the live status as JSON, the episode catalog, static assets.

It runs in the studio process beside viser (uvicorn in a thread, see studio.py) so scripts and the
annotation page (app/annotate.py, mounted here) can read what the operator sees without a websocket.
Every validation error is a 422 that serialises, NaN in the body included (app/errors.py).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, HTTPException
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from app.errors import install_error_handlers

ASSETS_DIR = Path(__file__).resolve().parent.parent / "frontend_assets"


class StudioState(Protocol):
    """What the HTTP app reads from a running studio (Studio implements it; tests may pass a fake)."""

    episodes_dir: Path

    def status_json(self) -> dict[str, Any]: ...


def _jsonable(x: Any) -> Any:
    """Plain JSON values from dataclasses, paths, numpy scalars/arrays and non-finite floats."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def episode_catalog(episodes_dir: Path) -> list[dict[str, Any]]:
    """The catalog rows of `episodes_dir` as JSON-ready dicts, newest first; [] when the folder is missing."""
    from obeyed_core.record.catalog import list_episodes

    if not episodes_dir.exists():
        return []
    return [_jsonable(e) for e in list_episodes(episodes_dir)]


def create_app(state: StudioState, access: Any = None) -> FastAPI:
    """The FastAPI app of one studio; `state` is read on every request (no caching). `access`: the
    token and Host rules of app.security, installed as middleware (the studio always passes them)."""
    app = FastAPI(title="OBEYED Studio", version="0.1.0")
    install_error_handlers(app)
    if access is not None:
        from app.security import install

        install(app, access)

    @app.get("/healthz")
    def healthz() -> JSONResponse:
        return JSONResponse({"ok": True})

    @app.get("/api/status")
    def status() -> JSONResponse:
        return JSONResponse(_jsonable(state.status_json()))

    @app.get("/api/episodes", responses={409: {"description": "the episodes folder cannot be listed"}})
    def episodes() -> JSONResponse:
        # A folder replaced or made unreadable while the studio runs is the operator's to fix, not a server
        # fault: say which path and how, never a 5xx.
        try:
            rows = episode_catalog(Path(state.episodes_dir))
        except OSError as e:
            raise HTTPException(status_code=409, detail=f"cannot list the episodes folder {state.episodes_dir}: "
                                f"{e} (make it a readable folder, or restart with --episodes DIR)") from e
        return JSONResponse({"dir": str(state.episodes_dir), "episodes": rows})

    # The mask-correction page and its JSON API, on the same episodes.
    from app.annotate import create_annotation_router

    app.include_router(create_annotation_router(Path(state.episodes_dir)))

    if ASSETS_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=ASSETS_DIR, html=True), name="static")
    return app
