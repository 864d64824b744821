"""What `obeyed ground` writes for one grounded observation: the files scripts and other tools read.

`selections.json` is the grounding record of `obeyed_core.grounded_json` (the dict a recording's /grounding
message holds) plus `vlm_replies`, the VLM's raw answers. Files written before it was the record held a flat
layout (`base`/`wrist` marks, `vlm`, `raw`, per-view `confidence`/`source`); `read_selections` reads both.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from obeyed_core import atomic
from obeyed_core.grounded_json import GroundingRecord, grounded_to_dict
from obeyed_core.marks import draw_marks
from obeyed_core.types import VIEWS, GroundedObservation, Observation


def selections_dict(g: GroundedObservation, raw: list[str]) -> dict[str, Any]:
    """selections.json's content: the grounding record of `g` and the VLM's raw replies."""
    return {**grounded_to_dict(g), "vlm_replies": [str(r) for r in raw]}


def _from_flat_layout(d: dict[str, Any]) -> dict[str, Any]:
    """The record dict of a selections.json in the flat layout written before it was the grounding record."""
    confidence, source = d.get("confidence") or {}, d.get("source") or {}
    views = {v: {"marks": d.get(v) or {}, "confidence": confidence.get(v) or {}, "source": source.get(v, "")}
             for v in VIEWS if v in d}
    return {"names": d.get("names") or [], "rejected": d.get("rejected", False), "reason": d.get("reason", ""),
            "vlm_label": d.get("vlm", ""), "views": views, "vlm_replies": d.get("raw") or []}


def read_selections(path: Path) -> tuple[GroundingRecord, list[str]]:
    """The grounding record and the VLM's raw replies of a selections.json, either layout.

    Raises ValueError naming the file when it is not JSON or not a grounding record."""
    try:
        d = json.loads(Path(path).read_text())
        if not isinstance(d, dict):
            raise TypeError("not a JSON object")
        if "views" not in d and any(v in d for v in VIEWS):
            d = _from_flat_layout(d)
        return GroundingRecord.from_dict(d), [str(r) for r in d.get("vlm_replies") or []]
    except (ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: not a selections.json grounding record ({e}); write it again with "
                         f"`obeyed ground`") from e


def write_grounding(out: Path, obs: Observation, g: GroundedObservation, *, raw: list[str]) -> Path:
    """base/wrist _som, _grounded, _224 PNGs, selections.json and timings.json in `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for v in VIEWS:
        gv = g.view(v)
        highlight = {m: n for n, ms in gv.selection.marks.items() for m in ms}
        atomic.write_png(out / f"{v}_som.png", draw_marks(obs.frame(v).rgb, gv.proposals, highlight=highlight))
        atomic.write_png(out / f"{v}_grounded.png", gv.image)
        atomic.write_png(out / f"{v}_224.png", gv.policy_image)
    atomic.write_json(out / "selections.json", selections_dict(g, raw))
    atomic.write_json(out / "timings.json", {"ms": g.timings.ms, "total_ms": g.timings.total})
    return out
