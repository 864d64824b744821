"""The rollout browser tab: pick a recorded episode, replay it in the big camera views and the 3D view.

Opening an episode pauses the live stream in the camera views (app/views.py), shows the recorded frames
there under a "REPLAY: <episode>" strip and poses the 3D robot with the recorded joints; "Back to live"
restores both. The plots carry a playhead at the shown frame (viser's uPlot sends no clicks to the server,
so seeking is the frame slider right under them). Playback keeps the recording's own clock (control_hz
of its metadata) times the chosen speed, dropping frames it cannot draw in time rather than slowing down.

Frames are decoded on demand (`EpisodeReader.frame`, one or two chunks each), so opening an episode
costs its index, the joint / action series for the plots and one frame, whatever its length. The marks
and selection layers are redrawn from the recorded proposals and grounding with the same code the live
view uses; the policy layer is the recorded grounded image through openpi's resize-with-pad.

This stays one module because it holds one concept, the replay of one opened episode: the picker, the
plots' playhead, the frame shown in the views and the playback thread all read and move the same state
(the opened episode and its shown frame under one lock); the functions above the class only format its
labels, panel and plot data or resolve an episode name.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as vuplot
from fastapi import APIRouter, HTTPException
from fastapi.responses import RedirectResponse

from app.gui_values import set_value
from app.layers import LABEL_TO_LAYER, LAYER_LABELS, ViewLayers, render_layer
from app.scene3d import Scene3D
from app.views import CameraViews
from obeyed_core.episode.meta import DEFAULT_CONTROL_HZ, EpisodeMeta, Outcome
from obeyed_core.geometry.resize import POLICY_IMAGE_SIZE, resize_with_pad
from obeyed_core.grounded_json import GroundingRecord
from obeyed_core.record import EpisodeFrame, EpisodeReader, RecordedView, list_episodes
from obeyed_core.record.catalog import EpisodeSummary
from obeyed_core.robot.ur10e import JOINT_NAMES
from obeyed_core.types import VIEWS, View

NO_EPISODE = "(no episodes yet)"
#: The picker's first entry: refreshing the catalog (at every episode end) must never open an episode by
#: itself, which would put the live camera views into replay; only the operator's choice opens one.
CHOOSE = "(choose an episode)"
DATASET_PREFIX = "dataset #"  # dropdown entries of the opened dataset's episodes: "dataset #<index>: <task> ..."
FRAME_LAYERS = ("rgb", "grounded", "proposals", "grounding", "joint_states", "action", "instruction", "tf")
SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
ALL = "all"
OUTCOMES = (ALL, "success", "failure", "unfinished")
SERIES_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#17becf")
GRIPPER_COLOR = "#111111"
PLAYHEAD_COLOR = "#e8590c"


def outcome_of(row: EpisodeSummary) -> str:
    """"success", "failure" or "unfinished" (no outcome recorded: a crashed or running recording)."""
    if not row.outcome:
        return "unfinished"
    return "success" if row.outcome.get("success") else "failure"


def scenario_of(row: EpisodeSummary) -> str:
    if row.protocol:
        return f"{row.protocol} k={row.k}" if row.k is not None else row.protocol
    return row.scenario or "?"


def episode_label(row: EpisodeSummary) -> str:
    """One catalog entry as the picker lists it: outcome badge, name, policy, scenario, length, date."""
    badge = {"success": "✓ success", "failure": "✗ failure", "unfinished": "… unfinished"}[outcome_of(row)]
    when = datetime.fromtimestamp(row.path.stat().st_mtime).strftime("%m-%d %H:%M")
    return (f"{badge} | {row.path.name} | {row.policy or '?'} | {scenario_of(row)} | {row.frames} frames "
            f"({row.duration_s:.0f} s) | {when}")


def with_playhead(t: np.ndarray, cols: list[np.ndarray], i: int, lo: float, hi: float) -> tuple[np.ndarray, ...]:
    """uPlot data with a vertical playhead at sample `i`: sample i is doubled and a last series goes from
    `lo` to `hi` across the pair (uPlot draws a series between consecutive non-null points, so it is a line)."""
    i = int(np.clip(i, 0, len(t) - 1))
    x = np.insert(t, i, t[i])
    head = np.full(len(x), np.nan)
    head[i], head[i + 1] = lo, hi
    return (x, *(np.insert(c, i, c[i]) for c in cols), head)


def recorded_layers(rv: RecordedView, grounding: GroundingRecord | None, view: View) -> ViewLayers:
    """A recorded view as the inputs of `render_layer` (missing layers stay None)."""
    rgb = rv.rgb if rv.rgb is not None else np.zeros((270, 360, 3), np.uint8)
    sel = grounding.selection(view) if grounding is not None else None
    policy = resize_with_pad(rv.grounded, *POLICY_IMAGE_SIZE) if rv.grounded is not None else None
    return ViewLayers(rgb=rgb, proposals=rv.proposals, selection=dict(sel.marks) if sel else {},
                      grounded=rv.grounded, policy=policy, source=sel.source if sel else "")


def episode_markdown(path: Path, ep: EpisodeReader) -> str:
    """The metadata panel: scenario, seed, policy, VLM, outcome, frames (old recordings' fields too)."""
    if ep.meta.get("policy") == "dataset":  # an episode of a dataset or another tool's recording
        d = ep.meta
        return "\n".join([f"**Dataset:** `{d.get('source', path)}` ({d.get('format', '?')})  ",
                          f"**Episode:** {d.get('name', '?')}  ", f"**Task:** {d.get('instruction') or '-'}  ",
                          f"**Frames:** {len(ep)} over {ep.duration_s:.1f} s  ",
                          f"**Mapping:** base `{(d.get('mapping') or {}).get('base')}`, wrist "
                          f"`{(d.get('mapping') or {}).get('wrist')}`"])
    m = EpisodeMeta.from_dict(ep.meta)
    o = Outcome.from_dict(ep.outcome) if ep.outcome else None
    if o is None:
        outcome = "unfinished (crashed recording?)"
    else:
        cut = ", cut at the step limit" if o.cut_at_limit else ""
        outcome = (f"{'success' if o.success else 'failure'}: {o.reason} "
                   f"(ended by {o.ended_by or '?'}{cut})")
    lines = [
        f"**File:** `{path.name}` ({ep.status})  ",
        f"**Instruction:** {m.instruction or '-'}  ",
        f"**Scenario:** {m.protocol or m.scenario.get('protocol', '?')} k={m.k if m.k is not None else '?'} "
        f"bg={m.background or '?'} seed={m.seed if m.seed is not None else '?'}  ",
        f"**Target:** {m.target or '-'}  ",
        f"**Policy:** {m.policy or '?'} ({m.controller}) | **VLM:** {m.vlm or '?'} | "
        f"**Segmenter:** {m.segmenter or '?'} | {m.control_hz:g} Hz  ",
        f"**Outcome:** {outcome}  ",
        f"**Frames:** {len(ep)} over {ep.duration_s:.1f} s  ",
    ]
    return "\n".join(lines)


def resolve_episode(episodes_dir: Path, episode: str) -> Path:
    """The recording `episode` names: a file of the episodes folder, else a path (absolute, or relative to
    the working folder, as the evaluation report writes them) to an existing .mcap file."""
    if not episode.endswith(".mcap"):
        raise ValueError(f"episode {episode!r} is not an .mcap recording: pass NAME.mcap from the episodes folder "
                         "or the path of a recording")
    for cand in (Path(episodes_dir) / episode, Path(episode)):
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"no recording {episode!r} in {episodes_dir} nor at that path: check the name "
                            "(obeyed episodes list) or start the studio with --episodes pointing at its folder")


