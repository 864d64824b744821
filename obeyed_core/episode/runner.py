"""The one episode loop: `EpisodeRunner.tick()` does one control period of one episode.

An episode always starts from a fresh reset of its scenario. Each tick while acting: ground the current
observation (when a grounding is attached: one session per episode, stepped every tick), ask the policy,
record the step, command the arm, advance one control period, observe. When the policy reports done, or
the step limit is hit, the arm holds its last target for `settle_steps` periods so a dropped object comes
to rest, then the world judges the scenario and the runner returns the typed `Outcome` (and finishes the
recording with it). The CLI, the evaluations and the studio's worker thread all drive this class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from obeyed_core.episode.meta import Outcome
from obeyed_core.policy.base import ACTION_DIM, EpisodeContext, Policy, Privileged
from obeyed_core.sim.scenarios import Scenario
from obeyed_core.types import GroundedObservation, Observation

#: Control periods simulated after the episode ends so a dropped object comes to rest before judging.
SETTLE_STEPS = 5
DEFAULT_MAX_STEPS = 300
Stage = Literal["acting", "settling", "ended"]


class EpisodeWorld(Protocol):
    """The part of the sim world the runner drives (SimWorld; fakes in fast tests)."""

    @property
    def joint_positions(self) -> np.ndarray: ...

    @property
    def tcp_pose(self) -> np.ndarray: ...

    def reset(self, scenario: Scenario) -> Any: ...

    def observe(self, instruction: str) -> Observation: ...

    def set_targets(self, action: np.ndarray) -> None: ...

    def step_control(self) -> None: ...

    def evaluate(self, scenario: Scenario, *, abstained: bool = False) -> Any: ...


class GroundingSteps(Protocol):
    """One episode's grounding (pipeline.GroundingSession): its first step grounds from scratch."""

    def step(self, obs: Observation) -> GroundedObservation: ...


class Grounding(Protocol):
    """The grounding module as the runner calls it (PerceptionGrounder): one session per episode."""

    def begin(self, instruction: str) -> GroundingSteps: ...


class Recording(Protocol):
    """Where the steps go (record.episodes.EpisodeRecording)."""

    @property
    def path(self) -> Path: ...

    def add_step(self, t: float, obs: Observation, grounded: GroundedObservation | None, action: np.ndarray,
                 *, T_world_tcp: np.ndarray | None = None) -> None: ...

    def finish(self, outcome: Outcome) -> Path: ...


@dataclass(frozen=True)
class StepResult:
    """What one tick did. `obs` is the latest observation (after the tick: the frame the next tick acts on);
    `grounded` grounds `acted_on`, the observation this tick's policy step acted on (None while settling).
    A display shows `acted_on` with `grounded`: `obs` with it would draw the selection a frame late.
    `outcome` is set once."""

    stage: Stage
    steps: int
    obs: Observation
    grounded: GroundedObservation | None
    action: np.ndarray | None
    outcome: Outcome | None = None
    acted_on: Observation | None = None


