"""The Teleop tab's arm and finger read-outs: what an operator (and the keyed browser test) waits on."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from app.teleop_tab import TeleopTab, arm_markdown, finger_state
from obeyed_core.robot.gripper import FINGER_STROKE


def _snap(*, seq: int = 1, finger: float = 0.0, closed: bool = False, active: bool = True,
          at_goal: bool = True) -> Any:
    tcp = np.eye(4)
    tcp[:3, 3] = (0.6, 0.097, 0.35)
    q = np.zeros(7)
    q[6] = 1.0 if closed else 0.0
    return SimpleNamespace(seq=seq, finger=finger, tcp=tcp, obs=SimpleNamespace(q=q), teleop_active=active,
                           teleop_at_goal=at_goal)


def test_the_finger_state_tells_closing_holding_and_an_empty_grasp_apart() -> None:
    assert finger_state(True, 0.01, moving=True) == ("fingers: closing", "busy")
    assert finger_state(False, 0.02, moving=True) == ("fingers: opening", "busy")
    assert finger_state(True, FINGER_STROKE - 0.016, moving=False) == (
        "fingers: holding (32 mm between the pads)", "ok")
    assert finger_state(True, FINGER_STROKE, moving=False) == ("fingers: closed on nothing", "warn")
    assert finger_state(False, 0.0, moving=False) == ("fingers: open (85 mm)", "idle")


def test_the_arm_readout_shows_the_tcp_and_whether_it_reached_the_goal() -> None:
    moving = arm_markdown(_snap(at_goal=False), np.array([0.6, 0.097, 0.30]), False)
    assert "TCP x 0.600 y 0.097 z 0.350 m" in moving and "arm: moving to x 0.600 y 0.097 z 0.300 m" in moving
    assert "arm: at goal" not in moving
    there = arm_markdown(_snap(), np.array([0.6, 0.097, 0.35]), False)
    assert "arm: at goal" in there and "fingers: open" in there
    idle = arm_markdown(_snap(active=False), np.array([0.6, 0.097, 0.35]), False)
    assert "arm:" not in idle and "TCP x 0.600" in idle  # no teleop episode: no goal to reach


def test_fingers_count_as_moving_only_between_two_different_ticks() -> None:
    tab: Any = SimpleNamespace(_fingers_seen=(-1, 0.0, False))
    assert TeleopTab._fingers_moving(tab, _snap(seq=1, finger=0.0)) is False  # the first reading
    assert TeleopTab._fingers_moving(tab, _snap(seq=2, finger=0.012)) is True
    assert TeleopTab._fingers_moving(tab, _snap(seq=2, finger=0.012)) is True  # same tick: same judgement
    assert TeleopTab._fingers_moving(tab, _snap(seq=3, finger=0.0121)) is False  # settled on the object


def test_a_refused_pose_snaps_the_gizmo_back_at_once_whatever_the_3d_view_rate() -> None:
    """The gizmo returns to the TCP with the next 3D update; with live 3D updates off (a GPU-less browser on
    the studio's machine) a refused pose that no drag end follows (a jog, a held drag) must still ask for it."""
    snapped: list[bool] = []
    notices: list[str] = []
    tab: Any = SimpleNamespace(_last_notice=0.0, drag_client=None, _snap_back=lambda: snapped.append(True),
                               _notify=lambda _client, title, _msg: notices.append(title))
    TeleopTab.on_result(tab, SimpleNamespace(ok=True, message=""))  # type: ignore[arg-type]
    assert snapped == [] and notices == []
    for _ in range(3):  # a held drag: many refusals, one notice, each one snaps back
        TeleopTab.on_result(tab, SimpleNamespace(ok=False, message="unreachable"))  # type: ignore[arg-type]
    assert snapped == [True] * 3 and notices == ["Teleop: pose refused"]
