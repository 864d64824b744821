"""Instruction parsing without a VLM, for the paper's templated instructions (labelled "rule parser").

The paper's demos and evaluations use four paraphrased templates (appendix "Language prompts") plus spatial
references ("place the left object in the bin", section V); all put one object into the grey bin. When no
VLM is configured for the language step this parser stands in for it, and the sim oracle uses it too.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

RULE_PARSER_LABEL = "rule parser"
#: The sim's receptacle, named as the paper names it ("e.g. grey bin", section IV.A).
BIN_NAME = "grey bin"

Spatial = Literal["left", "middle", "right"]

# The paper's templates, numbered as listed there; verbs fixed, "in"/"into" and "the" tolerated.
_BIN = r"(?:in|into|inside|in to|to|onto)\s+(?:the\s+|a\s+)?(?:(?:grey|gray)\s+)?bin"
TEMPLATES: dict[int, re.Pattern[str]] = {
    3: re.compile(rf"^pick\s+up\s+(?P<obj>.+?)\s+and\s+(?:place|put)\s+it\s+{_BIN}$"),
    4: re.compile(rf"^grasp\s+(?P<obj>.+?)\s+and\s+drop\s+it\s+{_BIN}$"),
    1: re.compile(rf"^place\s+(?P<obj>.+?)\s+{_BIN}$"),
    2: re.compile(rf"^put\s+(?P<obj>.+?)\s+{_BIN}$"),
}
_VERBS = (
    r"pick\s+up|pick|place|put|grasp|grab|take|move|drop|throw|toss|get|bring|transfer|deposit|lift|"
    r"carry|set|stick|load"
)
_VERB_RE = re.compile(rf"^(?:{_VERBS})\s+(?:up\s+)?(?P<rest>.+)$")
_LOOSE_RE = re.compile(
    rf"^(?:{_VERBS})\s+(?:up\s+)?(?P<obj>.+?)(?:\s+(?:up|down))?(?:\s+and\s+\w+(?:\s+(?:up|down))?\s+it)?\s+{_BIN}\b"
)
_BIN_ONLY_RE = re.compile(rf"^(?P<obj>.+?)\s+{_BIN}\b")
_POLITE_RE = re.compile(r"^(?:please|can you|could you|would you|now|robot|then)\s+|\s+(?:please|now)$")
_ARTICLES_RE = re.compile(r"^(?:the|a|an|that|this)\s+")
_GENERIC = {"object", "one", "item", "thing", "objects", "product"}
_SIDE = r"(?P<side>left|right|middle|center|centre)"
_SPATIAL_PRE_RE = re.compile(rf"^{_SIDE}(?:\s*-?\s*most)?\s+(?P<noun>.+)$")
_SPATIAL_POST_RE = re.compile(
    rf"^(?P<noun>.+?)\s+(?:on|at|in|to)\s+the\s+{_SIDE}(?:\s*-?\s*most)?(?:\s+side)?$"
)
_SPATIAL_ALONE_RE = re.compile(rf"^{_SIDE}\s*-?\s*most$")


@dataclass
class RuleParse:
    """Object names for the instruction (queried object first, then "grey bin"), and how they were found.

    `names` is empty when the instruction could not be read; `problem` then says why. `category` is the
    object kind left after removing the spatial word ("left kettle" -> "kettle"), None for "left object".
    """

    names: list[str]
    spatial: Spatial | None = None
    template: int | None = None
    category: str | None = None
    problem: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.names)


def parse_instruction_rules(text: str) -> RuleParse:
    """Parse "place the ketchup bottle in the bin" and its paraphrases; best effort for other phrasings."""
    t = _normalize(text)
    if not t:
        return RuleParse([], problem="empty instruction")
    for num, pat in TEMPLATES.items():
        m = pat.match(t)
        if m:
            return _result(m.group("obj"), template=num)
    m = _LOOSE_RE.match(t)
    if m:
        return _result(m.group("obj"), notes=["not one of the paper's four templates; read verb ... bin"])
    m = _BIN_ONLY_RE.match(t)
    if m:
        return _result(m.group("obj"), notes=["no pick/place verb; took the words before 'the bin'"])
    m = _VERB_RE.match(t)
    if m:
        return _result(m.group("rest"), notes=[f"no receptacle named; assuming the {BIN_NAME}"])
    return RuleParse(
        [],
        problem=f"could not read {text!r}: expected e.g. 'place the ketchup bottle in the bin' or "
        "'put the left object into the bin'",
    )


def _result(obj_text: str, *, template: int | None = None, notes: list[str] | None = None) -> RuleParse:
    obj = _clean_object(obj_text)
    if not obj or obj in ("bin", BIN_NAME, "it") or re.fullmatch(_VERBS, obj):
        return RuleParse([], template=template, problem="no object named before the bin")
    spatial, category = _spatial(obj)
    if spatial is not None:
        obj = f"{spatial} {category or 'object'}"
    return RuleParse([obj, BIN_NAME], spatial, template, category if spatial else obj, notes=notes or [])


def _normalize(text: str) -> str:
    t = str(text).lower().replace("\u2019", "'")
    t = re.sub(r"[^a-z0-9'\- ]+", " ", t)
    t = re.sub(r"\s+", " ", t).strip(" -'")
    for _ in range(3):
        t = _POLITE_RE.sub("", t).strip()
    return t


def _clean_object(s: str) -> str:
    s = s.strip(" -'")
    s = re.sub(r"\s+(?:up|it)$", "", s)
    for _ in range(2):
        s = _ARTICLES_RE.sub("", s)
    return s.strip(" -'")


def _spatial(obj: str) -> tuple[Spatial | None, str | None]:
    """("left", None) for "left object" / "the one on the left"; ("left", "kettle") for "left kettle"."""
    side: str | None = None
    noun: str | None = None
    for pat in (_SPATIAL_PRE_RE, _SPATIAL_POST_RE, _SPATIAL_ALONE_RE):
        m = pat.match(obj)
        if m:
            side = m.group("side")
            noun = m.groupdict().get("noun")
            break
    if side is None:
        return None, None
    spatial: Spatial = "middle" if side in ("middle", "center", "centre") else side  # type: ignore[assignment]
    noun = _ARTICLES_RE.sub("", noun or "").strip()
    return spatial, (None if not noun or noun in _GENERIC else noun)
