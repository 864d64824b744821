"""The live session on the real SAPIEN world: teleop refusals leave the arm, every episode becomes one MCAP file."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from app.session import LiveSession, ScenarioChoice
from obeyed_core.pipeline import PerceptionGrounder
from obeyed_core.record import EpisodeReader, list_episodes
from obeyed_core.sim.world import SimWorld

pytestmark = pytest.mark.sim


def _until(cond: Callable[[], bool], timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("condition not met in time")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def session(sim_world: SimWorld, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSession]:
    s = LiveSession(sim_world, PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim"),
                    episodes_dir=tmp_path_factory.mktemp("episodes"), realtime=False)
    s.start(ScenarioChoice(protocol="distractors", k=1, seed=3))
    yield s
    s.stop()
    s.grounder.close()


def _ticks(s: LiveSession, n: int) -> None:
    start = s.step
    _until(lambda: s.step >= start + n)


def test_first_snapshot_is_grounded_by_the_sim_oracle(session: LiveSession) -> None:
    snap = session.latest()
    assert snap is not None and snap.grounded is not None
    assert snap.status.vlm == "sim oracle" and snap.status.instruction == session.scenario.instruction
    assert snap.grounded.names[0] == session.scenario.target
    assert snap.grounded.base.selection.marks[session.scenario.target]  # the target is selected in the base view


def test_unreachable_teleop_pose_leaves_the_arm_and_records_nothing(session: LiveSession) -> None:
    session.reset()
    _ticks(session, 3)
    q0 = session.call(lambda: session.world.joint_positions.copy())
    far = np.eye(4)
    far[:3, 3] = (2.5, 0.0, 0.3)
    res = session.teleop_pose_now(far)
    assert not res.ok and "unreachable" in res.message
    # Read before ticking: the operator message expires after 10 s, which 5 ticks can take on a loaded machine.
    assert "unreachable" in session.call(lambda: session.status.message)
    _ticks(session, 5)
    q1 = session.call(lambda: session.world.joint_positions.copy())
    np.testing.assert_allclose(q1, q0, atol=2e-3)
    assert session.recorder is None


def test_teleop_moves_the_arm_and_becomes_one_episode(session: LiveSession) -> None:
    session.reset()
    tcp0 = session.call(lambda: np.asarray(session.world.tcp_pose).copy())
    target = tcp0.copy()
    target[:3, 3] += (0.0, 0.06, 0.04)
    assert session.teleop_pose_now(target).ok
    session.set_gripper(True)
    _ticks(session, 12)
    tcp1 = session.call(lambda: np.asarray(session.world.tcp_pose).copy())
    assert np.linalg.norm(tcp1[:3, 3] - target[:3, 3]) < 0.01
    steps = session.episode_step
    path = session.end_episode()
    assert path is not None and path.suffix == ".mcap"
    with EpisodeReader(path) as ep:
        assert ep.status == "ok" and ep.meta["policy"] == "teleop" and ep.meta["seed"] == 3
        assert ep.outcome is not None and ep.outcome["ended_by"] == "ended by operator"
        assert len(ep) >= steps >= 12
        assert ep.frame(len(ep) - 1).action[6] == 1.0  # the gripper command was recorded


def test_expert_episode_is_recorded_with_scenario_and_outcome(session: LiveSession) -> None:
    session.reset()
    session.run()
    _ticks(session, 6)
    session.pause()
    assert session.recorder_kind == "policy"
    sc = session.reset()  # ends the episode
    rows = [r for r in list_episodes(session.episodes_dir) if r.policy == "scripted expert"]
    assert len(rows) == 1 and rows[0].status == "ok" and rows[0].frames >= 6
    with EpisodeReader(Path(rows[0].path)) as ep:
        assert ep.meta["scenario"]["seed"] == sc.seed and ep.meta["protocol"] == "distractors"
        assert ep.meta["vlm"] == "sim oracle"
        assert ep.outcome["ended_by"] == "reset by operator" and ep.outcome["success"] is False
        g = ep.frame(0).grounding
        assert g is not None and g.vlm_label == "sim oracle"


def test_each_snapshot_shows_the_frames_its_grounding_was_made_from(session: LiveSession) -> None:
    """The runner's latest observation is the frame after the step, which the next tick grounds: pairing it
    with this tick's grounding drew every overlay one frame late and raised "visible but not selected" in
    a third of the frames while the arm moved (the selection of one frame against the pixels of the next)."""
    session.reset_scenario(ScenarioChoice(protocol="distractors", k=4, seed=6))
    session.run()
    seen, warned, seq = 0, [], session.latest().seq  # type: ignore[union-attr]
    while seen < 40:
        snap = session.wait_snapshot(seq, timeout=30.0)
        assert snap is not None
        seq = snap.seq
        if snap.status.mode != "running" or snap.grounded is None:
            continue
        seen += 1
        assert snap.grounded.q is not None
        np.testing.assert_array_equal(snap.grounded.q, snap.obs.q)
        if snap.status.unselected:
            warned.append((snap.status.episode_step, snap.status.unselected))
    session.pause()
    assert len(warned) <= 2, warned


def test_bad_scenario_changes_nothing(session: LiveSession) -> None:
    before = session.scenario
    with pytest.raises(ValueError):
        session.reset_scenario(ScenarioChoice(protocol="background", k=0, background="none", seed=1))
    assert session.scenario is before


def test_teleop_after_an_expert_episode_starts_from_a_fresh_scenario(session: LiveSession) -> None:
    """After the expert moved the arm (and maybe the target), a teleop episode starts from a fresh reset."""
    from obeyed_core.robot.ur10e import Q_HOME

    session.reset()
    session.run()
    _until(lambda: session.episode_step >= 15)
    session.pause()
    moved = session.call(lambda: session.world.joint_positions.copy())
    assert np.abs(moved - Q_HOME).max() > 0.02  # the expert took the arm away from home
    tcp = session.call(lambda: np.asarray(session.world.tcp_pose).copy())
    assert session.teleop_pose_now(tcp).ok  # ends the expert episode, starts teleop from the reset scene
    _ticks(session, 3)
    path = session.end_episode()
    with EpisodeReader(path) as ep:
        np.testing.assert_allclose(ep.frame(0).q[:6], Q_HOME, atol=0.02)  # recorded from the homed arm
        assert ep.meta["controller"] == "teleop" and ep.meta["target"] == session.scenario.target
        assert ep.outcome["success"] is False and ep.outcome["ended_by"] == "ended by operator"


def test_a_teleop_episode_at_the_step_limit_says_it_was_cut(session: LiveSession) -> None:
    session.reset()
    session.set_max_steps(4)
    try:
        tcp0 = session.call(lambda: np.asarray(session.world.tcp_pose).copy())
        assert session.teleop_pose_now(tcp0).ok
        _until(lambda: session.recorder_kind == "")
    finally:
        session.set_max_steps(600)
    assert "cut at limit" in session.status.last_outcome
    with EpisodeReader(Path(session.status.last_episode)) as ep:
        assert ep.outcome["cut_at_limit"] is True and ep.outcome["ended_by"] == "cut at limit"
        assert ep.outcome["steps"] == 4 and ep.meta["max_steps"] == 4


def test_listeners_run_off_the_control_thread(session: LiveSession) -> None:
    import threading

    seen: list[str] = []
    session.on_teleop.append(lambda res: seen.append(threading.current_thread().name))
    try:
        far = np.eye(4)
        far[:3, 3] = (2.5, 0.0, 0.3)
        session.teleop_pose_now(far)
        _until(lambda: bool(seen))
    finally:
        session.on_teleop.pop()
    assert seen == ["obeyed-live-events"]


def test_published_snapshots_are_frozen_and_own_their_status(session: LiveSession) -> None:
    import dataclasses

    snap = session.latest()
    assert snap is not None
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.seq = 0  # type: ignore[misc]
    assert snap.status is not session.status and snap.status.rates_hz is not session.status.rates_hz


def test_the_operator_picks_the_segmenter_and_recordings_name_it(session: LiveSession) -> None:
    before = session.grounder
    assert session.segmenter_spec == "sim"
    with pytest.raises(FileNotFoundError, match="no such weights file"):
        session.set_segmenter("yolo:/nowhere/best.pt")
    assert session.grounder is before and session.segmenter_spec == "sim"  # the old segmenter kept
    try:
        assert session.set_segmenter("tabletop") == "tabletop"
        assert session.grounder is not before and session.grounder.segmenter.name == "tabletop"
        assert session.grounder.vlm is before.vlm  # only the segmenter changed
        session.step_once()
        _ticks(session, 2)
        session.reset()  # ends the episode the step started
        rows = sorted(list_episodes(session.episodes_dir), key=lambda r: r.path.stat().st_mtime)
        with EpisodeReader(Path(rows[-1].path)) as ep:
            assert ep.meta["segmenter"] == "tabletop"
    finally:
        session.set_segmenter("sim")
    assert session.grounder.segmenter.name == "sim"


def test_stop_fails_pending_calls_instead_of_leaving_them_waiting(session: LiveSession, sim_world: SimWorld,
                                                                  tmp_path: Path) -> None:
    import threading

    hold = threading.Event()
    held = threading.Event()
    session.submit(lambda: held.set() or hold.wait(60))  # park the module's session: one driver per world
    assert held.wait(30)
    try:
        _stop_with_a_stuck_worker(sim_world, tmp_path)
    finally:
        hold.set()


def _stop_with_a_stuck_worker(sim_world: SimWorld, tmp_path: Path) -> None:
    import threading

    s = LiveSession(sim_world, PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim"),
                    episodes_dir=tmp_path, realtime=False)
    s.start(ScenarioChoice(protocol="distractors", k=1, seed=3))
    started, gate = threading.Event(), threading.Event()
    blocker = s.submit(lambda: started.set() or gate.wait(30))  # the worker is stuck in this
    assert started.wait(30)
    pending = s.submit(lambda: "ran")
    t0 = time.monotonic()
    s.stop(timeout=1.0)  # gives up on the stuck worker after ~1 s per wait
    assert time.monotonic() - t0 < 10
    with pytest.raises(RuntimeError, match="stopped"):
        pending.result(timeout=0)  # failed by stop(), not left waiting for its 30 s timeout
    with pytest.raises(RuntimeError, match="stopped"):
        s.call(lambda: "too late", timeout=1.0)
    gate.set()
    assert blocker.result(timeout=10)
    s.grounder.close()
