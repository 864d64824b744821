"""The Teleop tab: the task, a step counter, jog buttons driven by keys, the gripper, home, the TCP gizmo.

viser forwards no key events to Python, so the tab carries a small script (frontend_assets/teleop/keys.js)
that turns keys (and a gamepad, through the browser Gamepad API) into clicks on the tab's own jog buttons:
keys and mouse take one path, viser's websocket to the session's command queue. Jogs step the teleop goal
along the world axes; the gizmo shows world axes with arrows only unless the operator asks to rotate. The
read-out gives the TCP's height above the table and its share of the arm's reach, and warns near either
limit (a pose below the table or beyond reach is refused by the controller); the step counter warns by a
notification before the step limit cuts the episode.
"""

from __future__ import annotations

import html
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser
import viser.transforms as vtf

from app.scene3d import pose_to_wxyz_pos
from app.session import LiveSession, Snapshot
from app.status import CHIP_COLORS, LiveStatus, chip
from app.teleop import JOG_STEPS_DEG, JOG_STEPS_MM, TeleopResult
from obeyed_core.robot.gripper import FINGER_STROKE, GRIPPER_STROKE
from obeyed_core.sim import layout

Guard = Callable[[viser.ClientHandle | None, Callable[[], object]], None]
Notify = Callable[..., None]
KEYS_JS = Path(__file__).resolve().parent.parent / "frontend_assets" / "teleop" / "keys.js"
WARN_LEFT_S = 15.0  # notify the operator this long before the step limit cuts the episode
KEY_HELP = ("**Keys** (while this tab is shown): W/S or ↑/↓ x±, A/D or ←/→ y±, R/F z±, Q/E yaw±, "
            "C close, O open, H home, Enter end + save; 1-4 step 1/5/20/50 mm, 7-9 turn 2/10/30°. "
            "Gamepad: left stick x/y, right stick z, A close, B open, Y home.")
IDENTITY_WXYZ = (1.0, 0.0, 0.0, 0.0)
FINGER_MOVING_M = 2e-4  # finger travel between two read-outs that means the fingers are still moving
EMPTY_GRASP_M = 0.002  # pads closer than this when closed: nothing between them


def keys_html() -> str:
    """The key script as viser HTML: inserted by innerHTML, a <script> would not run, so an image that
    fails to load runs it (once per page: the script guards itself)."""
    code = KEYS_JS.read_text()
    if "</script" in code:
        raise ValueError(f"{KEYS_JS} must not contain '</script'")
    return (f'<script type="text/plain" id="obeyed-teleop-keys">{code}</script>'
            '<img alt="" src="data:," style="display:none" '
            'onerror="new Function(document.getElementById(\'obeyed-teleop-keys\').textContent)()">')


