"""Judging an episode from where the objects ended: what is in the bin, and did the task succeed.

Pure geometry on object centres and lowest points (no SAPIEN), so the rules can be read and tested alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from obeyed_core.robot.cell import BIN_SIZE, BIN_WALL
from obeyed_core.sim import layout
from obeyed_core.sim.scenarios import Scenario

#: An object counts as in the bin if its centre is in the bin's inner box and below rim + this margin.
BIN_RIM_MARGIN = 0.03


@dataclass(frozen=True)
class Evaluation:
    """Outcome of one episode as the world judges it; truthy when it succeeded."""

    success: bool
    in_bin: tuple[str, ...]
    reason: str

    def __bool__(self) -> bool:
        return self.success


def in_bin(center: np.ndarray, lowest_z: float) -> bool:
    """Object centre inside the bin's inner box (x, y) and either below its rim + BIN_RIM_MARGIN or, for a
    tall object standing in it, with its lowest point inside the bin (below the rim by BIN_RIM_MARGIN):
    an object lying across the walls has neither."""
    c = center
    bx, by = layout.BIN_CENTER
    sx, sy, sz = BIN_SIZE
    w = BIN_WALL
    if not (abs(c[0] - bx) <= sx / 2 - w and abs(c[1] - by) <= sy / 2 - w and c[2] > 0.0):
        return False
    return bool(c[2] <= sz + BIN_RIM_MARGIN or lowest_z <= sz - BIN_RIM_MARGIN)


def evaluate(scenario: Scenario, inside: tuple[str, ...], *, abstained: bool) -> Evaluation:
    """Success: the target ends in the bin and no other object does. For a scenario without a target
    ("absent"): the policy abstained and nothing went into the bin."""
    if scenario.target is None:
        if inside:
            return Evaluation(False, inside, f"no target, but {', '.join(inside)} went into the bin")
        if not abstained:
            return Evaluation(False, inside, "no target, and the policy did not abstain")
        return Evaluation(True, inside, "abstained")
    others = [n for n in inside if n != scenario.target]
    if scenario.target not in inside:
        return Evaluation(False, inside, f"{scenario.target} is not in the bin")
    if others:
        return Evaluation(False, inside, f"{', '.join(others)} also went into the bin")
    return Evaluation(True, inside, "target in the bin")
