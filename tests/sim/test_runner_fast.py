"""The episode runner on a fake world (no SAPIEN): stages, settle, limit, judging, recording, abstention."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from app.teleop import TeleopController, TeleopPolicy
from obeyed_core.episode.meta import Outcome
from obeyed_core.episode.runner import EpisodeRunner
from obeyed_core.policy.base import EpisodeContext, PolicyStatus
from obeyed_core.sim.scenarios import sample_scenario


class FakeWorld:
    def __init__(self) -> None:
        self.joint_positions = np.zeros(6)
        self.tcp_pose = np.eye(4)
        self.log: list[str] = []

    def reset(self, scenario: object) -> None:
        self.log.append("reset")

    def observe(self, instruction: str) -> object:
        self.log.append("observe")
        return SimpleNamespace(q=np.zeros(7), instruction=instruction)

    def set_targets(self, action: np.ndarray) -> None:
        self.log.append("target")

    def step_control(self) -> None:
        self.log.append("step")

    def evaluate(self, scenario: object, *, abstained: bool = False) -> object:
        ok = abstained and getattr(scenario, "target", None) is None
        return SimpleNamespace(success=ok, in_bin=(), reason="abstained" if ok else "the policy did not abstain")


class Scripted:
    """Done (and maybe abstained) after `n` steps."""

    name, privileged, needs_grounding = "scripted", False, False

    def __init__(self, n: int, abstain: bool = False) -> None:
        self.n, self.abstain, self.k, self.info = n, abstain, 0, {}

    def reset(self, context: EpisodeContext) -> None:
        self.k = 0

    def act(self, grounded: object, obs: object) -> np.ndarray:
        self.k += 1
        return np.zeros(7)

    @property
    def status(self) -> PolicyStatus:
        done = self.k >= self.n
        return PolicyStatus(done=done, abstained=done and self.abstain, reason="abstained: x" if done and
                            self.abstain else "")

    def close(self) -> None:
        pass


class Rec:
    path = Path("fake.mcap")

    def __init__(self) -> None:
        self.steps: list[float] = []
        self.outcome: Outcome | None = None

    def add_step(self, t, obs, grounded, action, *, T_world_tcp=None) -> None:  # noqa: ANN001
        self.steps.append(t)

    def finish(self, outcome: Outcome) -> Path:
        self.outcome = outcome
        return self.path


ABSENT = sample_scenario("absent", seed=0)


def test_done_then_settle_then_judge_in_one_tick_each() -> None:
    world, rec = FakeWorld(), Rec()
    runner = EpisodeRunner(world, ABSENT, Scripted(2, abstain=True), recording=rec, settle_steps=3)  # type: ignore[arg-type]
    stages = [runner.tick().stage for _ in range(5)]
    assert stages == ["acting", "settling", "settling", "settling", "ended"]
    assert world.log.count("step") == 2 + 3 and world.log[0] == "reset"
    assert rec.steps == [0.0, 0.1] and rec.outcome == runner.outcome
    assert runner.outcome.success and runner.outcome.abstained and runner.outcome.ended_by == "policy done"
    with pytest.raises(RuntimeError):
        runner.tick()


def test_the_limit_cuts_and_says_so() -> None:
    out = EpisodeRunner(FakeWorld(), ABSENT, Scripted(100), max_steps=4, settle_steps=0).run()  # type: ignore[arg-type]
    assert out.cut_at_limit and out.ended_by == "cut at limit" and out.steps == 4
    assert "cut at limit: not done after 4 steps" in out.reason and not out.success


def test_teleop_never_abstains_so_an_absent_scene_is_a_failure() -> None:
    policy = TeleopPolicy(TeleopController())
    out = EpisodeRunner(FakeWorld(), ABSENT, policy, max_steps=3, controller="teleop").run()  # type: ignore[arg-type]
    assert not out.abstained and not out.success and out.controller == "teleop" and out.cut_at_limit


def test_an_error_mid_episode_still_finishes_the_recording() -> None:
    class Broken(Scripted):
        def act(self, grounded: object, obs: object) -> np.ndarray:
            raise RuntimeError("boom")

    rec = Rec()
    runner = EpisodeRunner(FakeWorld(), ABSENT, Broken(3), recording=rec)  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="boom"):
        runner.run()
    assert rec.outcome is not None and rec.outcome.ended_by == "error" and "boom" in rec.outcome.reason


def test_a_grounded_policy_without_grounding_is_refused() -> None:
    p = Scripted(1)
    p.needs_grounding = True
    with pytest.raises(ValueError, match="grounding"):
        EpisodeRunner(FakeWorld(), ABSENT, p)  # type: ignore[arg-type]
