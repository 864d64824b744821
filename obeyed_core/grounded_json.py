"""GroundedObservation to and from a JSON-able dict: the one serialiser of a grounding result.

The dict holds everything but the arrays (images, masks, proposals, depth), which travel on their own
channels (MCAP topics, PNG fields): names, rejection, gate state, VLM calls, timings, and per view the
selection and its proposal count. The recorder writes it as the /grounding message, the reader and the
studio read it back as a `GroundingRecord`, and the grounding service answers with it.

Records written before the gate fields existed (no `gate_reason`, `gate_state`, `lost_names`) read with
those empty; `selected` (all selected marks, for Foxglove panels) is written but derived, never read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, cast

from obeyed_core.types import VIEWS, GateState, GroundedObservation, Selection, View


@dataclass(frozen=True)
class ViewRecord:
    """One view of a grounding result without its arrays: the selection and how many marks it chose from."""

    selection: Selection
    proposals: int = 0

    def to_dict(self) -> dict[str, Any]:
        sel = self.selection
        return {"marks": {str(k): [int(m) for m in ms] for k, ms in sel.marks.items()},
                "selected": [int(m) for m in sel.all_marks()], "source": sel.source,
                "confidence": {str(k): float(c) for k, c in sel.confidence.items()}, "raw": sel.raw,
                "proposals": int(self.proposals)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ViewRecord:
        sel = Selection(marks={str(k): [int(m) for m in ms] for k, ms in (d.get("marks") or {}).items()},
                        source=str(d.get("source", "")),
                        confidence={str(k): float(c) for k, c in (d.get("confidence") or {}).items()},
                        raw=str(d.get("raw", "")))
        return cls(sel, int(d.get("proposals", 0)))


@dataclass(frozen=True)
class GroundingRecord:
    """A GroundedObservation without its arrays, as recorded and served; see the module docstring."""

    names: list[str]
    views: dict[View, ViewRecord]
    instruction: str = ""
    rejected: bool = False
    reason: str = ""
    regrounded: bool = False
    gate_reason: str = ""
    vlm_calls: int = 0
    vlm_label: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    gate_state: dict[View, GateState] = field(default_factory=dict)
    lost_names: dict[View, list[str]] = field(default_factory=dict)

    @classmethod
    def of(cls, g: GroundedObservation) -> GroundingRecord:
        return cls(names=list(g.names), views={v: ViewRecord(g.view(v).selection, len(g.view(v).proposals))
                                               for v in VIEWS},
                   instruction=g.instruction, rejected=bool(g.rejected), reason=g.reason,
                   regrounded=bool(g.regrounded), gate_reason=g.gate_reason, vlm_calls=int(g.vlm_calls),
                   vlm_label=g.vlm_label, timings_ms={k: float(ms) for k, ms in g.timings.ms.items()},
                   gate_state=dict(g.gate_state), lost_names={v: list(n) for v, n in g.lost_names.items()})

    def selection(self, view: View) -> Selection:
        """The view's selection; an empty one when the record has no such view."""
        vr = self.views.get(view)
        return vr.selection if vr is not None else Selection({}, source="")

    def to_dict(self) -> dict[str, Any]:
        return {"instruction": self.instruction, "names": list(self.names), "rejected": self.rejected,
                "reason": self.reason, "regrounded": self.regrounded, "gate_reason": self.gate_reason,
                "vlm_calls": self.vlm_calls, "vlm_label": self.vlm_label, "timings_ms": dict(self.timings_ms),
                "gate_state": dict(self.gate_state), "lost_names": {v: list(n) for v, n in self.lost_names.items()},
                "views": {v: vr.to_dict() for v, vr in self.views.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GroundingRecord:
        """The record of a /grounding message or a service answer, old recordings' included; a value of
        the wrong type raises ValueError / TypeError / AttributeError (the reader names the file)."""
        views = {cast(View, v): ViewRecord.from_dict(vd) for v, vd in (d.get("views") or {}).items() if v in VIEWS}
        return cls(names=[str(n) for n in d.get("names") or []], views=views,
                   instruction=str(d.get("instruction", "")), rejected=bool(d.get("rejected", False)),
                   reason=str(d.get("reason", "")), regrounded=bool(d.get("regrounded", False)),
                   gate_reason=str(d.get("gate_reason", "")), vlm_calls=int(d.get("vlm_calls", 0)),
                   vlm_label=str(d.get("vlm_label", "")),
                   timings_ms={str(k): float(ms) for k, ms in (d.get("timings_ms") or {}).items()},
                   gate_state={cast(View, v): cast(GateState, str(s))
                               for v, s in (d.get("gate_state") or {}).items() if v in VIEWS},
                   lost_names={cast(View, v): [str(n) for n in ns]
                               for v, ns in (d.get("lost_names") or {}).items() if v in VIEWS})


def grounded_to_dict(g: GroundedObservation) -> dict[str, Any]:
    """The JSON-able dict of `g` (no arrays); `GroundingRecord.from_dict` reads it back."""
    return GroundingRecord.of(g).to_dict()
