"""The three VLM calls of object-centric grounding (paper section IV.A), with their prompts as constants.

1. parse_instruction: language only, the objects the instruction needs (queried object, then receptacle).
2. select_base: the set-of-mark base image; which marks belong to each object name.
3. match_crossview: one prompt with every (name, masked reference crop) pair, then the set-of-mark wrist
   image; which wrist marks show each object.

The selection prompts follow the authors' released prompt (docs/platform-notes.md, set-of-mark conventions): list the valid mark numbers,
`[]` for an absent object, one mark belongs to one object, answer a dict {name: [mark ids]}. JSON is asked
for, but the parser (parse.py) also reads Python dicts and near-JSON.

Each call attaches `hints` (sim ground truth) to its message for the sim oracle; real backends ignore them.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from typing import Any

import numpy as np

from obeyed_core.vlm.base import ImagePart, Message, TextPart, VlmClient, system
from obeyed_core.vlm.parse import parse_names, parse_selection

log = logging.getLogger(__name__)

SYSTEM_PROMPT = (
    "You are the perception module of a robot arm working at a table. You answer precisely, with exactly "
    "the JSON that is asked for and nothing else."
)

NAMES_PROMPT = """The robot received this instruction: "{instruction}"

List the objects the robot must locate in the camera images to carry it out: first the object to pick up, \
then the receptacle it goes into (the receptacle here is the "grey bin"). Use short names that describe \
each object as it looks (kind, colour), and keep spatial words such as "left object" or "right kettle" \
exactly as the instruction says them. Do not list the robot itself.

Answer with a JSON list of strings only, for example: ["red mug", "grey bin"]"""

SELECT_PROMPT = """The image is the robot's base camera view of the table. Every candidate object region is \
outlined and tagged with a number, its mark.
Valid marks: {valid_ids}.
Objects to find: {names}.

For each object, give the marks of the regions that belong to it (an object split into pieces may have \
several marks). One mark belongs to at most one object. If an object is not in the image, give it an empty \
list [] — do not guess another object.

Answer with one JSON object mapping every object name above to a list of mark numbers, and nothing else, \
for example: {{"red mug": [4], "blue plate": []}}"""

CROSSVIEW_INTRO = """The robot sees the table from two cameras. Below are reference views of {count} \
objects, cut out of the base camera image with everything except the object blacked out."""

CROSSVIEW_REFERENCE = 'Reference {index}: "{name}"'

CROSSVIEW_WRIST = """Next is the wrist camera image. Every candidate object region is outlined and tagged \
with a number, its mark."""

CROSSVIEW_QUESTION = """Valid wrist marks: {valid_ids}.
Objects: {names}.

For each reference object, give the marks of the wrist image regions that show the same object. The wrist \
camera looks from above or at a slant, so judge by shape, colour and printed labels, not by position. One \
mark belongs to at most one object. If an object is not visible in the wrist image, give it an empty list [].

Answer with one JSON object mapping every object name above to a list of mark numbers, and nothing else, \
for example: {{"red mug": [2], "blue plate": []}}"""

NAMES_MAX_TOKENS = 128
SELECT_MAX_TOKENS = 256


def parse_instruction(client: VlmClient, instruction: str) -> tuple[list[str], str]:
    """Stage 2a: the task object names for `instruction` (queried object first), and the raw answer."""
    msg = Message(
        "user",
        [TextPart(NAMES_PROMPT.format(instruction=instruction.strip()))],
        {"task": "names", "instruction": instruction},
    )
    raw = client.chat([system(SYSTEM_PROMPT), msg], max_tokens=NAMES_MAX_TOKENS)
    names = parse_names(raw)
    if not names:
        log.warning("%s: no object names in the answer to %r: %r", client.label, instruction, raw[:200])
    return names, raw


def select_base(
    client: VlmClient,
    som_image: np.ndarray,
    names: list[str],
    valid_ids: Iterable[int],
    *,
    hints: dict[str, Any] | None = None,
) -> tuple[dict[str, list[int]], str]:
    """Stage 2b: marks of the set-of-mark base image per name ([] = absent), and the raw answer.

    With no names or no marks there is nothing to ask: every name is [] and raw is "" (no call made).
    """
    ids = sorted({int(i) for i in valid_ids})
    if not names or not ids:
        return {n: [] for n in names}, ""
    msg = Message(
        "user",
        [
            ImagePart(som_image),
            TextPart(SELECT_PROMPT.format(valid_ids=_ids_text(ids), names=_names_text(names))),
        ],
        {**(hints or {}), "task": "select", "names": list(names), "valid_ids": ids},
    )
    return _ask(client, msg, names, ids, "base selection")


def match_crossview(
    client: VlmClient,
    references: list[tuple[str, np.ndarray]],
    wrist_som: np.ndarray,
    valid_ids: Iterable[int],
    *,
    hints: dict[str, Any] | None = None,
) -> tuple[dict[str, list[int]], str]:
    """Stage 2c: wrist marks per reference name, from ONE prompt: each name with its crop, then the wrist
    set-of-mark image. With no references or no wrist marks, every name is [] and raw is ""."""
    names = [n for n, _ in references]
    ids = sorted({int(i) for i in valid_ids})
    if not names or not ids:
        return {n: [] for n in names}, ""
    parts: list[TextPart | ImagePart] = [TextPart(CROSSVIEW_INTRO.format(count=len(references)))]
    for index, (name, crop) in enumerate(references, start=1):
        parts += [TextPart(CROSSVIEW_REFERENCE.format(index=index, name=name)), ImagePart(crop)]
    parts += [
        TextPart(CROSSVIEW_WRIST),
        ImagePart(wrist_som),
        TextPart(CROSSVIEW_QUESTION.format(valid_ids=_ids_text(ids), names=_names_text(names))),
    ]
    msg = Message("user", parts, {**(hints or {}), "task": "crossview", "names": names, "valid_ids": ids})
    return _ask(client, msg, names, ids, "cross-view matching")


def _ask(
    client: VlmClient, msg: Message, names: list[str], ids: list[int], what: str
) -> tuple[dict[str, list[int]], str]:
    raw = client.chat([system(SYSTEM_PROMPT), msg], max_tokens=SELECT_MAX_TOKENS)
    parsed = parse_selection(raw, names, ids)
    if parsed.problems:
        log.info("%s %s answer: %s", client.label, what, "; ".join(parsed.problems))
    return parsed.marks, raw


def _ids_text(ids: list[int]) -> str:
    return ", ".join(str(i) for i in ids)


def _names_text(names: list[str]) -> str:
    return ", ".join(json.dumps(n) for n in names)
