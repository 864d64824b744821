"""Teleop in the browser: dragging the TCP gizmo moves the arm through IK; an unreachable pose is refused."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser.transforms as vtf

pytestmark = pytest.mark.e2e


def _joints(studio: Any) -> np.ndarray:
    return studio.session.call(lambda: studio.session.world.joint_positions.copy())


def test_dragging_the_gizmo_moves_the_arm(ui: Any, studio: Any, artifacts: Path) -> None:
    page = ui.page
    ui.click_tab("Live")
    version = studio.session._scene_version
    page.get_by_role("button", name="reset", exact=True).click()
    ui.until(lambda: studio.session._scene_version > version, what="the reset")
    ui.click_tab("Teleop")
    time.sleep(1.5)  # the gizmo follows the TCP once the arm is home
    gizmo = studio.live.teleop.gizmo
    q0 = _joints(studio)
    R = vtf.SO3(np.asarray(gizmo.wxyz)).as_matrix()
    p = np.asarray(gizmo.position)
    axis = R[:, 0]  # the gizmo's local x arrow (PivotControls draws it from the origin to `scale`)
    grab = p + axis * 0.6 * gizmo.scale
    (u0, v0), (u1, v1) = ui.project(np.stack([grab, grab + axis * 0.05]))
    d = np.array([u1 - u0, v1 - v0])
    d /= np.linalg.norm(d)
    page.mouse.move(u0, v0)
    time.sleep(0.3)
    page.mouse.down()
    for i in range(1, 9):  # paced: software WebGL redraws slowly (software WebGL redraws slowly)
        page.mouse.move(u0 + d[0] * 8 * i, v0 + d[1] * 8 * i)
        time.sleep(0.15)
    page.mouse.up()
    moved = ui.until(lambda: np.linalg.norm(np.asarray(gizmo.position) - p) > 0.01, timeout=10,
                     what="the gizmo pose to change from the browser drag")
    assert moved
    ui.until(lambda: np.abs(_joints(studio) - q0).max() > 0.01, timeout=20, what="the arm to move")
    st = ui.api("/api/status")
    assert st["mode"] == "teleop" and st["recording"], st
    time.sleep(1.0)
    ui.close_notifications()
    page.screenshot(path=str(artifacts / "teleop_drag.png"))
    print(f"\n[e2e] gizmo drag: gizmo moved {np.linalg.norm(np.asarray(gizmo.position) - p) * 100:.1f} cm, "
          f"max joint change {np.degrees(np.abs(_joints(studio) - q0).max()):.1f} deg")


def test_unreachable_pose_shows_a_message_and_leaves_the_arm(ui: Any, studio: Any, artifacts: Path) -> None:
    page = ui.page
    time.sleep(1.0)
    q0 = _joints(studio)
    T = np.eye(4)
    T[:3, 3] = (2.8, 0.0, 0.4)  # the same path as a drag: gizmo pose -> session.teleop_pose
    studio.live.teleop.drag_client = next(iter(studio.server.get_clients().values()))
    studio.live.teleop.gizmo.position = T[:3, 3]
    studio.session.teleop_pose(T)
    page.get_by_text("Teleop: pose refused").first.wait_for(timeout=15_000)
    assert "unreachable" in page.get_by_text("out of reach").first.inner_text()
    time.sleep(1.0)
    np.testing.assert_allclose(_joints(studio), q0, atol=3e-3)
    tcp = studio.session.call(lambda: np.asarray(studio.session.world.tcp_pose)[:3, 3].copy())
    ui.until(lambda: np.linalg.norm(np.asarray(studio.live.teleop.gizmo.position) - tcp) < 0.01, timeout=10,
             what="the gizmo to snap back to the TCP")
    page.screenshot(path=str(artifacts / "teleop_refused.png"))


def test_gripper_buttons_and_end_episode_record_the_teleop(ui: Any, studio: Any) -> None:
    page = ui.page
    ui.click_tab("Teleop")
    page.get_by_role("button", name="close", exact=True).click()
    ui.until(lambda: studio.session.call(lambda: studio.session.world.gripper_command) == 1.0, what="gripper close")
    time.sleep(0.8)
    page.get_by_role("button", name="open", exact=True).click()
    ui.until(lambda: studio.session.call(lambda: studio.session.world.gripper_command) == 0.0, what="gripper open")
    page.get_by_role("button", name="End episode (save recording)").click()
    st = ui.until(lambda: (s := ui.api("/api/status"))["last_episode"] and not s["recording"] and s,
                  what="the teleop episode to be saved")
    rows = {e["name"]: e for e in ui.api("/api/episodes")["episodes"] if e["policy"] == "teleop"}
    row = rows[Path(st["last_episode"]).stem]
    assert row["frames"] > 5 and row["status"] == "ok" and row["outcome"]["ended_by"] == "ended by operator"


# ---------------------------------------------------------------------------------------- teleop by keys
SCREENS = Path(os.environ.get("OBEYED_TELEOP_SCREENS", "")) if os.environ.get("OBEYED_TELEOP_SCREENS") else None


def _shot(ui: Any, artifacts: Path, name: str) -> None:
    ui.close_notifications()
    for folder in (artifacts, SCREENS):
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            ui.page.screenshot(path=str(folder / f"{name}.png"))


def _tcp(studio: Any) -> np.ndarray:
    return np.asarray(studio.session.latest().tcp)[:3, 3].copy()


def _new_teleop_episodes(studio: Any, before: set[str]) -> list[Any]:
    from obeyed_core.record import list_episodes

    try:
        rows = list_episodes(studio.episodes_dir)
    except FileNotFoundError:  # a recording's .part was renamed to .mcap while the folder was listed
        return []
    return [e for e in rows if e.name not in before and e.status == "ok" and e.outcome is not None
            and e.meta.get("policy") == "teleop"]  # saved, not still recording


def _episode_names(studio: Any) -> set[str]:
    return {p.name.split(".")[0] for p in Path(studio.episodes_dir).glob("*.mcap*")}


@pytest.fixture
def near_target_scene(ui: Any, studio: Any) -> Any:
    """No distractors and a target close to the home pose (so the keyed pick is short)."""
    from app.session import ScenarioChoice

    sc = studio.session.reset_scenario(ScenarioChoice(protocol="distractors", k=0, seed=3))
    ui.click_tab("Teleop")
    ui.page.locator("body").click(position={"x": 5, "y": 990})  # focus the page, not a text field
    ui.until(lambda: ui.page.evaluate("!!window.__obeyedTeleopKeys"), what="the teleop key script")
    return sc


def test_a_scene_the_operator_did_not_act_on_is_never_a_success(ui: Any, studio: Any, near_target_scene: Any) -> None:
    before = _episode_names(studio)
    ui.page.keyboard.press("KeyH")  # home: starts a teleop episode from a fresh reset, moves nothing
    ui.until(lambda: ui.api("/api/status")["mode"] == "teleop", what="the teleop episode to start")
    ui.page.keyboard.press("Enter")
    (ep,) = ui.until(lambda: _new_teleop_episodes(studio, before), what="the untouched episode to be saved")
    assert ep.outcome["success"] is False and ep.outcome["ended_by"] == "ended by operator", ep.outcome


STEP_KEYS = {50: "Digit4", 20: "Digit3", 5: "Digit2", 1: "Digit1"}
AXIS_KEYS = {"x": ("KeyW", "KeyS"), "y": ("KeyA", "KeyD"), "z": ("KeyR", "KeyF")}
READOUT_TCP = re.compile(r"TCP x (-?\d+\.\d+) y (-?\d+\.\d+) z (-?\d+\.\d+) m")


def _key_move(ui: Any, axis: str, delta_m: float) -> int:
    """Press the step-size and jog keys that add up to `delta_m` along `axis` (to 1 mm), coarse first, back
    to back (the key script sends them in order); returns the number of key presses."""
    plus, minus = AXIS_KEYS[axis]
    left, presses = abs(round(delta_m * 1000)), 0
    for step_mm, step_key in STEP_KEYS.items():
        n, left = divmod(left, step_mm)
        if n:
            ui.page.keyboard.press(step_key)
            for _ in range(n):
                ui.page.keyboard.press(plus if delta_m > 0 else minus)
            presses += 1 + n
    return presses


def _page_arm(ui: Any) -> tuple[np.ndarray | None, bool]:
    """The TCP position and whether the arm is at its goal, as the Teleop tab's read-out shows them."""
    text = ui.page.locator("body").inner_text()
    m = READOUT_TCP.search(text)
    return (np.array([float(g) for g in m.groups()]) if m else None), "arm: at goal" in text


