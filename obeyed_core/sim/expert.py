"""The scripted demo generator: the pick-place planner driven by the simulator's ground truth, as a policy.

It reads the sim's ground truth (object poses) — it is the expert that makes demonstrations, not a policy
under test — and emits what a teleoperator's robot would log: 7-d joint + gripper targets at the sim's
10 Hz control rate. The motion is `policy.planner.PickPlacePlanner`'s, the same the grounded-geometric
policy uses. Nothing is attached or teleported: the object moves only because the pads squeeze it (the
scenario sampler keeps the finger positions of the target's grasp free of other objects).
"""

from __future__ import annotations

import numpy as np

from obeyed_core.policy.base import EpisodeContext, PolicyStatus
from obeyed_core.policy.planner import SPEED_FRACTION, PickPlacePlanner
from obeyed_core.policy.registry import register_policy
from obeyed_core.sim import layout
from obeyed_core.types import GroundedObservation, Observation


class ScriptedExpert(PickPlacePlanner):
    """The demonstration generator as a policy: privileged, it plans on the simulator's ground truth.

    `act` ignores both observations (None is fine where no images are wanted, e.g. benchmarks); they are
    what a recorder keeps beside the action.
    """

    name = "scripted expert"
    privileged = True
    needs_grounding = False

    def __init__(self, *, speed_fraction: float = SPEED_FRACTION) -> None:
        super().__init__(control_hz=layout.CONTROL_HZ, speed_fraction=speed_fraction)
        self.info: dict = {}

    def reset(self, context: EpisodeContext) -> None:
        if context.privileged is None:
            raise ValueError("the scripted expert is privileged: reset it with EpisodeContext.privileged "
                             "(the world and the scenario's target)")
        self.begin(context.privileged.world, context.privileged.target)

    def act(self, grounded: GroundedObservation | None, obs: Observation | None) -> np.ndarray:
        del grounded, obs
        action = self.next_target()
        self.info = {"phase": self._phase}
        return action

    @property
    def status(self) -> PolicyStatus:
        return PolicyStatus(done=self._done, abstained=self.abstained, reason=self.reason, phase=self._phase)

    def close(self) -> None:
        pass


def _make_expert(arg: str, /, **options: object) -> ScriptedExpert:
    if arg:
        raise ValueError(f"expert takes no argument, got {arg!r}")
    return ScriptedExpert(**options)  # type: ignore[arg-type]


register_policy("expert", _make_expert)
