"""OBEYED Studio's browser app: the viser UI (live view, teleop, rollout browser) and the FastAPI app.

`run_studio(...)` starts everything in one process (see app/studio.py). Imported lazily so that the
light modules (layers, status, teleop) load without viser, SAPIEN or uvicorn.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.studio import Studio, run_studio

__all__ = ["Studio", "run_studio"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from app import studio

        return getattr(studio, name)
    raise AttributeError(f"module 'app' has no attribute {name!r}")
