"""The Teleop tab: gripper and episode buttons, the step limit, the TCP gizmo and the teleop read-out.

Built by the live view inside its tab group; every button goes through the session's command queue, and
the display thread calls `update` (text) and `follow` (gizmo pose) with each snapshot it shows.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import viser
import viser.transforms as vtf

from app.scene3d import pose_to_wxyz_pos
from app.session import LiveSession, Snapshot
from app.status import LiveStatus
from app.teleop import TeleopResult

Guard = Callable[[viser.ClientHandle | None, Callable[[], object]], None]
Notify = Callable[..., None]


class TeleopTab:
    """The Teleop tab's widgets and the gizmo; `dragging` tells the display to keep the 3D view fast."""

    def __init__(self, server: viser.ViserServer, session: LiveSession, *, guard: Guard, notify: Notify,
                 on_drag_end: Callable[[], None]) -> None:
        self.server, self.session = server, session
        self._guard, self._notify, self._on_drag_end = guard, notify, on_drag_end
        self.dragging = False
        self.drag_client: viser.ClientHandle | None = None
        self._last_notice = 0.0
        self._build_controls()
        self._build_gizmo()

    def _build_controls(self) -> None:
        gui, s = self.server.gui, self.session
        gui.add_markdown("Drag the gizmo at the gripper: the arm follows through IK at the control rate. "
                         "An unreachable pose is refused; the arm stays and the gizmo snaps back.")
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

        self.md = gui.add_markdown("")

    def _build_gizmo(self) -> None:
        snap = self.session.latest()
        wxyz, pos = pose_to_wxyz_pos(snap.tcp if snap is not None else np.eye(4))
        self.gizmo = self.server.scene.add_transform_controls("/teleop/tcp_target", scale=0.25, wxyz=wxyz,
                                                              position=pos, depth_test=False)

        @self.gizmo.on_update
        def _(e: viser.TransformControlsEvent) -> None:
            if e.phase == "start":
                self.dragging, self.drag_client = True, e.client
            self.session.teleop_pose(self.gizmo_pose())
            if e.phase == "end":
                self.dragging = False
                self._on_drag_end()  # snap the gizmo back now if the last pose was refused

    def gizmo_pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = vtf.SO3(np.asarray(self.gizmo.wxyz, np.float64)).as_matrix()
        T[:3, 3] = np.asarray(self.gizmo.position, np.float64)
        return T

    def on_result(self, res: TeleopResult) -> None:
        """A refused pose: one notification per gesture (a drag fires many poses)."""
        if res.ok:
            return
        now = time.monotonic()
        if now - self._last_notice > 2.0:
            self._last_notice = now
            self._notify(self.drag_client, "Teleop: pose refused", res.message)

    def update(self, st: LiveStatus) -> None:
        """The tab's read-out (from the display thread, at the status rate)."""
        self.md.content = f"**Teleop:** {st.message or 'ready'}  \n**Mode:** {st.mode}"

    def follow(self, snap: Snapshot) -> None:
        """Put the gizmo at the TCP unless the operator holds it (after a refused drag: the snap-back)."""
        if not self.dragging:
            self.gizmo.wxyz, self.gizmo.position = pose_to_wxyz_pos(snap.tcp)
