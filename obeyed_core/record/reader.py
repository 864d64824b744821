"""Random access to a recorded OBEYED episode, finished or cut off by a crash.

The generic part (which messages exist and where, crash tolerance, chunk cache) is `mcap_index.McapIndex`;
this module decodes episodes on top of it: the episode and outcome metadata, steps, frames and series.
Step i is the i-th /joint_states log time (the writer's commit record, see writer.py); reading step i
decompresses the one or two chunks that hold it.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.grounded_json import GroundingRecord
from obeyed_core.record import foxglove as fg
from obeyed_core.record.mcap_index import CorruptMcap, McapIndex
from obeyed_core.record.writer import STEP_TOPIC, camera_frame_id
from obeyed_core.types import VIEWS, CameraFrame, Observation, Proposals, SegInfo, View

#: Per-view layers and global fields `frame(include=...)` understands.
VIEW_LAYERS: tuple[str, ...] = ("rgb", "depth", "seg", "calibration", "grounded", "marks", "proposals")
GLOBAL_FIELDS: tuple[str, ...] = ("grounding", "tf", "instruction", "action", "joint_states")


#: An episode file that is not a readable MCAP (the index's error, under the name episode code uses).
CorruptEpisode = CorruptMcap


@dataclass
class RecordedView:
    """One camera at one step, decoded; None where the episode did not record that layer."""

    rgb: np.ndarray | None = None  # H x W x 3 uint8
    depth: np.ndarray | None = None  # H x W float32 metres, 0 = no return
    seg: np.ndarray | None = None  # H x W int32 instance ids
    seg_ids: dict[int, SegInfo] | None = None
    grounded: np.ndarray | None = None  # H x W x 3 uint8, what the policy saw
    marks: dict[str, Any] | None = None  # the foxglove.ImageAnnotations message
    proposals: Proposals | None = None
    K: np.ndarray | None = None  # 3 x 3
    T_world_cam: np.ndarray | None = None  # 4 x 4, OpenCV camera convention

    def camera_frame(self, stamp: float = 0.0) -> CameraFrame:
        """Back to the pipeline's input type (to re-run grounding on a recorded episode)."""
        if self.rgb is None or self.K is None or self.T_world_cam is None:
            raise ValueError("camera_frame needs rgb, calibration and tf")
        return CameraFrame(rgb=self.rgb, K=self.K, T_world_cam=self.T_world_cam, depth=self.depth,
                           seg=self.seg, seg_ids=self.seg_ids, stamp=stamp)


@dataclass
class EpisodeFrame:
    """Everything recorded at one step."""

    index: int
    stamp: float  # seconds since the episode started
    base: RecordedView
    wrist: RecordedView
    joint_names: list[str] = field(default_factory=list)
    q: np.ndarray | None = None  # 7: six joint angles + gripper
    action: np.ndarray | None = None
    instruction: str = ""
    grounding: GroundingRecord | None = None  # the obeyed.Grounding message, decoded
    transforms: dict[str, np.ndarray] = field(default_factory=dict)  # child frame -> T_world_child

    def view(self, view: View) -> RecordedView:
        return self.base if view == "base" else self.wrist

    def observation(self) -> Observation:
        q = self.q if self.q is not None else np.zeros(7)
        return Observation(self.base.camera_frame(self.stamp), self.wrist.camera_frame(self.stamp), q=q,
                           instruction=self.instruction, stamp=self.stamp)


def metadata_values(md: dict[str, str]) -> dict[str, Any]:
    """A metadata record back to typed values (its "json" entry, see writer.metadata_record)."""
    if "json" in md:
        try:
            return dict(json.loads(md["json"]))
        except (ValueError, TypeError):
            pass
    return dict(md)


