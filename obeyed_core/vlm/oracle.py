"""The sim oracle: answers the grounding prompts from simulator ground truth.

It exists only because no VLM can run on the project's CPU-only machines; it is labelled "sim oracle"
wherever its answers show, so nobody mistakes its results for a VLM's. It answers in the text format a VLM
uses (a ```json fenced list or dict) so that the real parser path runs on its output.

What it reads: the `hints` that prompts.py attaches to its messages (real backends never send them), built
by `ground_truth_hints` from the frame's ground-truth instance image, whatever segmenter made the marks:

- names:     {"task": "names", "instruction": str}                      -> rule parser (templated sim tasks)
- select:    {"task": "select", "names": [...], "valid_ids": [...], "labels": {mark_id: name | None}}
- crossview: {"task": "crossview", "names": [...], "valid_ids": [...], "labels": {wrist mark_id: name | None},
             "aliases": {reference name: ground-truth name of its crop}}

A mark's label is the ground-truth object whose pixels make up more than half of the mark (`MAJORITY`);
a mark on the arm, the table or the background, or split between objects with no majority, has None. A
requested name gets the marks whose label equals it (case and spacing ignored), or, failing that, whose
label contains all of its words when that points at one object only ("mustard" -> "mustard bottle",
"bin" -> "grey bin"). Names it cannot match, such as spatial references ("left object", resolved by the
grounding module), get [] exactly as an absent object would.
"""

from __future__ import annotations

import json
import logging
import re
from typing import Any

import numpy as np

from obeyed_core.types import CameraFrame, Proposals
from obeyed_core.vlm.base import Message, VlmError, merged_hints
from obeyed_core.vlm.rules import parse_instruction_rules

log = logging.getLogger(__name__)

ORACLE_LABEL = "sim oracle"
#: A mark is named after a ground-truth object when strictly more than this fraction of its pixels lie on it.
MAJORITY = 0.5
#: Ground-truth kinds that carry a task object name (the grey bin is a receptacle the prompts name).
NAMED_KINDS = ("object", "bin")


class SimOracleVlm:
    """A VlmClient that answers from ground truth in message hints (see the module docstring)."""

    label: str = ORACLE_LABEL

    def __init__(self) -> None:
        self.calls = 0

    def chat(self, messages: list[Message], *, max_tokens: int = 256) -> str:
        hints = merged_hints(messages)
        task = hints.get("task")
        self.calls += 1
        if task == "names":
            parsed = parse_instruction_rules(str(hints.get("instruction", "")))
            return _fenced(parsed.names)
        if task in ("select", "crossview"):
            labels = hints.get("labels")
            if not isinstance(labels, dict):
                raise VlmError(
                    f"{ORACLE_LABEL}: no ground-truth mark labels in the {task} prompt; the oracle only works "
                    "on sim frames (use a real VLM, --vlm openai:URL or hf:PATH, for camera frames)"
                )
            names = [str(n) for n in hints.get("names", [])]
            valid = hints.get("valid_ids")
            if valid and not any(labels.values()):
                # Legitimate in the sim (only the arm in view), but also what camera frames look like.
                log.warning(
                    "%s: none of marks %s has a ground-truth label; answering [] for all", self.label, valid
                )
            # Cross-view references carry their object's identity in the crop; for the oracle the grounding
            # module passes it as `aliases` (reference name -> ground-truth label), e.g. "left object".
            aliases = hints.get("aliases") or {}
            lookup = [str(aliases.get(n, n)) for n in names]
            found = answer_from_labels(lookup, labels, valid)
            return _fenced({n: found.get(key, []) for n, key in zip(names, lookup, strict=True)})
        raise VlmError(f"{ORACLE_LABEL}: cannot answer a prompt without grounding hints (task={task!r})")


def answer_from_labels(
    names: list[str], labels: dict[Any, str | None], valid_ids: list[int] | None = None
) -> dict[str, list[int]]:
    """Marks per requested name from ground-truth labels; each mark goes to at most one name."""
    by_mark: dict[int, str] = {}
    for k, v in labels.items():
        try:
            mark = int(k)
        except (TypeError, ValueError):
            continue
        if v and (valid_ids is None or mark in valid_ids):
            by_mark[mark] = _norm(v)
    out: dict[str, list[int]] = {}
    taken: set[int] = set()
    for name in names:
        want = _norm(name)
        marks = [m for m, lab in sorted(by_mark.items()) if lab == want]
        if not marks and want:
            words = set(want.split())
            hits = {lab for lab in by_mark.values() if words <= set(lab.split())}
            if len(hits) == 1:
                marks = [m for m, lab in sorted(by_mark.items()) if lab in hits]
        out[name] = [m for m in marks if m not in taken]
        taken.update(out[name])
    return out


def ground_truth_hints(frame: CameraFrame, proposals: Proposals,
                       references: tuple[CameraFrame, dict[str, np.ndarray]] | None = None) -> dict[str, Any]:
    """The oracle's hints for the marks of `proposals` on `frame`, from the frame's ground truth.

    `labels` names each mark by `mark_labels`; with `references` (the base frame and, per reference name,
    the selected base mask its crop was cut from) `aliases` names each reference by the same rule. A frame
    without ground truth (a camera frame) gives no hints: the oracle then refuses, naming the fix.
    """
    labels = mark_labels(frame, proposals.masks)
    if labels is None:
        return {}
    hints: dict[str, Any] = {"labels": {i + 1: lab for i, lab in enumerate(labels)}}
    if references is not None:
        ref_frame, ref_masks = references
        names = list(ref_masks)
        ref_labels = mark_labels(ref_frame, np.stack([ref_masks[n] for n in names])) if names else []
        hints["aliases"] = {n: lab for n, lab in zip(names, ref_labels or [], strict=True) if lab}
    return hints


def mark_labels(frame: CameraFrame, masks: np.ndarray) -> list[str | None] | None:
    """Per mask, the ground-truth object holding more than half of its pixels, else None.

    Arm, gripper, table and background pixels count towards a mask's size but name nothing, so a mask
    that is mostly arm is None. None (not a list) when the frame has no ground truth.
    """
    if frame.seg is None or frame.seg_ids is None:
        return None
    seg = np.asarray(frame.seg)
    names = sorted({info.name for info in frame.seg_ids.values() if info.kind in NAMED_KINDS})
    index = {n: k for k, n in enumerate(names, start=1)}
    lo, hi = int(seg.min()), int(seg.max())
    lut = np.zeros(hi - lo + 1, np.int32)  # pixel -> 0 (nothing named) or 1..len(names)
    for sid, info in frame.seg_ids.items():
        if info.kind in NAMED_KINDS and lo <= int(sid) <= hi:
            lut[int(sid) - lo] = index[info.name]
    group = lut[seg - lo]
    out: list[str | None] = []
    for m in np.asarray(masks, bool):
        if m.shape != seg.shape:
            raise ValueError(f"{ORACLE_LABEL}: mask {m.shape} does not match the ground truth {seg.shape}")
        counts = np.bincount(group[m], minlength=len(names) + 1)
        area = int(counts.sum())
        best = int(np.argmax(counts[1:])) + 1 if len(names) else 0
        out.append(names[best - 1] if best and area and counts[best] > MAJORITY * area else None)
    return out


def _norm(s: str) -> str:
    return re.sub(r"\s+", " ", str(s).lower().replace("_", " ")).strip()


def _fenced(obj: object) -> str:
    return "```json\n" + json.dumps(obj) + "\n```"
