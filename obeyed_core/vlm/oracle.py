"""The sim oracle: answers the grounding prompts from simulator ground truth.

It exists only because no VLM can run on the project's CPU-only machines (DESIGN.md "Principles"); it is
labelled "sim oracle" wherever its answers show, so nobody mistakes its results for a VLM's. It answers in
the text format a VLM uses (a ```json fenced list or dict) so that the real parser path runs on its output.

What it reads: the `hints` that prompts.py attaches to its messages (real backends never send them):

- names:     {"task": "names", "instruction": str}                      -> rule parser (templated sim tasks)
- select:    {"task": "select", "names": [...], "valid_ids": [...], "labels": {mark_id: name | None}}
- crossview: {"task": "crossview", "names": [...], "valid_ids": [...], "labels": {wrist mark_id: name | None},
             "aliases": {reference name: ground-truth label of its crop}}

`labels` is the ground-truth name per mark (Proposals.labels, mark = index + 1). A requested name gets
the marks whose label equals it (case and spacing ignored), or, failing that, whose label contains all of
its words when that points at one object only ("mustard" -> "mustard bottle", "bin" -> "grey bin").
Names it cannot match, such as spatial references ("left object", resolved by the grounding module), get
[] exactly as an absent object would.
"""

from __future__ import annotations

import json
import logging
import re
from typing import Any

from obeyed_core.vlm.base import Message, VlmError, merged_hints
from obeyed_core.vlm.rules import parse_instruction_rules

log = logging.getLogger(__name__)

ORACLE_LABEL = "sim oracle"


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


def _norm(s: str) -> str:
    return re.sub(r"\s+", " ", str(s).lower().replace("_", " ")).strip()


def _fenced(obj: object) -> str:
    return "```json\n" + json.dumps(obj) + "\n```"
