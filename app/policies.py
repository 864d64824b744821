"""The studio's policy slot: the scripted expert or any `make_policy` backend behind one small interface.

The scripted expert is privileged (it reads the world's object poses) and acts on the raw observation;
VLA backends (openpi) act on the grounded observation. The live session only needs reset / act / done /
phase, so both are wrapped to that.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from obeyed_core.policy.base import EpisodeContext, Privileged
from obeyed_core.sim.scenarios import Scenario
from obeyed_core.types import GroundedObservation, Observation

EXPERT_SPEC = "expert"
EXPERT_LABEL = "scripted expert"


class StudioPolicy(Protocol):
    """What the live session drives: one episode at a time."""

    name: str

    @property
    def done(self) -> bool: ...

    @property
    def phase(self) -> str: ...

    @property
    def abstained(self) -> bool: ...

    @property
    def reason(self) -> str: ...

    def reset(self, world: Any, scenario: Scenario, instruction: str) -> None: ...

    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray: ...


class ExpertPolicy:
    """`obeyed_core.sim.expert.ScriptedExpert` (reach, grasp, lift, drop, retreat; abstains when absent)."""

    name = EXPERT_LABEL

    def __init__(self) -> None:
        from obeyed_core.sim.expert import ScriptedExpert

        self._expert = ScriptedExpert()

    @property
    def done(self) -> bool:
        return self._expert.status.done

    @property
    def phase(self) -> str:
        return self._expert.status.phase

    @property
    def abstained(self) -> bool:
        return self._expert.status.abstained

    @property
    def reason(self) -> str:
        return self._expert.status.reason

    def reset(self, world: Any, scenario: Scenario, instruction: str) -> None:
        self._expert.reset(EpisodeContext(instruction, privileged=Privileged(world, scenario.target)))

    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray:
        return np.asarray(self._expert.act(grounded, obs), np.float64)


class BackendPolicy:
    """A `make_policy(spec)` backend (e.g. "openpi:HOST:PORT"): acts on the grounded observation."""

    def __init__(self, spec: str) -> None:
        from obeyed_core.policy import make_policy

        self._policy = make_policy(spec)
        self.name = str(self._policy.name)
        self._abstained = False

    @property
    def done(self) -> bool:
        return self._policy.status.done

    @property
    def phase(self) -> str:
        return self._policy.status.phase

    @property
    def abstained(self) -> bool:
        return self._policy.status.abstained

    @property
    def reason(self) -> str:
        return self._policy.status.reason

    def reset(self, world: Any, scenario: Scenario, instruction: str) -> None:
        self._policy.reset(EpisodeContext(instruction))

    def act(self, grounded: GroundedObservation | None, obs: Observation) -> np.ndarray:
        if grounded is None:
            raise RuntimeError(f"policy {self.name} needs a grounded observation: press 'ground now' first")
        return np.asarray(self._policy.act(grounded, obs), np.float64)


def make_studio_policy(spec: str) -> StudioPolicy:
    """"expert" (or "scripted expert") -> the scripted expert; anything else goes to `make_policy`."""
    s = spec.strip()
    if s in (EXPERT_SPEC, EXPERT_LABEL, ""):
        return ExpertPolicy()
    return BackendPolicy(s)