class EpisodeReader(McapIndex):
    """Read an episode file: `meta`, `outcome`, `topics`, `counts`, `frame(i)`, `iter_frames()`, series.

    `status` is "ok" for a finished file and "crashed" for one without a summary (then `problems` says
    where reading stopped). Raises CorruptEpisode when nothing is readable.
    """

    def __init__(self, path: str | Path, *, cache_chunks: int = 4) -> None:
        super().__init__(path, cache_chunks=cache_chunks)
        self._series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.meta: dict[str, Any] = metadata_values(self.metadata.get("episode", {}))
        out = self.metadata.get("outcome")
        self.outcome: dict[str, Any] | None = metadata_values(out) if out is not None else None
        self.step_times = self.log_times(STEP_TOPIC)
        self._step_set = set(self.step_times.tolist())
        t0 = self.meta.get("start_time_ns")
        self.start_time_ns = int(t0) if isinstance(t0, int) else int(self.step_times[0]) if len(self) else 0
        self.stamps = (self.step_times - self.start_time_ns).astype(np.float64) * 1e-9

    def __len__(self) -> int:
        return len(self.step_times)

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic that belong to a complete step (the frame count of per-step channels)."""
        return {t: int(np.isin(self.log_times(t), self.step_times).sum()) for t in self.topics}

    @property
    def duration_s(self) -> float:
        return float(self.stamps[-1] - self.stamps[0]) if len(self) > 1 else 0.0

    def step_message(self, topic: str, i: int) -> dict[str, Any] | None:
        return self.message(topic, int(self.step_times[self._check(i)]))

    def _check(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"step {i} out of range (episode has {n} steps)")
        return i % n

    # --- decoded access -------------------------------------------------------------------------------
    def seg_ids(self, view: View, log_time: int | None = None) -> dict[int, SegInfo] | None:
        """Ground-truth id map of `view` in force at `log_time` (default: the last one recorded)."""
        times = self.log_times("/segmentation_info")
        if log_time is not None:
            times = times[times <= log_time]
        if len(times):
            msg = self.message("/segmentation_info", int(times[-1]))
            items = (msg or {}).get("views", {}).get(view)
        else:
            items = metadata_values(self.metadata.get("segmentation", {})).get(view)
        if not items:
            return None
        return {int(d["id"]): SegInfo(d["name"], d["kind"]) for d in items}

    def frame(self, i: int, *, include: Collection[str] | None = None) -> EpisodeFrame:
        """Step `i` decoded. `include` limits decoding to some of VIEW_LAYERS / GLOBAL_FIELDS (all by default)."""
        i = self._check(i)
        lt = int(self.step_times[i])
        want = set(VIEW_LAYERS + GLOBAL_FIELDS) if include is None else set(include)
        unknown = want - set(VIEW_LAYERS + GLOBAL_FIELDS)
        if unknown:
            raise ValueError(f"unknown layers {sorted(unknown)}; choose from {VIEW_LAYERS + GLOBAL_FIELDS}")
        transforms: dict[str, np.ndarray] = {}
        if "tf" in want or "calibration" in want:
            tf = self.message("/tf", lt)
            transforms = fg.transforms_from_message(tf) if tf else {}
        views = {v: self._view(v, lt, want, transforms) for v in VIEWS}
        fr = EpisodeFrame(index=i, stamp=float(self.stamps[i]), base=views["base"], wrist=views["wrist"],
                          transforms=transforms if "tf" in want else {})
        if "joint_states" in want and (js := self.message(STEP_TOPIC, lt)) is not None:
            fr.joint_names, fr.q = list(js["name"]), np.asarray(js["position"], np.float64)
        if "action" in want and (a := self.message("/action", lt)) is not None:
            fr.action = np.asarray(a["target"], np.float64)
        if "instruction" in want and (ins := self.message("/instruction", lt)) is not None:
            fr.instruction = ins["text"]
        if "grounding" in want and (g := self.message("/grounding", lt)) is not None:
            try:
                fr.grounding = GroundingRecord.from_dict(g)
            except (ValueError, TypeError, AttributeError) as e:
                raise CorruptEpisode(f"{self.path.name}: step {i}: unreadable /grounding message ({e})") from e
        return fr

    def _view(self, view: View, lt: int, want: set[str], transforms: dict[str, np.ndarray]) -> RecordedView:
        rv = RecordedView()
        if "rgb" in want and (m := self.message(f"/{view}/rgb", lt)) is not None:
            rv.rgb = fg.decode_compressed_image(m)
        if "depth" in want and (m := self.message(f"/{view}/depth", lt)) is not None:
            rv.depth = fg.mm_to_depth(fg.decode_raw_image(m))
        if "seg" in want and (m := self.message(f"/{view}/seg", lt)) is not None:
            rv.seg = fg.decode_raw_image(m).astype(np.int32)
            rv.seg_ids = self.seg_ids(view, lt)
        if "grounded" in want and (m := self.message(f"/{view}/grounded", lt)) is not None:
            rv.grounded = fg.decode_compressed_image(m)
        if "marks" in want:
            rv.marks = self.message(f"/{view}/marks", lt)
        if "proposals" in want and (m := self.message(f"/{view}/proposals", lt)) is not None:
            rv.proposals = fg.proposals_from_message(m)
        if "calibration" in want:
            if (m := self.message(f"/{view}/calibration", lt)) is not None:
                rv.K = np.asarray(m["K"], np.float64).reshape(3, 3)
            rv.T_world_cam = transforms.get(camera_frame_id(view))
        return rv

    def iter_frames(self, *, include: Collection[str] | None = None) -> Iterator[EpisodeFrame]:
        for i in range(len(self)):
            yield self.frame(i, include=include)

    # --- time series ----------------------------------------------------------------------------------
    def _series_of(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(seconds, values) of a small per-step vector topic, decoding one chunk at a time."""
        if topic not in self._series:
            times, rows = [], []
            for lt, data in self.iter_topic(topic, self._step_set):
                rows.append(json.loads(data)[key])
                times.append((lt - self.start_time_ns) * 1e-9)
            order = np.argsort(times)
            t = np.asarray(times, np.float64)[order]
            width = max((len(r) for r in rows), default=0)
            vals = np.full((len(rows), width), np.nan)
            for j, r in enumerate(rows):
                vals[j, : len(r)] = r
            self._series[topic] = (t, vals[order])
        return self._series[topic]

    def _stored_series(self, t_key: str, v_key: str, expected: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The writer's "series" metadata, if present and consistent with the indexed messages."""
        s = metadata_values(self.metadata.get("series", {}))
        t, v = s.get(t_key), s.get(v_key)
        if not isinstance(t, list) or not isinstance(v, list) or len(t) != expected or len(v) != expected:
            return None
        width = max((len(r) for r in v), default=0)
        vals = np.full((len(v), width), np.nan)
        for j, r in enumerate(v):
            vals[j, : len(r)] = r
        return np.asarray(t, np.float64), vals

    def joint_series(self, *, decode: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(t [N] seconds, q [N x 7]) for plotting; from the "series" metadata unless `decode`."""
        stored = None if decode else self._stored_series("t", "q", len(self))
        return stored if stored is not None else self._series_of(STEP_TOPIC, "position")

    def action_series(self, *, decode: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(t [M] seconds, action [M x D]) over the steps that recorded an action."""
        stored = None if decode else self._stored_series("action_t", "action", self.counts.get("/action", 0))
        return stored if stored is not None else self._series_of("/action", "target")
