"""The policy protocol and the registry that turns a `--policy` string into a policy.

A policy is what sits after the grounding module in the data flow: each control cycle it gets the
grounded observation (what a VLA may see) and the raw observation (proprioception and camera
calibration), and returns the next 7-d joint + gripper target. Backends are chosen by a string, like
every other stage: `openpi:HOST:PORT`, `expert`, `grounded-geometric`.

Every policy answers the same three calls: `reset(EpisodeContext)` once per episode, `act(grounded, obs)`
once per control cycle, and `status` (a frozen `PolicyStatus`: done, abstained, reason, phase) whenever a
runner or a display asks. A *privileged* policy (the scripted expert that makes demonstrations) reads the
simulator's ground truth; it gets the world only through `EpisodeContext.privileged`, which runners fill
only for policies that declare `privileged = True`. Grounded policies never see the world.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from obeyed_core.types import GroundedObservation, Observation

#: Length of an action: six absolute joint targets (rad) + a binary gripper (1 = closed).
ACTION_DIM = 7


class PolicyError(RuntimeError):
    """Base class of the errors a policy backend raises (server failures, bad replies, lost connections)."""


@dataclass(frozen=True)
class PolicyStatus:
    """Where a policy stands in its episode.

    Attributes:
        done: the policy will not move any more this episode (finished, failed, or abstained).
        abstained: it declined the task (the instruction names nothing on the table); for a scenario
            without a target this is the correct answer.
        reason: why it is done / abstained / failed ("" while acting).
        phase: a short label for displays ("approach", "acting", "abstain", ...).
    """

    done: bool = False
    abstained: bool = False
    reason: str = ""
    phase: str = ""


class ObjectGeometry(Protocol):
    """The sizes a pick planner needs of one object (metres)."""

    @property
    def height(self) -> float: ...

    @property
    def grasp_height(self) -> float: ...


class PrivilegedWorld(Protocol):
    """What a privileged policy may read of the world: object poses and sizes, the bin, the arm."""

    @property
    def object_names(self) -> list[str]: ...

    @property
    def joint_positions(self) -> np.ndarray: ...

    @property
    def gripper_opening(self) -> float: ...

    @property
    def bin_xy(self) -> tuple[float, float]: ...

    def object_pose(self, name: str) -> np.ndarray: ...

    def object_spec(self, name: str) -> ObjectGeometry: ...

    def object_center(self, name: str) -> np.ndarray: ...


@dataclass(frozen=True)
class Privileged:
    """Ground truth handed to a privileged policy: the live world and the scenario's target (None: absent)."""

    world: PrivilegedWorld
    target: str | None


@dataclass(frozen=True)
class EpisodeContext:
    """Everything a policy is told when an episode starts.

    Attributes:
        instruction: the operator's instruction, as the grounding module receives it.
        control_hz: the control rate `act` is called at.
        task: public facts about the task (scenario protocol, k, seed, background); never the answer.
        privileged: ground truth, only for policies with `privileged = True` (None for the rest).
    """

    instruction: str
    control_hz: float = 10.0
    task: Mapping[str, Any] = field(default_factory=dict)
    privileged: Privileged | None = None


@runtime_checkable
class Policy(Protocol):
    """A closed-loop controller: `reset` once per episode, then `act` once per control cycle.

    Attributes:
        name: Shown to users and written to recordings, e.g. "openpi:gpu-box:8000".
        privileged: True for a policy that reads ground truth through `EpisodeContext.privileged`.
        needs_grounding: True when `act` needs a GroundedObservation (runners then ground every step).
        info: Diagnostics of the last `act` (server timing, round-trip ms, chunk position, ...), recorded
            beside each step. Plain JSON-able values only.
    """

    name: str
    privileged: bool
    needs_grounding: bool
    info: dict[str, Any]

    def reset(self, context: EpisodeContext) -> None:
        """Start a new episode; forget any queued actions."""
        ...

    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray:
        """Return the next target, shape (7,) float64: six joint angles (rad) + gripper (0 open, 1 closed)."""
        ...

    @property
    def status(self) -> PolicyStatus:
        """Done / abstained / reason / phase after the last `act` (or `reset`)."""
        ...

    def close(self) -> None:
        """Release connections or other resources (a no-op for most policies)."""
        ...
