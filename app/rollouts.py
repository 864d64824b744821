"""The rollout browser tab: pick a recorded episode, scrub its timeline, see the same layers as live.

Frames are decoded on demand (`EpisodeReader.frame`, one or two chunks each), so opening an episode
costs its index, the joint / action series for the plots and one frame, whatever its length. The marks
and selection layers are redrawn from the recorded proposals and grounding with the same code the live
view uses; the policy layer is the recorded grounded image through openpi's resize-with-pad.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as vuplot

from app.layers import LABEL_TO_LAYER, LAYER_LABELS, ViewLayers, render_layer
from obeyed_core.episode.meta import EpisodeMeta, Outcome
from obeyed_core.geometry.resize import POLICY_IMAGE_SIZE, resize_with_pad
from obeyed_core.grounded_json import GroundingRecord
from obeyed_core.record import EpisodeFrame, EpisodeReader, RecordedView, list_episodes
from obeyed_core.robot.ur10e import JOINT_NAMES
from obeyed_core.types import VIEWS, View

NO_EPISODE = "(no episodes yet)"
#: The picker's first entry: refreshing the catalog (at every episode end) must never open an episode by
#: itself, which would put the live camera views into replay; only the operator's choice opens one.
CHOOSE = "(choose an episode)"
DATASET_PREFIX = "dataset #"  # dropdown entries of the opened dataset's episodes: "dataset #<index>: <task> ..."
FRAME_LAYERS = ("rgb", "grounded", "proposals", "grounding", "joint_states", "action", "instruction")
PLAYBACK_HZ = 10.0  # the recording's control rate
SERIES_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#17becf")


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


@dataclass
class OpenEpisode:
    path: Path
    reader: EpisodeReader  # or an obeyed_core.datasets episode source, which answers the same calls
    open_s: float  # wall time to open: index + series + first frame (NaN while opening)


class RolloutBrowser:
    """The "Rollouts" tab (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, episodes_dir: Path, tabs: viser.GuiTabGroupHandle,
                 dataset: Path | None = None) -> None:
        self.server = server
        self.episodes_dir = Path(episodes_dir)
        self.dataset: Any = None  # a LeRobot dataset or MCAP recording whose episodes are listed too
        self.current: OpenEpisode | None = None
        self._lock = threading.RLock()
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._plots: list[viser.GuiUplotHandle] = []
        gui = server.gui
        with tabs.add_tab("Rollouts", viser.Icon.MOVIE):
            self.episode_dd = gui.add_dropdown("Episode", [NO_EPISODE], initial_value=NO_EPISODE)
            refresh = gui.add_button("Refresh catalog", icon=viser.Icon.REFRESH)
            self.meta_md = gui.add_markdown("*Pick an episode.*")
            self.layer = gui.add_dropdown("Rollout layer", list(LAYER_LABELS.values()),
                                          initial_value=LAYER_LABELS["selection"])
            self.slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.controls = gui.add_button_group("Playback", ("<", "play", "pause", ">"))
            self.time_md = gui.add_markdown("")
            blank = np.zeros((270, 360, 3), np.uint8)
            self.images: dict[View, viser.GuiImageHandle] = {
                v: gui.add_image(blank, label=f"{v} (recorded)", format="jpeg", jpeg_quality=85) for v in VIEWS}
            self._plot_folder = gui.add_folder("Joint states and actions")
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

        @refresh.on_click
        def _(_e: viser.GuiEvent) -> None:
            self.refresh()

        @self.episode_dd.on_update
        def _(e: viser.GuiEvent) -> None:
            if self.episode_dd.value not in (NO_EPISODE, CHOOSE):
                try:
                    index = self._dataset_index(self.episode_dd.value)
                    if index is not None:
                        self.open(Path(self.dataset.name), source=self.dataset.episode(index))
                        e = self.dataset.sidecar.episode(index)
                        self.flag.value, self.note.value = e["flag"], e["note"]
                    else:
                        self.open(self.episodes_dir / self.episode_dd.value)
                except Exception as ex:
                    self.meta_md.content = f"**Cannot open** `{self.episode_dd.value}`: {type(ex).__name__}: {ex}"

        @self.slider.on_update
        def _(_e: viser.GuiEvent) -> None:
            self.show(int(self.slider.value))

        @self.layer.on_update
        def _(_e: viser.GuiEvent) -> None:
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

        self._thread = threading.Thread(target=self._play_loop, name="obeyed-rollout-play", daemon=True)
        self._thread.start()
        if dataset is not None:
            self.open_dataset(Path(dataset))  # an unreadable dataset fails the studio's start with its reason
        self.refresh()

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
        """Re-read the catalog into the dropdown (newest first); keeps the selection when it still exists."""
        names: list[str] = []
        if self.episodes_dir.is_dir():
            rows = [e for e in list_episodes(self.episodes_dir) if e.status != "corrupt"]
            names = [e.path.name for e in sorted(rows, key=lambda e: e.path.stat().st_mtime, reverse=True)]
        if self.dataset is not None:
            names += [f"{DATASET_PREFIX}{r.index}: {r.task[:60]} ({r.frames} frames)" for r in self.dataset.episodes()]
        keep = self.episode_dd.value
        self.episode_dd.options = [CHOOSE, *names] if names else [NO_EPISODE]
        if keep in names:
            self.episode_dd.value = keep
        return names

    # ------------------------------------------------------------------------------------------ opening
    def open(self, path: Path, *, source: Any = None) -> OpenEpisode:
        """Open one episode (a recorded file, or a dataset episode `source`): index, plots, metadata, frame 0."""
        t0 = time.perf_counter()
        self._playing.clear()
        reader = EpisodeReader(path) if source is None else source
        with self._lock:
            if self.current is not None:
                self.current.reader.close()
            self.current = OpenEpisode(Path(path), reader, float("nan"))  # open_s is set once frame 0 shows
            n = len(reader)
            self.meta_md.content = episode_markdown(Path(path), reader)
            self._build_plots(reader)
            self.slider.max = max(1, n - 1)
            self.slider.disabled = n <= 1
            if int(self.slider.value) != 0:
                self.slider.value = 0  # its callback draws frame 0
            else:
                self.show(0)
            self.current.open_s = time.perf_counter() - t0
        return self.current

    def _build_plots(self, reader: EpisodeReader) -> None:
        for p in self._plots:
            p.remove()
        self._plots = []
        names = [*(n.replace("_joint", "") for n in JOINT_NAMES), "gripper"]
        titles = ("joint states (rad; gripper 0/1)", "actions: joint targets (rad; gripper 0/1)")
        if reader.meta.get("policy") == "dataset":  # the dataset's own names and units
            names, titles = list(getattr(reader, "joint_names", [])) or names, ("state", "action")
        with self._plot_folder:
            for title, (t, vals) in ((titles[0], reader.joint_series()), (titles[1], reader.action_series())):
                if len(t) < 2 or vals.ndim != 2 or vals.shape[1] == 0:
                    continue
                cols = vals.shape[1]
                series: list[vuplot.Series] = [vuplot.Series(label="t (s)")]
                series += [vuplot.Series(label=names[i] if i < len(names) else f"dim {i}",
                                         stroke=SERIES_COLORS[i % len(SERIES_COLORS)], width=1.5)
                           for i in range(cols)]
                data = (np.asarray(t, np.float64), *(np.nan_to_num(vals[:, i]) for i in range(cols)))
                self._plots.append(self.server.gui.add_uplot(
                    data, tuple(series), title=title, aspect=1.6,
                    scales={"x": vuplot.Scale(time=False)},  # seconds since the episode start, not dates
                    axes=(vuplot.Axis(label="t (s)"), vuplot.Axis(label="rad"))))

    # ------------------------------------------------------------------------------------------ frames
    def frame(self, i: int) -> EpisodeFrame | None:
        with self._lock:
            if self.current is None or len(self.current.reader) == 0:
                return None
            i = int(np.clip(i, 0, len(self.current.reader) - 1))
            return self.current.reader.frame(i, include=FRAME_LAYERS)

    def show(self, i: int) -> None:
        """Draw frame `i` in the chosen layer for both views."""
        fr = self.frame(i)
        if fr is None:
            return
        layer = LABEL_TO_LAYER[self.layer.value]
        g = fr.grounding
        rejected = g.reason if g is not None and g.rejected else ""
        for view in VIEWS:
            v = recorded_layers(fr.view(view), fr.grounding, view)
            self.images[view].image = render_layer(v, layer, caption=f"{view} #{fr.index} t={fr.stamp:.1f}s",
                                                   rejected=rejected)
        q = "" if fr.q is None else ", ".join(f"{v:+.2f}" for v in fr.q)
        a = "" if fr.action is None else ", ".join(f"{v:+.2f}" for v in fr.action)
        n = len(self.current.reader) if self.current else 0
        self.time_md.content = f"**Frame** {fr.index} / {n - 1}, t = {fr.stamp:.1f} s  \n**q:** [{q}]  \n**action:** [{a}]"

    def step(self, delta: int) -> None:
        if self.current is None:
            return
        n = len(self.current.reader)
        self.slider.value = int(np.clip(int(self.slider.value) + delta, 0, max(0, n - 1)))

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self._playing.wait(0.2):
                continue
            t0 = time.monotonic()
            if self.current is not None:
                n = len(self.current.reader)
                if int(self.slider.value) >= n - 1:
                    self._playing.clear()
                else:
                    self.slider.value = int(self.slider.value) + 1  # the slider's callback draws it
            time.sleep(max(0.0, 1.0 / PLAYBACK_HZ - (time.monotonic() - t0)))

    def stop(self) -> None:
        self._stop.set()
        self._playing.clear()
        self._thread.join(2.0)
        with self._lock:
            if self.current is not None:
                self.current.reader.close()
                self.current = None
