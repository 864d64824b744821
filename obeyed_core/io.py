"""What `obeyed ground` writes for one grounded observation: the JSON contract scripts and other tools read."""

from __future__ import annotations

from pathlib import Path

from obeyed_core import atomic
from obeyed_core.marks import draw_marks
from obeyed_core.types import VIEWS, GroundedObservation, Observation


def selections_dict(g: GroundedObservation, raw: list[str]) -> dict:
    return {
        "names": g.names,
        "base": g.base.selection.marks,
        "wrist": g.wrist.selection.marks,
        "rejected": g.rejected,
        "reason": g.reason,
        "vlm": g.vlm_label,
        "raw": list(raw),
        "confidence": {"base": g.base.selection.confidence, "wrist": g.wrist.selection.confidence},
        "source": {"base": g.base.selection.source, "wrist": g.wrist.selection.source},
    }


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
