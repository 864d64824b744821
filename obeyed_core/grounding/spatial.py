"""Spatial references: "the left / middle / right object", as seen in the base camera image.

A VLM reads numbers better than it compares positions, and the answer is plain geometry once the
candidates are known: order the object proposals (not the robot, not the receptacle) by image x.
"""

from __future__ import annotations

import re

import numpy as np

from obeyed_core.types import Proposals

SPATIAL_WORDS = ("left", "middle", "right")
_SPATIAL_RE = re.compile(r"\b(left|middle|center|centre|right)(?:most)?\s+(?:object|one|item)\b", re.I)


def spatial_word(text: str) -> str | None:
    """'left' / 'middle' / 'right' when `text` names an object by position, else None."""
    m = _SPATIAL_RE.search(text)
    if not m:
        return None
    w = m.group(1).lower()
    return "middle" if w in ("center", "centre") else w


def resolve_spatial(word: str, proposals: Proposals, exclude: set[int]) -> tuple[list[int], str]:
    """The mark of the left / middle / right object proposal (1-based), with a reason when there is none."""
    if word not in SPATIAL_WORDS:
        raise ValueError(f"unknown spatial reference {word!r}; expected one of {SPATIAL_WORDS}")
    cands = [i + 1 for i, c in enumerate(proposals.classes) if c == "object" and (i + 1) not in exclude]
    cands = [m for m in cands if proposals.masks[m - 1].any()]
    if not cands:
        return [], f"no object to call '{word}': no object proposals besides the receptacle"
    xs = [float(np.nonzero(proposals.masks[m - 1])[1].mean()) for m in cands]
    order = [m for _, m in sorted(zip(xs, cands, strict=True))]
    if word == "left":
        return [order[0]], ""
    if word == "right":
        return [order[-1]], ""
    if len(order) % 2 == 0:
        return [], f"no single middle object among {len(order)} objects"
    return [order[len(order) // 2]], ""
