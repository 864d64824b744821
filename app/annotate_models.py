"""The annotation API's request bodies and answers as pydantic models (what its OpenAPI spec documents),
the limits they enforce, and the documented error answers."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import HTTPException
from pydantic import BaseModel, BeforeValidator, Field, StrictBool

from obeyed_core.types import VIEWS

ViewName = Literal["base", "wrist"]
#: Instances one frame may hold (a recorded frame has tens; each costs a decoded H x W mask per save).
MAX_INSTANCES = 128
#: Largest request body (bytes): 128 instances of a noisy 720 x 540 mask as uncompressed RLE fit.
MAX_BODY_BYTES = 32 * 2**20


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


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    models: dict[int, tuple[type[BaseModel], str]] = {
        400: (Reason, "a body that is not JSON, or a request that cannot be carried out (the reason says why)"),
        404: (Reason, "no such episode, frame, view image or job"),
        409: (Conflict, "made from a stale revision, or the same export is already running"),
        403: (Reason, "a link in the episodes or exports folder leads out of it: refused"),
        413: (Reason, f"request body over {MAX_BODY_BYTES} bytes"),
    }
    return {c: {"model": models[c][0], "description": models[c][1]} for c in codes}


def invalid(loc: list[str | int], msg: str) -> HTTPException:
    """A hand-raised 422 in FastAPI's own validation shape, as the OpenAPI spec documents it."""
    return HTTPException(422, [{"loc": loc, "msg": msg, "type": "value_error"}])
