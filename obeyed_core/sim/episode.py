"""Run one policy episode in the sim world, and the Wilson interval for success rates.

A policy is anything with `reset(world, scenario)`, `act(obs) -> (7,)` and a `done` property (the scripted
expert, a grounded policy, an openpi client wrapper). Each control step observes once (both cameras),
asks the policy, hands the action to `on_step` (recorders, the studio) and advances one 0.1 s period.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from obeyed_core.sim.scenarios import Scenario
from obeyed_core.sim.world import SimWorld
from obeyed_core.types import Observation

#: Control periods simulated after the episode ends so a dropped object comes to rest before judging.
SETTLE_STEPS = 5

OnStep = Callable[[int, Observation, np.ndarray], None]


class SimPolicy(Protocol):
    def reset(self, world: SimWorld, scenario: Scenario) -> None: ...

    def act(self, obs: Observation) -> np.ndarray: ...

    @property
    def done(self) -> bool: ...


@dataclass(frozen=True)
class EpisodeResult:
    """How one episode ended. For a scenario without a target, success means the policy abstained."""

    success: bool
    abstained: bool
    steps: int
    target: str | None
    reason: str
    in_bin: tuple[str, ...] = ()


def run_episode(
    world: SimWorld,
    scenario: Scenario,
    policy: SimPolicy,
    *,
    max_steps: int = 300,
    on_step: OnStep | None = None,
) -> EpisodeResult:
    """Reset the world and the policy, run until the policy is done or `max_steps`, then judge."""
    if max_steps <= 0:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    world.reset(scenario)
    policy.reset(world, scenario)
    steps = 0
    action = np.concatenate([world.joint_positions, [0.0]])
    while steps < max_steps:
        obs = world.observe(scenario.instruction)
        action = np.asarray(policy.act(obs), float).reshape(-1)
        if action.shape != (7,):
            raise ValueError(f"policy returned an action of shape {action.shape}, expected (7,)")
        if on_step is not None:
            on_step(steps, obs, action)
        world.set_targets(action)
        world.step_control()
        steps += 1
        if policy.done:
            break
    for _ in range(SETTLE_STEPS):
        world.set_targets(action)
        world.step_control()
    abstained = bool(getattr(policy, "abstained", False))
    ev = world.evaluate(scenario, abstained=abstained)
    reason = str(getattr(policy, "reason", "") or "")
    if not policy.done:
        reason = reason or f"not done after {max_steps} steps"
    if not ev.success:
        reason = f"{reason}; {ev.reason}" if reason else ev.reason
    return EpisodeResult(ev.success, abstained, steps, scenario.target, reason, ev.in_bin)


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
