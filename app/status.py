"""The live status the operator reads beside the images, as one record for the panel and for /api/status.

Built from the grounding module's own output (GroundedObservation), so what the panel says is what the
policy was given: the instruction, the VLM backend by its user-facing label ("sim oracle" for the sim),
the gate's state per view, the VLM calls so far, per-stage milliseconds, and a rejection's reason. The
panel leads with colour chips (mode, policy, gate per view, rejection) and a warning line (objects named
but not on the table, objects visible but not selected, lost tracks) so the state reads at a glance;
operator messages expire after MESSAGE_TTL_S so a stale refusal does not linger.
"""

from __future__ import annotations

import copy
import html
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from obeyed_core.types import GroundedObservation

MESSAGE_TTL_S = 10.0  # an operator message disappears this long after it was said
#: Chip colours: ok (green), busy (blue), warn (amber), bad (red), idle (grey).
CHIP_COLORS = {"ok": "#2f9e44", "busy": "#1c7ed6", "warn": "#e8590c", "bad": "#e03131", "idle": "#868e96"}
_GATE_KIND = {"regrounded": "busy", "tracked": "ok", "lost": "warn"}
_MODE_KIND = {"running": "busy", "teleop": "busy", "paused": "idle"}


def chip(text: str, kind: str) -> str:
    """One coloured label (inline HTML, which viser's markdown renders)."""
    return (f'<span style="background:{CHIP_COLORS[kind]};color:white;border-radius:6px;padding:1px 7px;'
            f'margin:0 4px 3px 0;display:inline-block;font-size:0.85em">{html.escape(text)}</span>')


def warn_line(text: str) -> str:
    return f'<div style="color:{CHIP_COLORS["bad"]};font-weight:600">&#9888; {html.escape(text)}</div>'


def not_on_table(g: GroundedObservation) -> tuple[list[str], str]:
    """Names the instruction asks for that the grounding found nowhere in the base view, and, when the VLM
    could name no object at all, a line saying so (the instruction asks for something not on the table)."""
    if not g.names:
        return [], (f"no object on the table matches {g.instruction!r}" if g.rejected and g.instruction else "")
    marks = g.base.selection.marks
    missing = [n for n in g.names if not marks.get(n)]
    return (missing if g.rejected else []), ""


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
    message: str = ""  # last operator-facing message (teleop failures, errors); "" once expired
    message_at: float = 0.0  # monotonic time it was said
    max_steps: int = 0  # step limit of the running episode (of the next one between episodes)
    in_bin: list[str] = field(default_factory=list)  # objects in the bin now
    gate_state: dict[str, str] = field(default_factory=dict)  # view -> regrounded | tracked | lost
    lost_names: dict[str, list[str]] = field(default_factory=dict)  # view -> names whose tracks are lost
    unselected: dict[str, list[str]] = field(default_factory=dict)  # view -> visible (sim truth), not selected
    missing: list[str] = field(default_factory=list)  # named in the instruction, not on the table
    missing_note: str = ""  # the VLM could name no object of the instruction at all

    def copy(self) -> LiveStatus:
        """An independent copy (its dicts and lists too): what a snapshot carries to other threads."""
        return copy.deepcopy(self)

    def with_rates(self, rates_hz: dict[str, float]) -> LiveStatus:
        """A copy with `rates_hz` merged in (the display adds the rates it measures itself)."""
        return replace(self, rates_hz={**self.rates_hz, **rates_hz})

    def say(self, message: str, now: float) -> None:
        """Show `message` (from the worker) until it is replaced or MESSAGE_TTL_S pass."""
        self.message, self.message_at = message, now

    def expire_message(self, now: float, ttl: float = MESSAGE_TTL_S) -> None:
        if self.message and now - self.message_at > ttl:
            self.message = ""

    def update_from(self, g: GroundedObservation | None) -> None:
        """Copy the grounding fields of one cycle (or clear them when there is none)."""
        if g is None:
            self.grounded, self.names, self.selection, self.regrounded = False, [], {}, False
            self.timings_ms, self.rejected, self.reason = {}, False, ""
            self.gate_state, self.lost_names, self.unselected = {}, {}, {}
            self.missing, self.missing_note = [], ""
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
        self.gate_state = {str(v): str(s) for v, s in g.gate_state.items()}
        self.lost_names = {str(v): list(ns) for v, ns in g.lost_names.items() if ns}
        self.missing, self.missing_note = not_on_table(g)

    @property
    def target(self) -> str:
        return str(self.scenario.get("target") or "")

    @property
    def target_in_bin(self) -> bool:
        return bool(self.target) and self.target in self.in_bin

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

    def chips(self) -> str:
        """The at-a-glance line: mode, policy, the gate per view, the rejection."""
        out = [chip(f"Mode: {self.mode}", _MODE_KIND.get(self.mode, "idle")),
               chip(f"Policy: {self.policy or '-'}", "idle" if not self.policy else "ok")]
        if not self.grounded:
            out.append(chip("Gate: not grounded", "idle"))
        for view, state in self.gate_state.items():
            out.append(chip(f"Gate {view}: {state}", _GATE_KIND.get(state, "idle")))
        if self.grounded:
            out.append(chip("Rejected" if self.rejected else "Not rejected", "bad" if self.rejected else "ok"))
        return "".join(out)

    def warnings(self) -> list[str]:
        """What the operator must notice: missing objects, visible-but-unselected ones, lost tracks."""
        out = []
        if self.missing:
            out.append(f"not on the table: {', '.join(self.missing)}")
        if self.missing_note:
            out.append(self.missing_note)
        out += [f"{view}: {', '.join(ns)} visible but not selected" for view, ns in self.unselected.items() if ns]
        out += [f"{view}: lost track of {', '.join(ns)}" for view, ns in self.lost_names.items() if ns]
        return out

    def to_markdown(self) -> str:
        """The status panel: chips and warnings first, then the instruction, then the details in plain text."""
        sc = self.scenario
        scen = (f"{sc.get('protocol', '?')} k={sc.get('k', '?')} bg={sc.get('background') or 'none'} "
                f"seed={sc.get('seed', '?')}") if sc else "-"
        lines = [self.chips(), *(warn_line(w) for w in self.warnings()), "",
                 f"**Instruction:** {self.instruction or '-'}  ",
                 f"Task objects: {', '.join(self.names) or ('none' if self.grounded else '-')}  "]
        if self.rejected:
            lines.append(f"Rejected: {self.reason}  ")
        lines.append(f"Gate: {self.gate} | VLM: {self.vlm or '-'} | VLM calls: {self.vlm_calls}  ")
        for view, sel in self.selection.items():
            pretty = "; ".join(f"{n}: {ms or 'none'}" for n, ms in sel.items()) or "-"
            lines.append(f"{view} marks: {pretty}  ")
        lines += [f"Phase: {self.phase or '-'} | Step: {self.step} (episode step {self.episode_step})  ",
                  f"Scenario: {scen}  "]
        if self.timings_ms:
            ms = ", ".join(f"{k} {v:.1f}" for k, v in self.timings_ms.items())
            lines.append(f"Stage ms: {ms} (total {sum(self.timings_ms.values()):.1f})  ")
        if self.rates_hz:
            lines.append("Rates: " + ", ".join(f"{k} {v:.1f} Hz" for k, v in self.rates_hz.items()) + "  ")
        if self.recording:
            lines.append(f"Recording: `{self.recording}`  ")
        elif self.last_episode:
            lines.append(f"Last episode: `{self.last_episode}` ({self.last_outcome or '?'})  ")
        if self.message:
            lines.append(f"**Message:** {self.message}  ")
        return "\n".join(lines)
