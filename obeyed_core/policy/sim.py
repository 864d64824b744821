"""Policies in the sim loop: `expert` (ground truth, the demo generator) and grounded policies.

`sim.episode.run_episode` drives anything with reset(world, scenario) / act(obs) / done. A grounded
policy (openpi, grounded-geometric) must not see the world: GroundedRunner grounds each observation with
a PerceptionGrounder and hands the policy only the grounded observation and the raw proprioception.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
from obeyed_core.policy.base import Policy, make_policy
from obeyed_core.types import GroundedObservation, Observation


class GroundedRunner:
    """A grounded policy behind the grounding module, in run_episode's shape.

    Args:
        policy: the policy that acts on grounded observations.
        grounder: the PerceptionGrounder in front of it (started on the first observation of an episode).
    """

    def __init__(self, policy: Policy, grounder: PerceptionGrounder) -> None:
        self.policy = policy
        self.grounder = grounder
        self.name = policy.name
        self.last: GroundedObservation | None = None
        self._instruction = ""

    @property
    def done(self) -> bool:
        return bool(self.policy.done)

    @property
    def abstained(self) -> bool:
        return bool(getattr(self.policy, "abstained", False))

    @property
    def reason(self) -> str:
        return str(getattr(self.policy, "reason", ""))

    @property
    def phase(self) -> str:
        return str(getattr(self.policy, "phase", ""))

    def reset(self, world: Any, scenario: Any) -> None:  # noqa: ARG002 - the world stays out of reach on purpose
        self._instruction = scenario.instruction
        self.last = None
        self.policy.reset(self._instruction)

    def act(self, obs: Observation) -> np.ndarray:
        if self.last is None:
            self.last = self.grounder.start(self._instruction, obs)
        else:
            self.last = self.grounder.step(obs)
        return np.asarray(self.policy.act(self.last, obs), float)

    def close(self) -> None:
        self.grounder.close()
        close = getattr(self.policy, "close", None)
        if close is not None:
            close()


SIM_POLICIES = ("expert", "grounded-geometric", "openpi:HOST:PORT")


def make_sim_policy(spec: str, *, vlm: str = "oracle", segmenter: str = "sim", depth: str = "sim",
                    config: GrounderConfig | None = None, **options: Any) -> Any:
    """`expert` → the scripted expert; anything else → that policy behind a PerceptionGrounder."""
    if spec == "expert":
        from obeyed_core.sim.expert import ScriptedExpert

        return ScriptedExpert()
    # Geometric cross-view by default: metric sim depth makes the wrist selection a projection, no VLM call.
    cfg = config or GrounderConfig(crossview="geometric")
    policy = make_policy(spec, **options)
    return GroundedRunner(policy, PerceptionGrounder(segmenter=segmenter, vlm=vlm, depth=depth, config=cfg))
