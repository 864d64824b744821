"""Spatial references ("the left / middle / right object") on synthetic proposals: image x decides."""

from __future__ import annotations

import numpy as np
import pytest

from obeyed_core.grounding.spatial import resolve_spatial, spatial_word
from obeyed_core.types import ProposalClass, Proposals

H, W = 40, 100


def _props(items: list[tuple[ProposalClass, int, int]]) -> Proposals:
    """One rectangular proposal per (class, x0, x1) column range; mark k + 1 is items[k]."""
    masks = np.zeros((len(items), H, W), bool)
    for k, (_, x0, x1) in enumerate(items):
        masks[k, 10:30, x0:x1] = True
    return Proposals(masks=masks, classes=[c for c, _, _ in items], scores=np.ones(len(items), np.float32))


@pytest.mark.parametrize(("text", "word"), [
    ("put the left object in the bin", "left"),
    ("pick up the leftmost item", "left"),
    ("the Right one please", "right"),
    ("grab the centre object", "middle"),
    ("grab the center one", "middle"),
    ("the middle item", "middle"),
    ("put the red can in the bin", None),
    ("the left side of the table", None),  # a position word that names no object
])
def test_spatial_word(text: str, word: str | None) -> None:
    assert spatial_word(text) == word


def test_left_middle_right_by_image_x_not_by_mark_order() -> None:
    props = _props([("object", 70, 80), ("object", 5, 15), ("object", 40, 50)])
    assert resolve_spatial("left", props, set()) == ([2], "")
    assert resolve_spatial("middle", props, set()) == ([3], "")
    assert resolve_spatial("right", props, set()) == ([1], "")


def test_the_robot_excluded_marks_and_empty_masks_are_not_candidates() -> None:
    props = _props([("robot_arm", 0, 5), ("object", 20, 30), ("object", 60, 70), ("object", 90, 99),
                    ("object", 0, 0)])  # mark 5: an empty mask
    # mark 4 is the receptacle (the caller excludes it): the rightmost object is then mark 3
    assert resolve_spatial("right", props, {4}) == ([3], "")
    assert resolve_spatial("left", props, {4}) == ([2], "")


def test_no_single_middle_among_an_even_count() -> None:
    marks, reason = resolve_spatial("middle", _props([("object", 5, 15), ("object", 40, 50)]), set())
    assert marks == [] and "no single middle object among 2" in reason


def test_no_candidates_and_unknown_words() -> None:
    marks, reason = resolve_spatial("left", _props([("robot_arm", 0, 10), ("object", 40, 50)]), {2})
    assert marks == [] and "no object to call 'left'" in reason
    with pytest.raises(ValueError, match="unknown spatial reference 'top'"):
        resolve_spatial("top", _props([("object", 40, 50)]), set())
