"""The live tab: camera streams with switchable layers, the status panel, the run and scenario controls.

A display thread waits for the session's snapshots and pushes every one to the browser as both camera
images (JPEG at camera resolution, the operator's chosen layer each); the 3D robot, objects, frusta and
grounded point cloud at the "3D view rate" (see `app.view_settings` for why it is low by default; none while
every open page shows the "cameras" layout, where the 3D view is a strip), and the status text twice a
second. It never touches the world; every button goes through `LiveSession`'s command queue.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import viser

from app.gui_values import set_value
from app.layers import LABEL_TO_LAYER, LAYER_LABELS, Layer, ViewLayers, render_layer
from app.scene3d import Scene3D, grounded_cloud
from app.session import LiveSession, RateMeter, ScenarioChoice, Snapshot
from app.teleop_tab import TeleopTab
from app.view_settings import DEFAULT_SCENE_RATE, SCENE_RATES
from app.views import CameraViews
from obeyed_core.episode.meta import Outcome
from obeyed_core.sim.objects import BACKGROUNDS
from obeyed_core.sim.scenarios import (
    DEFAULT_K,
    PROTOCOLS,
    SPATIAL_WORDS,
    TEMPLATES,
    object_phrase,
    spatial_phrase,
)
from obeyed_core.types import VIEWS, View

JPEG_QUALITY = 80
DRAG_SCENE_RATE = 5.0  # while the operator drags the gizmo or the arm is moving to a teleop goal
CLOUD_EVERY = 2  # 3D updates between point-cloud updates
STATUS_PERIOD_S = 0.5  # status text refresh
THUMB_EVERY = 4  # 3D updates between frustum thumbnails
#: The status line while a policy runs with no live 3D updates: the 3D view shows where the run started.
HELD_3D_NOTE = "\n3D view: held at the pose this run started from (3D view rate: off)  "
POLICY_CHOICES = ("expert", "grounded-geometric", "openpi:HOST:PORT")
SEGMENTER_CHOICES = ("sim", "tabletop", "yolo:PATH")
NoticeColor = Literal["red", "green", "blue"]  # the notification colours the studio uses (viser names)


def instruction_choices(objects: list[str]) -> list[str]:
    """The paper's four templates, each filled with every object on the table and the spatial phrases."""
    phrases = [object_phrase(n) for n in objects] + [spatial_phrase(w) for w in SPATIAL_WORDS]
    return [t.format(obj=p) for p in phrases for t in TEMPLATES]


@dataclass
class ViewPanel:
    """One camera view's layer dropdown and its display rate."""

    view: View
    layer: viser.GuiDropdownHandle
    rate: RateMeter = field(default_factory=RateMeter)


