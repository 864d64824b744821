"""The scripted expert and the episode runner: friction picks at k = 0, abstention, speed limits, the CI."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from obeyed_core.episode.meta import Outcome
from obeyed_core.episode.runner import EpisodeRunner, wilson_interval
from obeyed_core.policy.base import EpisodeContext, PolicyStatus
from obeyed_core.policy.planner import SPEED_FRACTION
from obeyed_core.robot.ur10e import MAX_VELOCITY, Q_HOME
from obeyed_core.sim.expert import ScriptedExpert
from obeyed_core.sim.scenarios import Scenario, sample_scenario
from obeyed_core.sim.world import SimWorld
from obeyed_core.types import Observation


class _Trace:
    """A recording for the runner: actions, proprioception and the target's height per step."""

    path = Path("trace.mcap")

    def __init__(self, world: SimWorld, target: str | None) -> None:
        self.world, self.target = world, target
        self.actions: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.target_z: list[float] = []
        self.opening: list[float] = []
        self.shapes: set[tuple[int, ...]] = set()

    def add_step(self, t: float, obs: Observation, grounded: object, action: np.ndarray, *,
                 T_world_tcp: np.ndarray | None = None) -> None:
        assert t == pytest.approx(len(self.actions) / 10.0) and T_world_tcp is not None
        assert obs.wrist.depth is not None
        self.shapes.add(obs.base.rgb.shape)
        self.actions.append(action.copy())
        self.q.append(obs.q.copy())
        self.opening.append(self.world.gripper_opening)
        if self.target:
            self.target_z.append(float(self.world.object_center(self.target)[2]))

    def finish(self, outcome: Outcome) -> Path:
        self.outcome = outcome
        return self.path


def run(world: SimWorld, sc: Scenario, policy: object, trace: _Trace | None = None, max_steps: int = 300) -> Outcome:
    return EpisodeRunner(world, sc, policy, recording=trace, max_steps=max_steps).run()  # type: ignore[arg-type]


@pytest.fixture
def small_world(sim_world: SimWorld) -> Iterator[SimWorld]:
    """The shared world with small cameras for a whole episode (physics is the same), restored after."""
    size = (sim_world.config.width, sim_world.config.height)
    sim_world.set_camera_size(180, 135)
    try:
        yield sim_world
    finally:
        sim_world.set_camera_size(*size)


@pytest.mark.sim
@pytest.mark.parametrize("seed", [0, 1])
def test_expert_picks_the_target_into_the_bin(small_world: SimWorld, seed: int) -> None:
    sim_world = small_world
    sc = sample_scenario("distractors", k=0, seed=seed)
    trace = _Trace(sim_world, sc.target)
    expert = ScriptedExpert()
    result = run(sim_world, sc, expert, trace)
    assert trace.shapes == {(135, 180, 3)}
    assert isinstance(result, Outcome) and trace.outcome == result
    assert result.success, result.reason
    assert not result.abstained and result.target == sc.target and result.in_bin == (sc.target,)
    assert expert.status.done and result.steps == len(trace.actions) < 300
    acts = np.array(trace.actions)
    # 10 Hz joint targets never ask for more than the expert's share of the UR10e speed limits
    dq = np.abs(np.diff(np.concatenate([Q_HOME[None], acts[:, :6]]), axis=0))
    assert np.all(dq <= MAX_VELOCITY * SPEED_FRACTION * 0.1 + 1e-9)
    # the gripper closed on the object (pads stopped on it, not fully shut) while it rose: a friction grasp
    closed = acts[:, 6] == 1.0
    assert closed.any() and set(np.unique(acts[:, 6])) <= {0.0, 1.0}
    z = np.array(trace.target_z)
    carried = closed & (z > z[0] + 0.1)
    assert carried.sum() >= 5
    assert min(np.array(trace.opening)[carried]) > 0.01
    # proprioception: binary gripper, 6 joints that follow the targets
    q = np.array(trace.q)
    assert set(np.unique(q[:, 6])) == {0.0, 1.0}
    assert np.abs(q[1:, :6] - acts[:-1, :6]).max() < 0.01
    # ends back home, open
    np.testing.assert_allclose(sim_world.joint_positions, Q_HOME, atol=0.01)
    assert sim_world.gripper_opening > 0.08


@pytest.mark.sim
def test_expert_abstains_when_the_target_is_absent(sim_world: SimWorld) -> None:
    sc = sample_scenario("absent", seed=3)
    assert sc.target is None and sc.queried not in sc.names
    expert = ScriptedExpert()
    trace = _Trace(sim_world, None)
    result = run(sim_world, sc, expert, trace)
    assert result.abstained and result.success and expert.status.phase == "abstain"
    assert trace.shapes == {(540, 720, 3)}  # the shared world is back at full size
    assert result.in_bin == ()
    for a in trace.actions:
        np.testing.assert_allclose(a, np.concatenate([Q_HOME, [0.0]]))
    assert sim_world.object_displacement(sc.names[0]) < 0.002


class _Idle:
    """A policy that never finishes: holds home."""

    name, privileged, needs_grounding, info = "idle", False, False, {}
    status = PolicyStatus(phase="idle")

    def reset(self, context: EpisodeContext) -> None:
        assert context.privileged is None

    def act(self, grounded: object, obs: Observation) -> np.ndarray:
        return np.concatenate([Q_HOME, [0.0]])

    def close(self) -> None:
        pass


@pytest.mark.sim
def test_the_runner_reports_why_a_policy_failed(sim_world: SimWorld) -> None:
    sc = sample_scenario("distractors", k=1, seed=4)
    result = run(sim_world, sc, _Idle(), max_steps=3)
    assert not result.success and result.steps == 3 and not result.abstained
    assert result.cut_at_limit and result.ended_by == "cut at limit"
    assert "not done after 3 steps" in result.reason and f"{sc.target} is not in the bin" in result.reason
    # an absent scene is not a success for a policy that does not abstain, even if nothing moved
    absent = run(sim_world, sample_scenario("absent", seed=0), _Idle(), max_steps=2)
    assert not absent.success and "did not abstain" in absent.reason
    with pytest.raises(ValueError):
        run(sim_world, sc, _Idle(), max_steps=0)


def test_wilson_interval_matches_the_closed_form() -> None:
    lo, hi = wilson_interval(18, 20)
    assert lo == pytest.approx(0.6990, abs=1e-4) and hi == pytest.approx(0.9721, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(1 - hi) and lo < 0.5 < hi
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
