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
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse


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


def install_error_handlers(app: FastAPI) -> None:
    """Validation errors as a 422 that always serialises (see the module docstring)."""
    app.add_exception_handler(RequestValidationError, validation_error_handler)