class LiveView:
    """Builds the live GUI on `server` and keeps it in sync with `session` (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, session: LiveSession, scene: Scene3D,
                 tabs: viser.GuiTabGroupHandle, *, scene_rate: str = DEFAULT_SCENE_RATE) -> None:
        if scene_rate not in SCENE_RATES:
            raise ValueError(f"unknown 3D view rate {scene_rate!r}; expected one of {tuple(SCENE_RATES)}")
        self.server, self.session, self.scene = server, session, scene
        self._initial_scene_rate = scene_rate
        self._stop = threading.Event()
        self._dirty = threading.Event()
        self._scene_version = -1
        self._count = 0
        #: Display-side rates (camera panels, Hz), measured and owned by this view's thread.
        self.rates_hz: dict[str, float] = {}
        self._count_3d = 0
        self._last_3d = 0.0
        self._force_3d = True  # next snapshot updates the 3D view whatever the rate (new scene, drag end)
        self._mode = ""  # the session's mode in the last snapshot: a change shows the pose it changed at
        self._last_status = 0.0
        snap = session.latest()
        blank = np.zeros((270, 360, 3), np.uint8) if snap is None else snap.obs.base.rgb
        #: The big camera views of every browser; the rollout browser replays episodes into them too.
        self.views = CameraViews(server, blank)
        self.panels: dict[View, ViewPanel] = {}
        with tabs.add_tab("Live", viser.Icon.PLAYER_PLAY):
            self._build_view_controls()
            self._build_run_controls()
            self.status_md = server.gui.add_markdown("*starting...*")
        with tabs.add_tab("Scenario", viser.Icon.LAYOUT_GRID):
            self._build_scenario_controls()
        with tabs.add_tab("Teleop", viser.Icon.HAND_FINGER):
            self.teleop = TeleopTab(server, session, guard=self._guard, notify=self._notify,
                                    snap_back=self._snap_back)
        session.on_teleop.append(self.teleop.on_result)
        session.on_episode_end.append(self._on_episode_end)
        self._thread = threading.Thread(target=self._loop, name="obeyed-live-view", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------------------ controls
    def _build_view_controls(self) -> None:
        """Each view's layer, and (per browser, added when it connects) the layout and enlarge buttons."""
        gui = self.server.gui
        self.views.controls_folder = gui.add_folder("Camera views")
        with self.views.controls_folder:
            for view in VIEWS:
                layer = gui.add_dropdown(f"{view.capitalize()} layer", list(LAYER_LABELS.values()),
                                         initial_value=LAYER_LABELS["selection"])
                layer.on_update(lambda _e: self._dirty.set())
                self.panels[view] = ViewPanel(view, layer)

    def _build_run_controls(self) -> None:
        gui, s = self.server.gui, self.session
        buttons = gui.add_button_group("Run", ("run", "pause", "step", "reset"))

        @buttons.on_click
        def _(e: viser.GuiEvent) -> None:
            v = e.target.value
            self._guard(e.client, {"run": s.run, "pause": s.pause, "step": s.step_once, "reset": s.reset}[v])

        self.scene_rate = gui.add_dropdown("3D view rate", tuple(SCENE_RATES), initial_value=self._initial_scene_rate,
                                           hint="robot / objects / point cloud updates while a policy runs (the "
                                                "pose is shown whenever the run stops); 10 Hz needs a GPU browser")
        self.policy_dd = gui.add_dropdown("Policy", POLICY_CHOICES, initial_value="expert")
        self.policy_text = gui.add_text("Policy spec", s.policy_spec, hint="expert, or openpi:HOST:PORT")
        apply = gui.add_button("Use policy")

        @self.policy_dd.on_update
        def _(_e: viser.GuiEvent) -> None:
            set_value(self.policy_text, self.policy_dd.value)

        @apply.on_click
        def _(e: viser.GuiEvent) -> None:
            self._guard(e.client, lambda: s.set_policy(self.policy_text.value))

    def _build_scenario_controls(self) -> None:
        gui, s = self.server.gui, self.session
        c = s.choice
        self.protocol = gui.add_dropdown("Protocol", PROTOCOLS, initial_value=c.protocol)
        self.k = gui.add_number("k (distractors)", c.k if c.k is not None else DEFAULT_K[c.protocol], min=0, max=7,
                                step=1)
        self.background = gui.add_dropdown("Background", ("auto", *BACKGROUNDS),
                                           initial_value=c.background or "auto")
        self.seed = gui.add_number("Seed", c.seed, min=0, step=1)
        load = gui.add_button("Load scenario", icon=viser.Icon.REFRESH)

        @self.protocol.on_update
        def _(_e: viser.GuiEvent) -> None:
            set_value(self.k, DEFAULT_K[self.protocol.value])

        @load.on_click
        def _(e: viser.GuiEvent) -> None:
            self._guard(e.client, lambda: s.reset_scenario(self.scenario_choice()))

        self._build_segmenter_controls()

        gui.add_markdown("**Instruction** (free text; the paper's templates below fill it)")
        self.instruction = gui.add_text("Instruction", s.instruction)
        self.template = gui.add_dropdown("Templates", ["(pick a template)"], initial_value="(pick a template)")
        ground = gui.add_button("Ground now", icon=viser.Icon.TARGET)

        @self.template.on_update
        def _(_e: viser.GuiEvent) -> None:
            if self.template.value != "(pick a template)":
                set_value(self.instruction, self.template.value)

        @ground.on_click
        def _(e: viser.GuiEvent) -> None:
            self._guard(e.client, lambda: s.ground_now(self.instruction.value))

    def _build_segmenter_controls(self) -> None:
        """Which segmenter proposes the objects, for the live view and every episode recorded from now on."""
        gui, s = self.server.gui, self.session
        current = s.segmenter_spec or "sim"
        self.segmenter_dd = gui.add_dropdown(
            "Segmenter", SEGMENTER_CHOICES,
            initial_value=current if current in SEGMENTER_CHOICES else "yolo:PATH",
            hint="sim = ground truth; tabletop = RGB-D plane + clusters (no weights); yolo:PATH = YOLO-seg weights")
        self.segmenter_text = gui.add_text("Segmenter spec", current, hint="sim, tabletop, or yolo:PATH.pt")
        use = gui.add_button("Use segmenter", icon=viser.Icon.SHAPE)

        @self.segmenter_dd.on_update
        def _(_e: viser.GuiEvent) -> None:
            set_value(self.segmenter_text, self.segmenter_dd.value)

        @use.on_click
        def _(e: viser.GuiEvent) -> None:
            spec = self.segmenter_text.value
            self._guard(e.client, lambda: s.set_segmenter(spec))
            if s.segmenter_spec == spec.strip():
                self._notify(e.client, "Segmenter", f"grounding with {spec.strip()} now", color="green")

    def scenario_choice(self) -> ScenarioChoice:
        bg = self.background.value
        return ScenarioChoice(protocol=self.protocol.value, k=int(self.k.value),
                              background=None if bg == "auto" else bg, seed=int(self.seed.value))

    def _snap_back(self) -> None:
        """Update the 3D view with the next snapshot (the gizmo follows the TCP), whatever the rate."""
        self._force_3d = True
        self._dirty.set()

    def _guard(self, client: viser.ClientHandle | None, fn: Callable[[], object]) -> None:
        """Run an operator command; show its error as a notification instead of losing it in a log."""
        try:
            fn()
            self._dirty.set()
        except Exception as e:
            self.session.report(f"{type(e).__name__}: {e}")
            self._notify(client, "Command failed", f"{type(e).__name__}: {e}", color="red")

    def _notify(self, client: viser.ClientHandle | None, title: str, body: str, *,
                color: NoticeColor = "red") -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            c.add_notification(title, body, auto_close_seconds=5.0, color=color)

    def _on_episode_end(self, path: object, outcome: Outcome) -> None:
        ok = "success" if outcome.success else "failure"
        self._notify(None, f"Episode saved ({ok})", f"{path}\n{outcome.reason}", color="blue")

    # ------------------------------------------------------------------------------------------ display
    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def layer_of(self, view: View) -> Layer:
        return LABEL_TO_LAYER[self.panels[view].layer.value]

    def _loop(self) -> None:
        seq = 0
        while not self._stop.is_set():
            snap = self.session.wait_snapshot(seq, timeout=0.1)
            if snap is None and (not self._dirty.is_set() or (snap := self.session.latest()) is None):
                continue
            self._dirty.clear()
            seq = snap.seq
            try:
                self.show(snap)
            except Exception as e:  # a display glitch must not stop the stream
                self.session.report(f"display: {type(e).__name__}: {e}")

    def show(self, snap: Snapshot) -> None:
        """Push one snapshot to the browser."""
        self._count += 1
        g = snap.grounded
        rejected = g.reason if g is not None and g.rejected else ""
        replaying = self.views.replaying is not None  # the rollout browser owns the views and the 3D robot
        frames = {}
        for view in self.panels if not replaying else ():
            frame = snap.obs.frame(view)
            v = ViewLayers.from_grounded(frame.rgb, g.view(view) if g else None)
            frames[view] = render_layer(v, self.layer_of(view), caption=f"{view} t={frame.stamp:.1f}s",
                                        rejected=rejected)
        if frames and self.views.push(frames):  # dropped if a replay started meanwhile
            for p in self.panels.values():
                p.rate.tick()
        if snap.scene_version != self._scene_version:
            self._scene_version = snap.scene_version
            self.scene.set_objects(snap.object_names)
            self.scene.set_background(snap.background, snap.seed)
            if snap.status.instruction:
                set_value(self.instruction, snap.status.instruction)
            self.template.options = ["(pick a template)", *instruction_choices(snap.object_names)]
            set_value(self.template, "(pick a template)")
            self._force_3d = True
        now = time.monotonic()
        self._update_3d(snap, now, replaying=replaying)
        if now - self._last_status >= STATUS_PERIOD_S:
            self._last_status = now
            self.rates_hz = {v: round(p.rate.rate(), 2) for v, p in self.panels.items()}
            st = snap.status.with_rates(self.rates_hz)
            held = snap.status.mode == "running" and SCENE_RATES.get(self.scene_rate.value) == 0.0
            self.status_md.content = st.to_markdown() + (HELD_3D_NOTE if held else "")
            self.teleop.update(st, snap)

    def _update_3d(self, snap: Snapshot, now: float, *, replaying: bool) -> None:
        """Update the 3D view at the chosen rate, and whenever the scene or the session's mode changes."""
        if snap.status.mode != self._mode:  # run, pause, episode end, teleop: show the pose it happened at
            self._mode, self._force_3d = snap.status.mode, True
        rate = SCENE_RATES.get(self.scene_rate.value, 0.0)
        if self.teleop.dragging or snap.teleop_active and not snap.teleop_at_goal:
            rate = max(rate, DRAG_SCENE_RATE)  # the browser redraws during a drag anyway; let the arm keep up
        if replaying or not self.views.shows_3d():
            # The live pose comes back with the first snapshot after the replay, or once a page shows the 3D
            # view again (while every page shows the "cameras" layout, an update would redraw a strip).
            self._force_3d = True
        elif rate > 0 and now - self._last_3d >= 1.0 / rate - 0.02 or self._force_3d:
            self._last_3d, self._force_3d = now, False
            self._count_3d += 1
            self._show_3d(snap, clouds=self._count_3d % CLOUD_EVERY == 1)

    def _show_3d(self, snap: Snapshot, *, clouds: bool) -> None:
        """Robot, objects, frusta, the gizmo (and the point clouds), in one atomic update: one browser redraw."""
        g = snap.grounded
        with self.server.atomic():
            if clouds:
                for view in VIEWS:
                    pts, cols = grounded_cloud(snap.obs.frame(view), g, view) if g else (np.zeros((0, 3)), None)
                    self.scene.update_cloud(view, pts, cols if cols is not None else np.zeros((0, 3), np.uint8))
            self.scene.update_robot(snap.obs.q[:6], snap.finger)
            self.scene.update_objects(snap.object_poses)
            thumbs = self._count_3d % THUMB_EVERY == 1
            for view in VIEWS:
                frame = snap.obs.frame(view)
                step = max(1, frame.width // 180)
                self.scene.update_camera(view, frame, frame.rgb[::step, ::step].copy() if thumbs else None)
            self.teleop.follow(snap)
