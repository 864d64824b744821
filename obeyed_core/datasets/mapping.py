"""Which camera is the base view and which the wrist view, which state / action dimensions are joints and
gripper, and the user's per-episode flags and notes: guessed, shown, editable, saved BESIDE the data.

The sidecar file is `<dataset>.obeyed.json` next to the dataset folder (or MCAP file), e.g.
`~/data/pick_cube/` -> `~/data/pick_cube.obeyed.json`; a user-given path replaces it (`--sidecar`). The
dataset itself is never written. Layout:

    {"mapping": {"base": KEY, "wrist": KEY, "state": KEY, "action": KEY, "joints": [dims],
                 "gripper": dim | null, "depth": {"base": KEY, ...}, "calibration": PATH | null,
                 "guessed": bool},
     "episodes": {"<index>": {"flag": "good" | "bad" | "review" | "", "note": TEXT}}}

Guessing: a camera named like base / front / exterior / top / high / scene / agent / main / third is the
base view, one named like wrist / hand / gripper / eye_in_hand the wrist view; with two cameras and one
match the other takes the remaining role. A 7-d state is 6 joints + gripper (the last dimension); an
8-d one 7 joints + gripper; otherwise every dimension is a joint and there is no gripper (edit it).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from obeyed_core.atomic import write_json
from obeyed_core.datasets.source import DatasetError

BASE_WORDS: tuple[str, ...] = ("base", "front", "exterior", "top", "high", "scene", "agent", "main", "third",
                               "overhead", "static", "table")
WRIST_WORDS: tuple[str, ...] = ("wrist", "hand", "gripper", "eye_in_hand", "ee")
FLAGS: tuple[str, ...] = ("", "good", "bad", "review")


def sidecar_path(data: Path) -> Path:
    """`<dataset>.obeyed.json` next to the dataset folder or file."""
    data = Path(data).resolve()
    return data.with_name(data.name + ".obeyed.json")


def _words(key: str) -> list[str]:
    return key.lower().replace(".", "_").replace("/", "_").replace("-", "_").split("_")


def _has(key: str, words: tuple[str, ...]) -> bool:
    parts = _words(key)
    low = key.lower()
    return any(w in parts or (len(w) > 3 and w in low) for w in words)


def guess_views(cameras: list[str]) -> tuple[str | None, str | None]:
    """(base, wrist) camera keys from their names (see the module docstring)."""
    wrist = next((c for c in cameras if _has(c, WRIST_WORDS)), None)
    base = next((c for c in cameras if c != wrist and _has(c, BASE_WORDS)), None)
    rest = [c for c in cameras if c not in (base, wrist)]
    if base is None and rest:
        base = rest.pop(0)
    if wrist is None and rest and len(cameras) == 2:
        wrist = rest.pop(0)
    return base, wrist


def guess_dims(dim: int) -> tuple[list[int], int | None]:
    """(joint dims, gripper dim) of a state vector of `dim` values."""
    if dim in (7, 8):
        return list(range(dim - 1)), dim - 1
    return list(range(dim)), None


@dataclass(frozen=True)
class Mapping:
    base: str | None = None
    wrist: str | None = None
    state: str | None = "observation.state"
    action: str | None = "action"
    joints: tuple[int, ...] = ()
    gripper: int | None = None
    depth: dict[str, str] = field(default_factory=dict)
    calibration: str | None = None
    guessed: bool = True

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["joints"] = list(self.joints)
        return d

    @staticmethod
    def from_json(d: dict[str, Any]) -> Mapping:
        known = {k: d[k] for k in ("base", "wrist", "state", "action", "gripper", "calibration", "guessed") if k in d}
        return Mapping(**known, joints=tuple(int(j) for j in d.get("joints", ())), depth=dict(d.get("depth", {})))

    def edited(self, **changes: Any) -> Mapping:
        if "joints" in changes and changes["joints"] is not None:
            changes["joints"] = tuple(int(j) for j in changes["joints"])
        return replace(self, **{k: v for k, v in changes.items() if v is not None}, guessed=False)

    def describe(self) -> str:
        g = " (guessed: check it, edit with `obeyed dataset map`)" if self.guessed else ""
        return (f"base={self.base} wrist={self.wrist} state={self.state} action={self.action} "
                f"joints={list(self.joints)} gripper={self.gripper}"
                + (f" depth={self.depth}" if self.depth else "")
                + (f" calibration={self.calibration}" if self.calibration else "") + g)


def validate_mapping(m: Mapping, cameras: list[str], vectors: dict[str, int]) -> None:
    """DatasetError naming the fix when a mapped key does not exist in the dataset."""
    for role in ("base", "wrist"):
        key = getattr(m, role)
        if key is not None and key not in cameras:
            raise DatasetError(f"camera key {key!r} ({role} view) is not in the dataset; its cameras are "
                               f"{cameras}: fix it with `obeyed dataset map PATH --{role} KEY`")
    for role in ("state", "action"):
        key = getattr(m, role)
        if key is not None and key not in vectors:
            raise DatasetError(f"{role} key {key!r} is not in the dataset; its vector features are "
                               f"{sorted(vectors)}: fix it with `obeyed dataset map PATH --{role} KEY`")
    dim = vectors.get(m.state or "", 0)
    bad = [j for j in (*m.joints, *([] if m.gripper is None else [m.gripper])) if not 0 <= j < dim]
    if m.state is not None and bad:
        raise DatasetError(f"state dimensions {bad} do not exist ({m.state} has {dim}); fix --joints / --gripper")


class Sidecar:
    """The JSON file beside the data: the mapping and per-episode flags / notes (atomic writes)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.data: dict[str, Any] = {}
        if self.path.exists():
            try:
                self.data = json.loads(self.path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as e:
                raise DatasetError(f"{self.path} is not readable JSON ({e}); fix or remove it") from None
            if not isinstance(self.data, dict):
                raise DatasetError(f"{self.path} does not hold a JSON object; fix or remove it")

    @property
    def mapping(self) -> Mapping | None:
        m = self.data.get("mapping")
        return Mapping.from_json(m) if isinstance(m, dict) else None

    def save_mapping(self, m: Mapping) -> None:
        self.data["mapping"] = m.to_json()
        write_json(self.path, self.data)

    def episode(self, index: int) -> dict[str, str]:
        e = self.data.get("episodes", {}).get(str(index), {})
        return {"flag": str(e.get("flag", "")), "note": str(e.get("note", ""))}

    def set_episode(self, index: int, *, flag: str | None = None, note: str | None = None) -> dict[str, str]:
        if flag is not None and flag not in FLAGS:
            raise DatasetError(f"flag {flag!r}: choose one of {', '.join(repr(f) for f in FLAGS)}")
        cur = self.episode(index)
        if flag is not None:
            cur["flag"] = flag
        if note is not None:
            cur["note"] = note
        self.data.setdefault("episodes", {})[str(index)] = cur
        write_json(self.path, self.data)
        return cur