def _key_goto(ui: Any, goal: np.ndarray, start: np.ndarray, tol: float = 0.008) -> int:
    """Key the gripper from `start` to `goal` (world metres) and wait until the read-out shows it there."""
    presses = sum(_key_move(ui, axis, float(goal[i] - start[i])) for i, axis in enumerate("xyz"))

    def there() -> bool:
        tcp, at_goal = _page_arm(ui)
        return at_goal and tcp is not None and bool(np.abs(tcp - goal).max() < tol)
    try:  # one speed-limited step per control tick: a loaded machine ticks slower
        ui.until(there, timeout=60, every=0.3, what=f"the read-out to show the gripper at {np.round(goal, 3)}")
    except AssertionError as e:
        tcp, at_goal = _page_arm(ui)
        raise AssertionError(f"{e}; it shows {tcp}, at goal {at_goal}, sim "
                             f"{ui.api('/api/status')['rates_hz'].get('sim')} Hz") from None
    return presses


def test_pick_and_place_into_the_bin_by_keys_alone(ui: Any, studio: Any, artifacts: Path,
                                                   near_target_scene: Any) -> None:
    from obeyed_core.episode.meta import EpisodeMeta
    from obeyed_core.record import list_episodes

    sc, w = near_target_scene, studio.session.world
    T_obj, grasp_h = studio.session.call(lambda: (w.object_pose(sc.target), w.object_spec(sc.target).grasp_height))
    bin_xy = np.asarray(studio.session.call(lambda: w.bin_xy))
    before = _episode_names(studio)
    t0 = time.monotonic()
    home = _tcp(studio)
    above = np.array([T_obj[0, 3], T_obj[1, 3], home[2]])
    grasp = np.array([above[0], above[1], T_obj[2, 3] + grasp_h])
    lifted = np.array([above[0], above[1], 0.30])
    over_bin = np.array([bin_xy[0], bin_xy[1], 0.30])  # the held object's bottom well above the rim
    presses = _key_goto(ui, above, home)  # the first key starts the teleop episode from a fresh reset
    assert ui.api("/api/status")["mode"] == "teleop"
    _shot(ui, artifacts, "teleop_keys_above_target")
    presses += _key_goto(ui, grasp, above)
    text = ui.page.locator("body").inner_text()
    assert f"Target: {sc.target}" in text and sc.instruction in text and "target in bin: no" in text
    _shot(ui, artifacts, "teleop_keys_at_grasp")
    ui.page.keyboard.press("KeyC")
    ui.page.get_by_text(re.compile(r"^fingers: holding")).wait_for(timeout=60_000)
    presses += 1 + _key_goto(ui, lifted, grasp)
    assert ui.page.get_by_text(re.compile(r"^fingers: holding")).is_visible()  # the grasp held through the lift
    presses += _key_goto(ui, over_bin, lifted)
    _shot(ui, artifacts, "teleop_keys_over_bin")
    ui.page.keyboard.press("KeyO")
    ui.page.get_by_text("target in bin: yes").wait_for(timeout=60_000)
    _shot(ui, artifacts, "teleop_keys_in_bin")
    ui.page.keyboard.press("Enter")
    presses += 2
    (ep,) = ui.until(lambda: _new_teleop_episodes(studio, before), what="the keyed episode to be saved")
    print(f"\n[e2e] keyed pick and place: {presses} key presses, {time.monotonic() - t0:.1f} s, "
          f"{ep.frames} steps; {ep.outcome['reason']}")
    (row,) = [e for e in list_episodes(studio.episodes_dir) if e.name == ep.name]  # read back from the file
    meta = EpisodeMeta.from_dict(row.meta)
    assert row.outcome is not None and row.outcome["success"] is True, row.outcome
    assert meta.instruction == sc.instruction and meta.target == sc.target == row.outcome["target"], (meta, row.outcome)
    assert meta.controller == "teleop" and meta.policy == "teleop"


