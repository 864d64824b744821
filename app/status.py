"""The live status the operator reads beside the images, as one record for the panel and for /api/status.

Built from the grounding module's own output (GroundedObservation), so what the panel says is what the
policy was given: the instruction, the VLM backend by its user-facing label ("sim oracle" for the sim),
whether the gate fired this cycle, the VLM calls so far, per-stage milliseconds, and a rejection's reason.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from obeyed_core.types import GroundedObservation


@dataclass
class LiveStatus:
    """A snapshot of the live session; every field JSON-able."""

    instruction: str = ""
    vlm: str = ""
    mode: str = "paused"  # running | paused | teleop
    policy: str = ""
    phase: str = ""
    step: int = 0
    episode_step: int = 0
    scenario: dict[str, Any] = field(default_factory=dict)
    grounded: bool = False
    names: list[str] = field(default_factory=list)
    selection: dict[str, dict[str, list[int]]] = field(default_factory=dict)  # view -> name -> marks
    regrounded: bool = False
    gate_reason: str = ""
    vlm_calls: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)
    rejected: bool = False
    reason: str = ""
    recording: str = ""  # file being written, "" when not recording
    last_episode: str = ""
    last_outcome: str = ""
    rates_hz: dict[str, float] = field(default_factory=dict)  # measured: sim, base, wrist
    message: str = ""  # last operator-facing message (teleop failures, errors)

    def copy(self) -> LiveStatus:
        """An independent copy (its dicts and lists too): what a snapshot carries to other threads."""
        return copy.deepcopy(self)

    def with_rates(self, rates_hz: dict[str, float]) -> LiveStatus:
        """A copy with `rates_hz` merged in (the display adds the rates it measures itself)."""
        return replace(self, rates_hz={**self.rates_hz, **rates_hz})

    def update_from(self, g: GroundedObservation | None) -> None:
        """Copy the grounding fields of one cycle (or clear them when there is none)."""
        if g is None:
            self.grounded, self.names, self.selection, self.regrounded = False, [], {}, False
            self.timings_ms, self.rejected, self.reason = {}, False, ""
            return
        self.grounded = True
        self.instruction = g.instruction or self.instruction
        self.vlm = g.vlm_label or self.vlm
        self.names = list(g.names)
        self.selection = {"base": dict(g.base.selection.marks), "wrist": dict(g.wrist.selection.marks)}
        self.regrounded = bool(g.regrounded)
        self.gate_reason = g.gate_reason
        self.vlm_calls = int(g.vlm_calls)
        self.timings_ms = {k: round(float(v), 2) for k, v in g.timings.ms.items()}
        self.rejected, self.reason = bool(g.rejected), g.reason

    @property
    def gate(self) -> str:
        if not self.grounded:
            return "not grounded"
        if self.regrounded:
            return f"fired: re-grounded this cycle ({self.gate_reason})" if self.gate_reason else \
                "fired: re-grounded this cycle"
        return "holding: tracking the selection"

    def to_json(self) -> dict[str, Any]:
        return asdict(self) | {"gate": self.gate}

    def to_markdown(self) -> str:
        """The status panel's text: short lines, most important first."""
        sc = self.scenario
        scen = (f"{sc.get('protocol', '?')} k={sc.get('k', '?')} bg={sc.get('background') or 'none'} "
                f"seed={sc.get('seed', '?')}") if sc else "-"
        lines = [
            f"**Instruction:** {self.instruction or '-'}",
            f"**VLM:** {self.vlm or '-'}  ",
            f"**Gate:** {self.gate}  ",
            f"**VLM calls:** {self.vlm_calls}  ",
            f"**Task objects:** {', '.join(self.names) or '-'}  ",
        ]
        for view, sel in self.selection.items():
            pretty = "; ".join(f"{n}: {ms or 'none'}" for n, ms in sel.items()) or "-"
            lines.append(f"**{view} marks:** {pretty}  ")
        if self.rejected:
            lines.append(f"**Rejected:** yes: {self.reason}  ")
        else:
            lines.append("**Rejected:** no  ")
        lines += [
            f"**Mode:** {self.mode} | **Policy:** {self.policy or '-'} | **Phase:** {self.phase or '-'}  ",
            f"**Step:** {self.step} (episode step {self.episode_step})  ",
            f"**Scenario:** {scen}  ",
        ]
        if self.timings_ms:
            ms = ", ".join(f"{k} {v:.1f}" for k, v in self.timings_ms.items())
            lines.append(f"**Stage ms:** {ms} (total {sum(self.timings_ms.values()):.1f})  ")
        if self.rates_hz:
            lines.append("**Rates:** " + ", ".join(f"{k} {v:.1f} Hz" for k, v in self.rates_hz.items()) + "  ")
        if self.recording:
            lines.append(f"**Recording:** `{self.recording}`  ")
        elif self.last_episode:
            lines.append(f"**Last episode:** `{self.last_episode}` ({self.last_outcome or '?'})  ")
        if self.message:
            lines.append(f"**Message:** {self.message}  ")
        return "\n".join(lines)