class TeleopTab:
    """The Teleop tab's widgets and the gizmo; `dragging` tells the display to keep the 3D view fast."""

    def __init__(self, server: viser.ViserServer, session: LiveSession, *, guard: Guard, notify: Notify,
                 snap_back: Callable[[], None]) -> None:
        self.server, self.session = server, session
        self._guard, self._notify, self._snap_back = guard, notify, snap_back
        self.dragging = False
        self.drag_client: viser.ClientHandle | None = None
        self._drag_R = np.eye(3)
        self._last_notice = 0.0
        self._warned_for = ""  # the recording the limit warning was given for
        self._fingers_seen = (-1, 0.0, False)  # (snapshot seq, finger position, moving) at the last read-out
        self.step_mm, self.step_deg = float(JOG_STEPS_MM[2]), float(JOG_STEPS_DEG[1])
        self.task_md = server.gui.add_markdown("")
        self._build_jog()
        self._build_controls()
        self._build_gizmo()
        server.gui.add_html(keys_html())

    # ------------------------------------------------------------------------------------------ widgets
    def _build_jog(self) -> None:
        gui = self.server.gui
        self.readout_md = gui.add_markdown("")
        steps = gui.add_button_group("Step", tuple(f"{s} mm" for s in JOG_STEPS_MM))
        turns = gui.add_button_group("Turn", tuple(f"{s} deg" for s in JOG_STEPS_DEG))

        # Async callbacks: viser awaits them in message order (plain ones race in its thread pool), so a
        # step-size key followed at once by a jog key always jogs by the new step.
        @steps.on_click
        async def _(e: viser.GuiEvent) -> None:
            self.step_mm = float(str(e.target.value).split()[0])

        @turns.on_click
        async def _(e: viser.GuiEvent) -> None:
            self.step_deg = float(str(e.target.value).split()[0])

        for axis in ("x", "y", "z"):
            self._jog_group(f"Jog {axis}", (f"{axis}-", f"{axis}+"))
        self._jog_group("Yaw", ("yaw-", "yaw+"))
        home = gui.add_button("home", icon=viser.Icon.HOME, hint="back to the pose every episode starts from")

        @home.on_click
        def _(e: viser.GuiEvent) -> None:
            self._guard(e.client, self.session.home)

    def _jog_group(self, label: str, options: tuple[str, str]) -> None:
        group = self.server.gui.add_button_group(label, options)

        @group.on_click
        async def _(e: viser.GuiEvent) -> None:  # in order (see _build_jog); queue_jog never blocks
            self._guard(e.client, lambda: self.jog(str(e.target.value)))

    def jog(self, button: str) -> None:
        """One jog of the current step size: "x+", "z-", "yaw+", ... (world axes)."""
        name, sign = button[:-1], 1.0 if button.endswith("+") else -1.0
        if name == "yaw":
            self.session.queue_jog((0.0, 0.0, 0.0), sign * self.step_deg)
            return
        d = [0.0, 0.0, 0.0]
        d["xyz".index(name)] = sign * self.step_mm / 1000.0
        self.session.queue_jog((d[0], d[1], d[2]))

    def _build_controls(self) -> None:
        gui, s = self.server.gui, self.session
        grip = gui.add_button_group("Gripper", ("open", "close"))

        @grip.on_click
        def _(e: viser.GuiEvent) -> None:
            closed = e.target.value == "close"
            self._guard(e.client, lambda: s.set_gripper(closed))

        end = gui.add_button("End episode (save recording)", icon=viser.Icon.DEVICE_FLOPPY)

        @end.on_click
        def _(e: viser.GuiEvent) -> None:
            self._guard(e.client, s.end_episode)

        limit = gui.add_number("Step limit (0.1 s steps)", s.max_steps, min=1, step=10,
                               hint="episodes longer than this end with the outcome 'cut at limit'")

        @limit.on_update
        def _(e: viser.GuiEvent) -> None:
            self._guard(e.client, lambda: s.set_max_steps(int(limit.value)))

        self.rotate = gui.add_checkbox("Gizmo rotates (gripper axes)", False,
                                       hint="off: world-axis arrows that only move the gripper")

        @self.rotate.on_update
        def _(_e: viser.GuiEvent) -> None:
            self.gizmo.disable_rotations = not self.rotate.value
            snap = self.session.latest()
            if snap is not None:
                self.follow(snap)

        gui.add_markdown(KEY_HELP)
        gui.add_markdown("Or drag the gizmo at the gripper: the arm follows through IK at the control rate. "
                         "An unreachable pose is refused; the arm stays and the gizmo snaps back.")
        self.md = gui.add_markdown("")

    def _build_gizmo(self) -> None:
        snap = self.session.latest()
        pos = pose_to_wxyz_pos(snap.tcp if snap is not None else np.eye(4))[1]
        self.gizmo = self.server.scene.add_transform_controls(
            "/teleop/tcp_target", scale=0.25, wxyz=IDENTITY_WXYZ, position=pos, depth_test=False,
            disable_rotations=True, disable_sliders=True)

        @self.gizmo.on_update
        def _(e: viser.TransformControlsEvent) -> None:
            if e.phase == "start":
                self.dragging, self.drag_client = True, e.client
                latest = self.session.latest()
                self._drag_R = np.asarray(latest.tcp)[:3, :3].copy() if latest is not None else np.eye(3)
            self.session.teleop_pose(self.gizmo_pose())
            if e.phase == "end":
                self.dragging = False
                self._snap_back()  # the next 3D update puts the gizmo back at the TCP if the pose was refused

    def gizmo_pose(self) -> np.ndarray:
        """The TCP pose the gizmo asks for: its position, and its orientation only when it may rotate
        (world-axis arrows keep the gripper's orientation from the drag's start)."""
        T = np.eye(4)
        if self.rotate.value:
            T[:3, :3] = vtf.SO3(np.asarray(self.gizmo.wxyz, np.float64)).as_matrix()
        else:
            T[:3, :3] = self._drag_R
        T[:3, 3] = np.asarray(self.gizmo.position, np.float64)
        return T

    # ------------------------------------------------------------------------------------------ updates
    def on_result(self, res: TeleopResult) -> None:
        """A refused pose: the gizmo goes back to the TCP at once, and one notification per gesture (a drag or
        a held key fires many)."""
        if res.ok:
            return
        self._snap_back()
        now = time.monotonic()
        if now - self._last_notice > 2.0:
            self._last_notice = now
            self._notify(self.drag_client, "Teleop: pose refused", res.message)

    def update(self, st: LiveStatus, snap: Snapshot) -> None:
        """The tab's read-outs (from the display thread, at the status rate)."""
        self.task_md.content = task_markdown(st)
        pose = self.gizmo_pose() if self.dragging else snap.tcp
        lim = self.session.teleop.limits(pose)
        warn = lim.warning
        what = "gizmo" if self.dragging else "gripper"
        lines = [f"**{what.capitalize()}:** {lim.height_m * 100:.1f} cm above the table, "
                 f"{lim.reach * 100:.0f} % of reach  ",
                 f"Step {self.step_mm:g} mm, turn {self.step_deg:g}°  ",
                 arm_markdown(snap, self.session.teleop.goal_pose(snap.obs.q)[:3, 3], self._fingers_moving(snap))]
        if warn:
            lines.insert(0, f'<div style="color:{CHIP_COLORS["bad"]};font-weight:600">&#9888; '
                            f'{html.escape(warn)}</div>')
        self.readout_md.content = "\n".join(lines)
        self.md.content = f"**Teleop:** {st.message or 'ready'}  \n**Mode:** {st.mode}"
        self._warn_limit(st)

    def _fingers_moving(self, snap: Snapshot) -> bool:
        """Whether the fingers moved since the last read-out of a newer tick (so "closed" means settled)."""
        seq, finger, moving = self._fingers_seen
        if snap.seq != seq:
            moving = seq >= 0 and abs(snap.finger - finger) > FINGER_MOVING_M
            self._fingers_seen = (snap.seq, snap.finger, moving)
        return moving

    def _warn_limit(self, st: LiveStatus) -> None:
        left = seconds_left(st)
        if st.mode == "teleop" and st.recording and left <= WARN_LEFT_S and self._warned_for != st.recording:
            self._warned_for = st.recording
            self._notify(None, f"Teleop: {left:.0f} s left",
                         f"the episode is cut at step {st.max_steps}; press End episode (Enter) to save it now",
                         color="orange")

    def follow(self, snap: Snapshot) -> None:
        """Put the gizmo at the TCP unless the operator holds it (after a refused drag: the snap-back)."""
        if self.dragging:
            return
        wxyz, pos = pose_to_wxyz_pos(snap.tcp)
        self.gizmo.wxyz, self.gizmo.position = (wxyz if self.rotate.value else IDENTITY_WXYZ), pos