def test_the_step_limit_is_warned_before_it_cuts(ui: Any, studio: Any, artifacts: Path,
                                                near_target_scene: Any) -> None:
    before = _episode_names(studio)
    studio.session.set_max_steps(30)  # 3 s: inside the warning window from the first step
    try:
        ui.page.keyboard.press("KeyR")
        ui.page.get_by_text(re.compile(r"^Teleop: \d+ s left$")).first.wait_for(timeout=10_000)
        warned_at = studio.session.latest().status.episode_step
        _shot(ui, artifacts, "teleop_limit_warning")
        (ep,) = ui.until(lambda: _new_teleop_episodes(studio, before), timeout=120, what="the cut episode")
    finally:
        studio.session.set_max_steps(600)
    assert ep.outcome["cut_at_limit"] is True and warned_at < 30, (ep.outcome, warned_at)


# ------------------------------------------------------------------------------ the key script, no sim
class _CommandLog:
    """Stands in for the live session under a bare Teleop tab: logs what the tab's buttons ask for."""

    max_steps = 600

    def __init__(self) -> None:
        self.commands: list[tuple[Any, ...]] = []

    def latest(self) -> None:
        return None

    def queue_jog(self, dxyz_m: tuple[float, float, float], dyaw_deg: float = 0.0) -> None:
        self.commands.append(("jog", *(round(float(d) * 1000, 3) for d in dxyz_m), round(float(dyaw_deg), 3)))

    def set_gripper(self, closed: bool) -> None:
        self.commands.append(("close" if closed else "open",))

    def end_episode(self) -> None:
        self.commands.append(("end",))


