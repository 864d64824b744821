"""Error answers shared by the studio's FastAPI app and the grounding service.

A JSON body may carry NaN or Infinity (Python's json module reads them), and FastAPI's own 422 handler
echoes the offending input back, which then cannot be serialised as JSON: the client got a 500 instead
of the 422. `install_error_handlers(app)` answers every validation error with a 422 whose body is always
plain JSON: non-finite numbers are written as the strings "NaN", "Infinity" and "-Infinity", and any
other object as its str().
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match


def plain_json(x: Any) -> Any:
    """`x` with every value JSON can hold as is (non-finite floats as strings, other objects as str)."""
    if isinstance(x, dict):
        return {str(k): plain_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple | set | frozenset):
        return [plain_json(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, str | int):
        return x
    if isinstance(x, float):
        if math.isnan(x):
            return "NaN"
        return x if math.isfinite(x) else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(x, bytes):
        return x.decode("utf-8", "replace")
    return str(x)


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    errors = exc.errors() if isinstance(exc, RequestValidationError) else [{"msg": str(exc)}]
    return JSONResponse({"detail": plain_json(errors)}, status_code=422)


async def http_error_handler(request: Request, exc: Exception) -> Response:
    """FastAPI's answer, except that a 405 lists in `Allow` every method of every route on the path
    (Starlette lists only the first route that matched the path, e.g. GET where PUT is also served)."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 405:
        methods = _methods_on_path(request.app.router.routes, {**request.scope, "method": "__none__"})
        if methods:
            allow = ", ".join(sorted(methods))
            return JSONResponse({"detail": exc.detail}, status_code=405, headers={"Allow": allow})
    return await http_exception_handler(request, exc)


def _methods_on_path(routes: list[Any], scope: dict[str, Any]) -> set[str]:
    """Every method a route on the scope's path serves (included routers are walked into)."""
    methods: set[str] = set()
    for route in routes:
        nested = getattr(route, "effective_candidates", None)  # FastAPI's wrapper of an included router
        if callable(nested):
            methods |= _methods_on_path(nested(), scope)
            continue
        match, _ = route.matches(scope)
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= set(route.methods)
    return methods


def install_error_handlers(app: FastAPI) -> None:
    """Validation errors as a 422 that always serialises (see the module docstring); a 405 whose
    `Allow` header names every method the path serves."""
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