def finger_state(closed: bool, finger_m: float, moving: bool) -> tuple[str, str]:
    """What the fingers do, as a chip text and kind: an operator closing on an object waits for "holding"
    before lifting, and "closed on nothing" says the grasp missed."""
    opening_mm = max(0.0, GRIPPER_STROKE - 2.0 * min(finger_m, FINGER_STROKE)) * 1000.0
    if moving:
        return ("fingers: closing", "busy") if closed else ("fingers: opening", "busy")
    if not closed:
        return f"fingers: open ({opening_mm:.0f} mm)", "idle"
    if opening_mm > EMPTY_GRASP_M * 1000.0:
        return f"fingers: holding ({opening_mm:.0f} mm between the pads)", "ok"
    return "fingers: closed on nothing", "warn"


def arm_markdown(snap: Snapshot, goal_xyz: np.ndarray, fingers_moving: bool) -> str:
    """Where the TCP is (world metres), whether it has reached the pose asked, and the fingers' state."""
    def xyz(p: np.ndarray) -> str:
        return f"x {p[0]:.3f} y {p[1]:.3f} z {p[2]:.3f} m"
    tcp = np.asarray(snap.tcp)[:3, 3]
    if not snap.teleop_active:
        arm = ""
    elif snap.teleop_at_goal:
        arm = chip("arm: at goal", "ok")
    else:
        arm = chip(f"arm: moving to {xyz(goal_xyz)}", "busy")
    text, kind = finger_state(float(snap.obs.q[6]) >= 0.5, snap.finger, fingers_moving)
    return f"TCP {xyz(tcp)}  \n{arm}{chip(text, kind)}"


def seconds_left(st: LiveStatus) -> float:
    return max(0, st.max_steps - st.episode_step) / layout.CONTROL_HZ


def task_markdown(st: LiveStatus) -> str:
    """The task, the target, whether it is in the bin now, and the step counter with the time left."""
    target = st.target
    inside = chip("target in bin: yes", "ok") if st.target_in_bin else chip("target in bin: no", "idle")
    lines = [f"**Task:** {st.instruction or '-'}  ",
             f"**Target:** {target or 'none (nothing should go in the bin)'} {inside if target else ''}  "]
    if st.recording and st.mode == "teleop":
        left = seconds_left(st)
        kind = "bad" if left <= WARN_LEFT_S else "busy"
        lines.append(chip(f"step {st.episode_step} / {st.max_steps}: {left:.0f} s left", kind))
    else:
        lines.append(f"No teleop episode: the first jog, gizmo drag, gripper or home command starts one "
                     f"from a fresh reset (limit {st.max_steps} steps = {st.max_steps / layout.CONTROL_HZ:.0f} s).")
    return "\n".join(lines)