@pytest.fixture
def bare_tab(browser_context: Any) -> Any:
    """A viser server holding only the Teleop tab, on a free port, and a page on it with the key script."""
    import viser

    from app.browser import free_port
    from app.teleop_tab import TeleopTab

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    log = _CommandLog()
    TeleopTab(server, log, guard=lambda _client, fn: fn(), notify=lambda *a, **k: None,  # type: ignore[arg-type]
              snap_back=lambda: None)
    page = browser_context.new_page()
    try:
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        page.get_by_role("button", name="home", exact=True).wait_for(timeout=60_000)
        page.wait_for_function("!!window.__obeyedTeleopKeys", timeout=30_000)
        page.locator("body").click(position={"x": 5, "y": 5})  # focus the page, not a text field
        yield page, log
    finally:
        page.close()
        server.stop()


def test_keys_pressed_faster_than_the_page_sends_each_act_once_in_order(bare_tab: Any) -> None:
    """viser sends GUI messages at most one per 50 ms and, of a burst, only the latest: a burst of jog keys
    must still jog once per press, by the step size chosen just before, and the gripper key come last."""
    page, log = bare_tab
    keys = ["Digit3", *["KeyW"] * 4, "Digit2", *["KeyA"] * 3, "Digit4", "KeyR", "KeyC", "Enter"]
    for key in keys:
        page.keyboard.press(key)  # back to back: a few ms apart
    want = [("jog", 20.0, 0.0, 0.0, 0.0)] * 4 + [("jog", 0.0, 5.0, 0.0, 0.0)] * 3 + [
        ("jog", 0.0, 0.0, 50.0, 0.0), ("close",), ("end",)]
    t0 = time.monotonic()
    while len(log.commands) < len(want) and time.monotonic() - t0 < 20:
        time.sleep(0.05)
    time.sleep(0.5)  # nothing more arrives
    assert log.commands == want, log.commands