@dataclass
class OpenEpisode:
    path: Path
    reader: EpisodeReader  # or an obeyed_core.datasets episode source, which answers the same calls
    open_s: float  # wall time to open: index + series + first frame (NaN while opening)


class RolloutBrowser:
    """The "Rollouts" tab (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, episodes_dir: Path, tabs: viser.GuiTabGroupHandle,
                 dataset: Path | None = None, *, views: CameraViews | None = None,
                 scene: Scene3D | None = None) -> None:
        self.server, self.views, self.scene = server, views, scene
        self.episodes_dir = Path(episodes_dir)
        self.dataset: Any = None  # a LeRobot dataset or MCAP recording whose episodes are listed too
        self.current: OpenEpisode | None = None
        self._lock = threading.RLock()
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._plots: list[tuple[viser.GuiUplotHandle, np.ndarray, list[np.ndarray], float, float]] = []
        self._labels: dict[str, str] = {}  # picker entry -> episode file name
        self._shown = -1  # frame index in the views
        #: (monotonic time, frame index) of every frame drawn by playback: the achieved frame rate.
        self.play_log: list[tuple[float, int]] = []
        with tabs.add_tab("Rollouts", viser.Icon.MOVIE):
            self._build_picker(server.gui)
            self._build_playback(server.gui)
            self._build_dataset_panel(server.gui, dataset)
        self._thread = threading.Thread(target=self._play_loop, name="obeyed-rollout-play", daemon=True)
        self._thread.start()
        if dataset is not None:
            self.open_dataset(Path(dataset))  # an unreadable dataset fails the studio's start with its reason
        self.refresh()

    # ------------------------------------------------------------------------------------------ widgets
    # Each builder adds its widgets in the tab's top-to-bottom order (the browser tests find them by label
    # and order), then wires their callbacks.
    def _build_picker(self, gui: viser.GuiApi) -> None:
        """The replay strip, "Back to live", the catalog filters, the episode picker and the layer choice."""
        self.replay_md = gui.add_markdown("*Live stream in the camera views.*")
        self.back = gui.add_button("Back to live", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        with gui.add_folder("Filters", expand_by_default=False):
            self.f_outcome = gui.add_dropdown("Outcome", OUTCOMES, initial_value=ALL)
            self.f_policy = gui.add_dropdown("Policy", (ALL,), initial_value=ALL)
            self.f_scenario = gui.add_dropdown("Scenario", (ALL,), initial_value=ALL)
        self.episode_dd = gui.add_dropdown("Episode", [NO_EPISODE], initial_value=NO_EPISODE)
        refresh = gui.add_button("Refresh catalog", icon=viser.Icon.REFRESH)
        self.meta_md = gui.add_markdown("*Pick an episode.*")
        self.layer = gui.add_dropdown("Rollout layer", list(LAYER_LABELS.values()),
                                      initial_value=LAYER_LABELS["selection"])

        def _refresh(_e: viser.GuiEvent) -> None:
            self.refresh()

        refresh.on_click(_refresh)
        for f in (self.f_outcome, self.f_policy, self.f_scenario):
            f.on_update(_refresh)
        self.back.on_click(lambda _e: self.leave_replay())
        self.episode_dd.on_update(lambda _e: self._on_episode_chosen())
        self.layer.on_update(lambda _e: self.show(int(self.slider.value)))

    def _on_episode_chosen(self) -> None:
        """Open the picked entry: a dataset episode (with its saved flag and note) or a recorded file."""
        choice = self.episode_dd.value
        if choice in (NO_EPISODE, CHOOSE):
            return
        try:
            index = self._dataset_index(choice)
            if index is not None:
                self.open(Path(self.dataset.name), source=self.dataset.episode(index))
                saved = self.dataset.sidecar.episode(index)
                set_value(self.flag, saved["flag"])
                set_value(self.note, saved["note"])
            else:
                self.open(self.episodes_dir / self._labels.get(choice, choice))
        except Exception as ex:
            self.meta_md.content = f"**Cannot open** `{choice}`: {type(ex).__name__}: {ex}"

    def _build_playback(self, gui: viser.GuiApi) -> None:
        """The plots' folder, the frame slider (the seek control), play / pause / step and the speed."""
        self._plot_folder = gui.add_folder("Joint states and actions")
        self.slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True,
                                     hint="seek: the plots above show this frame's playhead")
        self.controls = gui.add_button_group("Playback", ("<", "play", "pause", ">"))
        self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x",
                                      hint="times the recording's control rate")
        self.time_md = gui.add_markdown("")

        @self.slider.on_update
        def _(_e: viser.GuiEvent) -> None:
            if int(self.slider.value) != self._shown:  # playback draws before it moves the slider
                self.show(int(self.slider.value))

        @self.controls.on_click
        def _(e: viser.GuiEvent) -> None:
            v = e.target.value
            if v == "play":
                self._playing.set()
            elif v == "pause":
                self._playing.clear()
            else:
                self._playing.clear()
                self.step(-1 if v == "<" else 1)

    def _build_dataset_panel(self, gui: viser.GuiApi, dataset: Path | None) -> None:
        """The "Your own data" folder: open a dataset by path, flag and note its episodes beside the data."""
        with gui.add_folder("Your own data (LeRobot dataset / MCAP)", expand_by_default=dataset is not None):
            self.dataset_path = gui.add_text("Dataset path", initial_value=str(dataset or ""))
            open_ds = gui.add_button("Open dataset", icon=viser.Icon.FOLDER_OPEN)
            self.flag = gui.add_dropdown("Episode flag", ("", "good", "bad", "review"), initial_value="")
            self.note = gui.add_text("Episode note", initial_value="")
            save_flag = gui.add_button("Save flag and note (beside the data)")

        @open_ds.on_click
        def _(_e: viser.GuiEvent) -> None:
            try:
                self.open_dataset(Path(self.dataset_path.value))
            except Exception as ex:
                self.meta_md.content = f"**Cannot open dataset** `{self.dataset_path.value}`: {ex}"

        @save_flag.on_click
        def _(_e: viser.GuiEvent) -> None:
            index = self._dataset_index(self.episode_dd.value)
            if self.dataset is None or index is None:
                self.meta_md.content = "*Flags and notes are for dataset episodes: pick one first.*"
                return
            self.dataset.sidecar.set_episode(index, flag=self.flag.value, note=self.note.value)

    # ------------------------------------------------------------------------------------------ datasets
    def open_dataset(self, path: Path) -> list[str]:
        """List the episodes of a LeRobot dataset folder or an .mcap recording beside the recorded ones."""
        from obeyed_core.datasets.catalog import open_dataset

        self.dataset = open_dataset(path)
        return self.refresh()

    def _dataset_index(self, name: str) -> int | None:
        if self.dataset is None or not name.startswith(DATASET_PREFIX):
            return None
        return int(name[len(DATASET_PREFIX):].split(":", 1)[0])

    # ------------------------------------------------------------------------------------------ catalog
    def refresh(self) -> list[str]:
        """Re-read the catalog into the picker (newest first, the filters applied); keeps the selection."""
        rows: list[EpisodeSummary] = []
        if self.episodes_dir.is_dir():
            rows = sorted((e for e in list_episodes(self.episodes_dir) if e.status != "corrupt"),
                          key=lambda e: e.path.stat().st_mtime, reverse=True)
        self._set_filter_options(rows)
        want = (self.f_outcome.value, self.f_policy.value, self.f_scenario.value)
        kept = [r for r in rows if all(w in (ALL, got) for w, got in
                                       zip(want, (outcome_of(r), r.policy or "?", scenario_of(r)), strict=True))]
        self._labels = {episode_label(r): r.path.name for r in kept}
        names = list(self._labels)
        if self.dataset is not None:
            names += [f"{DATASET_PREFIX}{r.index}: {r.task[:60]} ({r.frames} frames)" for r in self.dataset.episodes()]
        keep = self.episode_dd.value
        self.episode_dd.options = [CHOOSE, *names] if names else [NO_EPISODE]
        if keep in names:
            set_value(self.episode_dd, keep)
        return names

    def _set_filter_options(self, rows: list[EpisodeSummary]) -> None:
        for dd, values in ((self.f_policy, {r.policy or "?" for r in rows}),
                           (self.f_scenario, {scenario_of(r) for r in rows})):
            options = (ALL, *sorted(values))
            if tuple(dd.options) != options:
                keep = dd.value
                dd.options = options
                set_value(dd, keep if keep in options else ALL)

    def label_of(self, name: str) -> str | None:
        """The picker entry of episode file `name` (None when filtered out or absent)."""
        return next((label for label, n in self._labels.items() if n == name), None)

    # ------------------------------------------------------------------------------------------ opening
    def _enter_replay(self, name: str) -> None:
        if self.views is not None:
            self.views.enter_replay(name)
        self.replay_md.content = f"**REPLAY:** `{name}` in the camera and 3D views (the live stream is paused there)"
        self.back.disabled = False

    def leave_replay(self) -> None:
        """Stop playback and give the camera and 3D views back to the live stream."""
        self._playing.clear()
        if self.views is not None:
            self.views.leave_replay()
        self.replay_md.content = "*Live stream in the camera views.*"
        self.back.disabled = True

    def open_at(self, episode: str, frame: int) -> OpenEpisode:
        """Open `episode` (a file in the episodes folder, or a path to an .mcap) at `frame` (the replay URL)."""
        path = resolve_episode(self.episodes_dir, episode)
        with self._lock:
            if self.current is None or self.current.path != path:
                self.open(path)
            assert self.current is not None
            n = len(self.current.reader)
            set_value(self.slider, int(np.clip(frame, 0, max(0, n - 1))))
            self.show(int(self.slider.value))
            return self.current

    def open(self, path: Path, *, source: Any = None) -> OpenEpisode:
        """Open one episode (a recorded file, or a dataset episode `source`): index, plots, metadata, frame 0."""
        t0 = time.perf_counter()
        self._playing.clear()
        reader = EpisodeReader(path) if source is None else source
        with self._lock:
            if self.current is not None:
                self.current.reader.close()
            self.current = OpenEpisode(Path(path), reader, float("nan"))  # open_s is set once frame 0 shows
            self._enter_replay(Path(path).name)
            self._shown = -1
            n = len(reader)
            self.meta_md.content = episode_markdown(Path(path), reader)
            self._build_plots(reader)
            self.slider.max = max(1, n - 1)
            self.slider.disabled = n <= 1
            if int(self.slider.value) != 0:
                set_value(self.slider, 0)  # its callback draws frame 0
            else:
                self.show(0)
            self.current.open_s = time.perf_counter() - t0
        return self.current

    def _build_plots(self, reader: EpisodeReader) -> None:
        """Joint states and actions against time; the gripper (0/1) on its own right-hand axis, not the
        radian one; an orange playhead at the shown frame (`_move_playhead`)."""
        for p in self._plots:
            p[0].remove()
        self._plots = []
        names = [*(n.replace("_joint", "") for n in JOINT_NAMES), "gripper"]
        titles = ("joint states", "actions: joint targets")
        dataset = reader.meta.get("policy") == "dataset"
        if dataset:  # the dataset's own names and units
            names, titles = list(getattr(reader, "joint_names", [])) or names, ("state", "action")
        with self._plot_folder:
            for title, (t, vals) in ((titles[0], reader.joint_series()), (titles[1], reader.action_series())):
                if len(t) < 2 or vals.ndim != 2 or vals.shape[1] == 0:
                    continue
                self._plots.append(self._plot(title, np.asarray(t, np.float64), vals, names, gripper=not dataset))

    def _plot(self, title: str, t: np.ndarray, vals: np.ndarray, names: list[str], *,
              gripper: bool) -> tuple[viser.GuiUplotHandle, np.ndarray, list[np.ndarray], float, float]:
        cols = [np.nan_to_num(vals[:, i]) for i in range(vals.shape[1])]
        grip = gripper and len(cols) == len(JOINT_NAMES) + 1  # six joints + the 0/1 gripper
        series: list[vuplot.Series] = [vuplot.Series(label="t (s)")]
        for i in range(len(cols)):
            is_grip = grip and i == len(cols) - 1
            s = vuplot.Series(label=names[i] if i < len(names) else f"dim {i}",
                              stroke=GRIPPER_COLOR if is_grip else SERIES_COLORS[i % len(SERIES_COLORS)],
                              width=1.5, scale="grip" if is_grip else "y")
            if is_grip:
                s["dash"] = (4, 3)
            series.append(s)
        series.append(vuplot.Series(label="frame", stroke=PLAYHEAD_COLOR, width=2, spanGaps=False,
                                    points={"show": False}))
        radian = np.concatenate(cols[:-1] if grip else cols)
        lo, hi = float(radian.min()) - 0.05, float(radian.max()) + 0.05
        scales = {"x": vuplot.Scale(time=False), "y": vuplot.Scale(range=(lo, hi))}
        axes = [vuplot.Axis(label="t (s)"), vuplot.Axis(label="rad", scale="y")]
        if grip:
            scales["grip"] = vuplot.Scale(range=(-0.05, 1.05))
            axes.append(vuplot.Axis(label="gripper 0/1", scale="grip", side=1, grid={"show": False}))
        handle = self.server.gui.add_uplot(with_playhead(t, cols, 0, lo, hi), tuple(series), title=title,
                                           aspect=1.6, scales=scales, axes=tuple(axes))
        return handle, t, cols, lo, hi

    def _move_playhead(self, i: int) -> None:
        for handle, t, cols, lo, hi in self._plots:
            handle.data = with_playhead(t, cols, i, lo, hi)

    # ------------------------------------------------------------------------------------------ frames
    def frame(self, i: int) -> EpisodeFrame | None:
        with self._lock:
            if self.current is None or len(self.current.reader) == 0:
                return None
            i = int(np.clip(i, 0, len(self.current.reader) - 1))
            return self.current.reader.frame(i, include=FRAME_LAYERS)

    def show(self, i: int) -> None:
        """Draw frame `i` in the chosen layer in the big camera views, pose the 3D robot, move the playheads."""
        fr = self.frame(i)
        if fr is None or self.current is None:
            return
        self._shown = fr.index
        layer = LABEL_TO_LAYER[self.layer.value]
        g = fr.grounding
        rejected = g.reason if g is not None and g.rejected else ""
        frames = {view: render_layer(recorded_layers(fr.view(view), fr.grounding, view), layer,
                                     caption=f"{view} #{fr.index} t={fr.stamp:.1f}s", rejected=rejected)
                  for view in VIEWS}
        name = self.current.path.name
        if self.views is not None and self.views.replaying == name:
            self.views.push(frames, replay=f"{name} #{fr.index}")
        if self.scene is not None and fr.q is not None and len(fr.q) >= 6:
            self.scene.replay_pose(fr.q, {v: fr.view(v).T_world_cam for v in VIEWS})
        self._move_playhead(fr.index)
        q = "" if fr.q is None else ", ".join(f"{v:+.2f}" for v in fr.q)
        a = "" if fr.action is None else ", ".join(f"{v:+.2f}" for v in fr.action)
        n = len(self.current.reader)
        self.time_md.content = f"**Frame** {fr.index} / {n - 1}, t = {fr.stamp:.1f} s  \n**q:** [{q}]  \n**action:** [{a}]"

    def step(self, delta: int) -> None:
        if self.current is None:
            return
        n = len(self.current.reader)
        set_value(self.slider, int(np.clip(int(self.slider.value) + delta, 0, max(0, n - 1))))

    def playback_hz(self) -> float:
        """Frames per second to play at: the recording's control rate times the chosen speed."""
        hz = DEFAULT_CONTROL_HZ
        if self.current is not None:
            with contextlib.suppress(Exception):
                hz = float(self.current.reader.meta.get("control_hz") or self.current.reader.meta.get("fps") or hz)
        return hz * SPEEDS.get(self.speed.value, 1.0)

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self._playing.wait(0.2):
                continue
            self._play_run()

    def _play_run(self) -> None:
        """Play from the current frame on the recording's clock until the end, pause or a speed change."""
        if self.current is None:
            self._playing.clear()
            return
        hz, start, t0 = self.playback_hz(), int(self.slider.value), time.monotonic()
        n = len(self.current.reader)
        while self._playing.is_set() and not self._stop.is_set() and self.current is not None:
            if self.playback_hz() != hz:
                return  # the caller restarts on the new clock from where it is
            target = min(n - 1, start + int((time.monotonic() - t0) * hz))
            if target != self._shown:
                self.show(target)  # the frame due now: frames that could not be drawn in time are skipped
                self.play_log.append((time.monotonic(), target))
                del self.play_log[:-1000]
                set_value(self.slider, target)
            if target >= n - 1:
                self._playing.clear()
                return
            due = t0 + (target + 1 - start) / hz
            time.sleep(max(0.0, min(0.2, due - time.monotonic())))

    def stop(self) -> None:
        self._stop.set()
        self._playing.clear()
        self._thread.join(2.0)
        with self._lock:
            if self.current is not None:
                self.current.reader.close()
                self.current = None


def replay_router(browser: RolloutBrowser, studio_url: str) -> APIRouter:
    """`GET /replay?episode=NAME&frame=N` on the studio's web app: open the episode at frame N in the studio's
    views, then redirect to the studio page (viser's page never tells the server its own URL, so the link
    the evaluation report writes points here)."""
    router = APIRouter()

    @router.get("/replay")
    def replay(episode: str, frame: int = 0) -> RedirectResponse:
        try:
            browser.open_at(episode, frame)
        except (ValueError, FileNotFoundError) as e:
            raise HTTPException(status_code=404, detail=str(e)) from e
        return RedirectResponse(studio_url, status_code=303)

    return router
