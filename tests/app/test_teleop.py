"""IK teleop: reachable poses become a speed-limited joint goal; refused poses leave the arm where it is."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.teleop import TeleopController
from obeyed_core.robot.ur10e import MAX_VELOCITY, Q_HOME, fk_tcp


def test_reachable_pose_sets_a_goal_that_reaches_it() -> None:
    tc = TeleopController()
    T = fk_tcp(Q_HOME)
    T[:3, 3] += (0.05, -0.04, 0.03)
    res = tc.request(T, Q_HOME)
    assert res.ok, res.message
    np.testing.assert_allclose(fk_tcp(res.goal)[:3, 3], T[:3, 3], atol=2e-3)


def test_unreachable_pose_is_refused_and_the_goal_stays() -> None:
    tc = TeleopController()
    T = fk_tcp(Q_HOME)
    T[:3, 3] += (0.05, 0.0, 0.0)
    first = tc.request(T, Q_HOME)
    assert first.ok
    far = T.copy()
    far[:3, 3] = (3.0, 0.0, 0.5)  # 3 m away: beyond the UR10e's 1.3 m reach
    res = tc.request(far, Q_HOME)
    assert not res.ok and "unreachable" in res.message and "out of reach" in res.message
    np.testing.assert_array_equal(res.goal, first.goal)
    np.testing.assert_array_equal(tc.goal, first.goal)


def test_refusal_before_any_goal_holds_the_current_joints() -> None:
    tc = TeleopController()
    far = np.eye(4)
    far[:3, 3] = (0.0, 3.0, 0.4)
    res = tc.request(far, Q_HOME)
    assert not res.ok and tc.goal is None
    np.testing.assert_array_equal(res.goal, Q_HOME)
    target = tc.next_target(Q_HOME)  # hold: the commanded joints are the current ones
    np.testing.assert_array_equal(target[:6], Q_HOME)


def test_below_the_table_is_refused() -> None:
    tc = TeleopController()
    T = fk_tcp(Q_HOME)
    T[2, 3] = -0.05
    res = tc.request(T, Q_HOME)
    assert not res.ok and "below the table" in res.message and tc.goal is None


def test_next_target_moves_at_most_the_joint_speed_per_step() -> None:
    tc = TeleopController()
    T = fk_tcp(Q_HOME)
    T[:3, 3] += (-0.25, 0.3, 0.1)
    assert tc.request(T, Q_HOME).ok
    tc.gripper = 1.0
    q = Q_HOME.copy()
    for _ in range(40):
        t = tc.next_target(q)
        assert np.all(np.abs(t[:6] - q) <= MAX_VELOCITY * tc.config.control_dt + 1e-12)
        assert t[6] == 1.0
        q = t[:6]
    assert tc.at_goal(q)


def test_at_goal_survives_the_goal_being_reset_mid_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """The display asks at_goal while the worker may set goal = None: the check reads the goal once."""
    c = TeleopController()

    class Flaky:
        reads = 0

        def __get__(self, obj: object, typ: object = None) -> object:
            Flaky.reads += 1
            return Q_HOME.copy() if Flaky.reads == 1 else None

        def __set__(self, obj: object, value: object) -> None:
            pass

    monkeypatch.setattr(TeleopController, "goal", Flaky(), raising=False)
    assert c.at_goal(Q_HOME) is True
    assert Flaky.reads == 1


def test_jogs_step_the_goal_along_world_axes_and_add_up_before_the_arm_moves() -> None:
    tc = TeleopController()
    p0 = fk_tcp(Q_HOME)[:3, 3]
    assert tc.jog(Q_HOME, (0.02, 0.0, 0.0)).ok
    assert tc.jog(Q_HOME, (0.02, 0.0, 0.0)).ok  # the arm has not moved: the second jog steps from the goal
    assert tc.jog(Q_HOME, (0.0, -0.01, 0.05)).ok
    assert tc.goal is not None
    np.testing.assert_allclose(fk_tcp(tc.goal)[:3, 3] - p0, (0.04, -0.01, 0.05), atol=1e-3)
    np.testing.assert_allclose(fk_tcp(tc.goal)[:3, :3], fk_tcp(Q_HOME)[:3, :3], atol=1e-3)  # orientation kept


def test_a_yaw_jog_turns_about_the_world_z_axis_only() -> None:
    tc = TeleopController()
    assert tc.jog(Q_HOME, (0.0, 0.0, 0.0), 10.0).ok
    R0, R1 = fk_tcp(Q_HOME)[:3, :3], fk_tcp(tc.goal)[:3, :3]  # type: ignore[arg-type]
    np.testing.assert_allclose(R1[:, 2], R0[:, 2], atol=1e-3)  # the gripper still points the same way (down)
    angle = np.degrees(np.arccos(np.clip(R0[:, 0] @ R1[:, 0], -1, 1)))
    assert abs(angle - 10.0) < 0.5
    np.testing.assert_allclose(fk_tcp(tc.goal)[:3, 3], fk_tcp(Q_HOME)[:3, 3], atol=1e-3)  # type: ignore[arg-type]


def test_jogging_into_the_table_is_refused_and_the_readout_warns_first() -> None:
    tc = TeleopController()
    z0 = fk_tcp(Q_HOME)[2, 3]
    assert tc.jog(Q_HOME, (0.0, 0.0, -(z0 - 0.03))).ok  # 3 cm above the table: allowed, but warned about
    assert tc.goal is not None
    near = tc.limits(fk_tcp(tc.goal))
    assert abs(near.height_m - 0.03) < 1e-3 and "near the table" in near.warning and not near.below_table
    held = tc.goal.copy()
    res = tc.jog(Q_HOME, (0.0, 0.0, -0.05))
    assert not res.ok and "below the table" in res.message
    np.testing.assert_array_equal(tc.goal, held)
    T = fk_tcp(held)
    T[2, 3] = -0.01
    assert "below the table limit" in tc.limits(T).warning
    assert tc.limits(fk_tcp(Q_HOME)).warning == ""  # home is well inside both limits


def test_the_reach_limit_is_warned_before_it_is_refused() -> None:
    tc = TeleopController()
    T = fk_tcp(Q_HOME)
    T[:3, 3] = (1.15, -0.05, 0.3)
    lim = tc.limits(T)
    assert 0.92 < lim.reach <= 1.0 and "near the reach limit" in lim.warning, lim
    T[:3, 3] = (1.6, -0.05, 0.3)
    assert tc.limits(T).reach > 1.0 and "beyond reach" in tc.limits(T).warning
    assert not tc.request(T, Q_HOME).ok


def test_home_sends_the_goal_to_the_start_joints() -> None:
    tc = TeleopController()
    assert tc.jog(Q_HOME, (0.1, 0.1, -0.1)).ok
    assert tc.home().ok
    np.testing.assert_array_equal(tc.goal, Q_HOME)


@pytest.mark.sim
def test_queued_jogs_add_up_into_one_goal_and_start_a_teleop_episode(sim_world: Any, tmp_path: Path) -> None:
    from app.session import LiveSession, ScenarioChoice
    from obeyed_core.pipeline import PerceptionGrounder

    s = LiveSession(sim_world, PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim"),
                    episodes_dir=tmp_path, realtime=False)
    s.start(ScenarioChoice(protocol="distractors", k=0, seed=3))
    try:
        def queue_two() -> None:  # on the worker, so no tick runs between the two jogs
            s.queue_jog((0.03, 0.0, 0.0))
            s.queue_jog((0.0, 0.0, -0.02), 5.0)
        s.call(queue_two)
        home = fk_tcp(Q_HOME)
        step = s.step
        while s.step < step + 3:
            time.sleep(0.01)
        goal = s.call(lambda: None if s.teleop.goal is None else s.teleop.goal.copy())
        assert goal is not None and s.recorder_kind == "teleop"
        np.testing.assert_allclose(fk_tcp(goal)[:3, 3] - home[:3, 3], (0.03, 0.0, -0.02), atol=1e-3)
        assert s.home().ok
        np.testing.assert_array_equal(s.call(lambda: s.teleop.goal), Q_HOME)
    finally:
        s.stop()
        s.grounder.close()