class EpisodeRunner:
    """One episode of `policy` in `world` on `scenario`; see the module docstring.

    Args:
        grounding: grounds every step; required by policies with `needs_grounding`, optional for the
            expert (then its recording carries marks and grounded views too).
        recording: receives every step and the final outcome.
        max_steps: the step limit; reaching it ends the episode with `Outcome.cut_at_limit`.
        instruction: overrides the scenario's instruction (the studio's operator may edit it).
        controller: written to the outcome ("policy" or "teleop").
        observe_while_settling: render during the settle phase too (a live display wants it).
    """

    def __init__(self, world: EpisodeWorld, scenario: Scenario, policy: Policy, *,
                 grounding: Grounding | None = None, recording: Recording | None = None,
                 max_steps: int = DEFAULT_MAX_STEPS, settle_steps: int = SETTLE_STEPS,
                 instruction: str | None = None, control_hz: float = 10.0, controller: str = "policy",
                 observe_while_settling: bool = False) -> None:
        if max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        if policy.needs_grounding and grounding is None:
            raise ValueError(f"policy {policy.name} acts on grounded observations: give the runner a grounding")
        self.world, self.scenario, self.policy = world, scenario, policy
        self.grounding, self.recording = grounding, recording
        self.max_steps, self.settle_steps = int(max_steps), int(settle_steps)
        self.instruction = scenario.instruction if instruction is None else instruction
        self.control_hz, self.controller = float(control_hz), controller
        self.observe_while_settling = observe_while_settling
        self.stage: Stage = "acting"
        self.steps = 0
        self.outcome: Outcome | None = None
        self.obs: Observation | None = None
        self.grounded: GroundedObservation | None = None
        #: This episode's grounding session (None without a grounding); opened by start().
        self.session: GroundingSteps | None = None
        self._action: np.ndarray | None = None
        self._settled = 0
        self._started = False

    # ------------------------------------------------------------------------------------------ driving
    def start(self) -> Observation:
        """Reset the world to the scenario and the policy to the episode; observe the first frame."""
        self.world.reset(self.scenario)
        privileged = Privileged(self.world, self.scenario.target) if self.policy.privileged else None  # type: ignore[arg-type]
        task = {"protocol": self.scenario.protocol, "k": self.scenario.k, "seed": self.scenario.seed,
                "background": self.scenario.background}
        self.policy.reset(EpisodeContext(self.instruction, self.control_hz, task, privileged))
        self._action = np.concatenate([self.world.joint_positions, [0.0]])
        self.obs = self.world.observe(self.instruction)
        self.session = self.grounding.begin(self.instruction) if self.grounding is not None else None
        self._started = True
        return self.obs

    @property
    def done(self) -> bool:
        return self.stage == "ended"

    def tick(self) -> StepResult:
        """One control period: a policy step, a settle step, or (on the last one) the judgement."""
        if not self._started:
            self.start()
        if self.stage == "ended":
            raise RuntimeError("tick() after the episode ended")
        action, acted_on = None, None
        if self.stage == "acting":
            acted_on = self.obs
            action = self._act()
        else:
            self._settle()
        assert self.obs is not None
        return StepResult(self.stage, self.steps, self.obs, self.grounded, action, self.outcome, acted_on)

    def run(self) -> Outcome:
        """Tick until the episode ends; a failure mid-episode still finishes the recording."""
        try:
            while not self.done:
                self.tick()
        except BaseException as e:
            self.abort(e)
            raise
        assert self.outcome is not None
        return self.outcome

    def end(self, ended_by: str) -> Outcome:
        """End now (operator, reset, shutdown): judge the world as it is, without settling."""
        if self.outcome is not None:
            return self.outcome
        return self._judge(ended_by)

    def abort(self, error: BaseException) -> Outcome:
        """End after an error: the recording is finished with a failure that names it."""
        if self.outcome is not None:
            return self.outcome
        out = Outcome(success=False, steps=self.steps, target=self.scenario.target,
                      reason=f"error: {type(error).__name__}: {error}", ended_by="error", controller=self.controller)
        return self._close(out)

    # ------------------------------------------------------------------------------------------ stages
    def _act(self) -> np.ndarray:
        assert self.obs is not None
        obs = self.obs
        if self.session is not None:
            self.grounded = self.session.step(obs)
        action = np.asarray(self.policy.act(self.grounded, obs), np.float64).reshape(-1)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"policy {self.policy.name} returned an action of shape {action.shape}, "
                             f"expected ({ACTION_DIM},)")
        if self.recording is not None:
            self.recording.add_step(self.steps / self.control_hz, obs, self.grounded, action,
                                    T_world_tcp=np.asarray(self.world.tcp_pose))
        self.world.set_targets(action)
        self.world.step_control()
        self.steps += 1
        self._action = action
        if self.policy.status.done or self.steps >= self.max_steps:
            self.stage = "settling"
            if self.observe_while_settling:
                self.obs = self.world.observe(self.instruction)
        else:
            self.obs = self.world.observe(self.instruction)
        return action

    def _settle(self) -> None:
        if self._settled >= self.settle_steps:
            self._judge("policy done" if self.policy.status.done else "cut at limit")
            return
        assert self._action is not None
        self.world.set_targets(self._action)
        self.world.step_control()
        self._settled += 1
        if self.observe_while_settling:
            self.obs = self.world.observe(self.instruction)
        if self._settled >= self.settle_steps:
            self._judge("policy done" if self.policy.status.done else "cut at limit")

    def _judge(self, ended_by: str) -> Outcome:
        status = self.policy.status
        ev = self.world.evaluate(self.scenario, abstained=status.abstained)
        cut = ended_by == "cut at limit"
        reason = status.reason
        if cut:
            reason = f"cut at limit: not done after {self.max_steps} steps" + (f" ({reason})" if reason else "")
        if not ev.success:
            reason = f"{reason}; {ev.reason}" if reason else str(ev.reason)
        out = Outcome(success=bool(ev.success), abstained=status.abstained, steps=self.steps,
                      target=self.scenario.target, reason=reason or str(ev.reason), in_bin=tuple(ev.in_bin),
                      ended_by=ended_by, controller=self.controller, cut_at_limit=cut, policy_reason=status.reason)
        return self._close(out)

    def _close(self, outcome: Outcome) -> Outcome:
        self.outcome, self.stage = outcome, "ended"
        if self.recording is not None:
            self.recording.finish(outcome)
        return outcome


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (the 95 % CI with z = 1.96)."""
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


#: The `--policy` strings the sim understands.
SIM_POLICIES = ("expert", "grounded-geometric", "openpi:HOST:PORT")


def build_policy(spec: str, **options: Any) -> Policy:
    """The policy a `--policy` string names, the scripted expert included (it registers as "expert")."""
    import obeyed_core.sim.expert  # noqa: F401  (registers "expert" with the policy registry)
    from obeyed_core.policy.registry import make_policy

    return make_policy(spec, **options)
