"""Read a LeRobot dataset from a local folder, formats v2.1 and v3.0, with pyarrow and PyAV (no lerobot).

v2.1 (lerobot 0.3.x, what openpi's pinned lerobot reads): one parquet and one mp4 per camera per episode.
  meta/info.json        codebase_version, fps, chunks_size, data_path / video_path templates, features
  meta/tasks.jsonl      {"task_index", "task"}
  meta/episodes.jsonl   {"episode_index", "tasks": [...], "length"}
  data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet
  videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4   (frame i at i / fps)

v3.0 (lerobot >= 0.4): many episodes per file.
  meta/info.json        as above, templates with {chunk_index} / {file_index}
  meta/tasks.parquet    one row per task: the task string (pandas index "task") and task_index
  meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet   one row per episode: episode_index,
                        tasks (list of strings), length, data/chunk_index, data/file_index,
                        dataset_from_index, dataset_to_index (global `index` range), and per camera
                        videos/{key}/chunk_index, videos/{key}/file_index, videos/{key}/from_timestamp,
                        videos/{key}/to_timestamp (where the episode sits in the concatenated video)
  data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet             frames of several episodes
  videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4   episodes one after another

Frame i of an episode is the parquet row with frame_index i; its image is the video frame at
from_timestamp + timestamp (from_timestamp = 0 in v2.1). Image features (dtype "image", PNG bytes in the
parquet) are read too. Nothing in the folder is ever written.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from obeyed_core.datasets.calibration import Calibration
from obeyed_core.datasets.mapping import (
    Mapping,
    Sidecar,
    guess_dims,
    guess_views,
    sidecar_path,
    validate_mapping,
)
from obeyed_core.datasets.source import DatasetError, EpisodeSource
from obeyed_core.datasets.video import VideoFile
from obeyed_core.record import foxglove as fg
from obeyed_core.record.reader import EpisodeFrame, RecordedView
from obeyed_core.types import VIEWS, View

SUPPORTED_VERSIONS: tuple[str, ...] = ("v2.0", "v2.1", "v3.0")
INDEX_COLUMNS: tuple[str, ...] = ("timestamp", "frame_index", "episode_index", "index", "task_index")
CAMERA_DTYPES: tuple[str, ...] = ("video", "image")


@dataclass
class EpisodeInfo:
    """Where one episode's rows and video frames are."""

    index: int
    length: int
    tasks: list[str]
    data_file: str  # relative to the dataset root
    videos: dict[str, tuple[str, float, float]] = field(default_factory=dict)  # key -> (file, from_s, to_s)
    row: dict[str, Any] = field(default_factory=dict)  # the whole episodes-table row (v3.0: stats columns too)

    @property
    def task(self) -> str:
        return self.tasks[0] if self.tasks else ""


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path.parent.parent} is not a LeRobot dataset: {path.name} is missing "
                           f"(expected {path.relative_to(path.parent.parent)})") from None
    except ValueError as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        raise DatasetError(f"{path} is missing; a v2.1 dataset lists its "
                           f"{path.stem} there (rewrite the dataset with lerobot)")
    rows = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except ValueError as e:
                raise DatasetError(f"{path}:{n} is not valid JSON: {e}") from None
    return rows


class LeRobotFolder:
    """A local LeRobot dataset: `info`, `version`, `fps`, `cameras`, `vectors`, `tasks`, `episodes`,
    the `mapping` (from the sidecar, else guessed) and `episode(i)` -> an EpisodeSource."""

    def __init__(self, root: str | Path, *, sidecar: str | Path | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root} is not a folder (a LeRobot dataset is a folder with meta/info.json)")
        self.info: dict[str, Any] = _read_json(self.root / "meta" / "info.json")
        self.version = str(self.info.get("codebase_version", "?"))
        if self.version not in SUPPORTED_VERSIONS:
            raise DatasetError(
                f"{self.root}: LeRobot format {self.version} cannot be read here (v2.1 and v3.0 can); convert it "
                "with lerobot's own script: `python -m lerobot.datasets.v30.convert_dataset_v21_to_v30` "
                "for older v2 data, or re-record it")
        self.fps = float(self.info.get("fps") or 0)
        if self.fps <= 0:
            raise DatasetError(f"{self.root}/meta/info.json has no positive fps")
        self.features: dict[str, dict[str, Any]] = dict(self.info.get("features") or {})
        self.cameras = [k for k, f in self.features.items() if f.get("dtype") in CAMERA_DTYPES]
        self.vectors = {k: int(f["shape"][0]) for k, f in self.features.items()
                        if k not in INDEX_COLUMNS and f.get("dtype", "").startswith("float")
                        and len(f.get("shape") or []) == 1}
        self.v3 = self.version.startswith("v3")
        self.tasks = self._load_tasks()
        self.episodes = self._load_episodes()
        self.sidecar = Sidecar(Path(sidecar) if sidecar else sidecar_path(self.root))
        self.mapping = self.sidecar.mapping or self.guess_mapping()
        validate_mapping(self.mapping, self.cameras, self.vectors)
        self.calibration = Calibration.load(self.mapping.calibration) if self.mapping.calibration else None
        self._tables: OrderedDict[str, pa.Table] = OrderedDict()
        self._lock = threading.Lock()

    # --- metadata ---------------------------------------------------------------------------------------
    def _load_tasks(self) -> dict[int, str]:
        if not self.v3:
            return {int(r["task_index"]): str(r["task"]) for r in _read_jsonl(self.root / "meta" / "tasks.jsonl")}
        path = self.root / "meta" / "tasks.parquet"
        if not path.exists():
            raise DatasetError(f"{path} is missing; a v3.0 dataset lists its tasks there")
        t = pq.read_table(path)
        text = next((c for c in ("task", "__index_level_0__") if c in t.column_names), None)
        if text is None or "task_index" not in t.column_names:
            raise DatasetError(f"{path}: expected a task column and task_index, found {t.column_names}")
        return {int(i): str(s) for i, s in zip(t["task_index"].to_pylist(), t[text].to_pylist(), strict=True)}

    def _load_episodes(self) -> list[EpisodeInfo]:
        return self._episodes_v3() if self.v3 else self._episodes_v2()

    def _episodes_v2(self) -> list[EpisodeInfo]:
        chunks = int(self.info.get("chunks_size") or 1000)
        data_t, video_t = str(self.info["data_path"]), self.info.get("video_path")
        out = []
        for r in sorted(_read_jsonl(self.root / "meta" / "episodes.jsonl"), key=lambda r: r["episode_index"]):
            ep = int(r["episode_index"])
            info = EpisodeInfo(ep, int(r["length"]), [str(t) for t in r.get("tasks", [])],
                               data_t.format(episode_chunk=ep // chunks, episode_index=ep), row=dict(r))
            for key in self.cameras:
                if self.features[key]["dtype"] == "video" and video_t:
                    path = video_t.format(episode_chunk=ep // chunks, video_key=key, episode_index=ep)
                    info.videos[key] = (path, 0.0, info.length / self.fps)
            out.append(info)
        return out

    def _episodes_v3(self) -> list[EpisodeInfo]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(f"{self.root}/meta/episodes/ has no chunk-*/file-*.parquet; a v3.0 dataset lists "
                               "its episodes there")
        rows = [r for f in files for r in pq.read_table(f).to_pylist()]
        data_t, video_t = str(self.info["data_path"]), self.info.get("video_path")
        out = []
        for r in sorted(rows, key=lambda r: r["episode_index"]):
            try:
                info = EpisodeInfo(int(r["episode_index"]), int(r["length"]), [str(t) for t in r.get("tasks") or []],
                                   data_t.format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]),
                                   row=r)
                for key in self.cameras:
                    if self.features[key]["dtype"] == "video" and video_t:
                        p = f"videos/{key}/"
                        path = video_t.format(video_key=key, chunk_index=r[p + "chunk_index"],
                                              file_index=r[p + "file_index"])
                        info.videos[key] = (path, float(r[p + "from_timestamp"]), float(r[p + "to_timestamp"]))
            except KeyError as e:
                raise DatasetError(f"{self.root}: episode {r.get('episode_index')} has no {e} column in "
                                   "meta/episodes; the dataset is not v3.0 as lerobot writes it") from None
            out.append(info)
        return out

    def guess_mapping(self) -> Mapping:
        base, wrist = guess_views(self.cameras)
        state = "observation.state" if "observation.state" in self.vectors else next(
            (k for k in self.vectors if "state" in k), None)
        action = "action" if "action" in self.vectors else next((k for k in self.vectors if "action" in k), None)
        joints, gripper = guess_dims(self.vectors.get(state, 0) if state else 0)
        return Mapping(base=base, wrist=wrist, state=state, action=action, joints=tuple(joints), gripper=gripper)

    def save_mapping(self, mapping: Mapping) -> None:
        validate_mapping(mapping, self.cameras, self.vectors)
        self.sidecar.save_mapping(mapping)
        self.mapping = mapping
        self.calibration = Calibration.load(mapping.calibration) if mapping.calibration else None

    def names(self, key: str | None) -> list[str]:
        if key is None:
            return []
        f = self.features.get(key, {})
        names = f.get("names")
        if isinstance(names, dict):  # {"motors": [...]} in some datasets
            names = next(iter(names.values()), None)
        n = int((f.get("shape") or [0])[0])
        return [str(x) for x in names] if isinstance(names, list) and len(names) == n else [f"{key}[{i}]" for i in range(n)]

    # --- rows -------------------------------------------------------------------------------------------
    def table(self, rel: str) -> pa.Table:
        """A data parquet (a small LRU keeps the last ones)."""
        with self._lock:
            t = self._tables.get(rel)
            if t is None:
                path = self.root / rel
                if not path.exists():
                    raise DatasetError(f"data file {path} is missing; the dataset is incomplete (copy or "
                                       "download it again)")
                t = self._tables[rel] = pq.read_table(path)
                while len(self._tables) > 2:
                    self._tables.popitem(last=False)
            else:
                self._tables.move_to_end(rel)
            return t

    def rows(self, info: EpisodeInfo) -> pa.Table:
        """The episode's frames, ordered by frame_index; DatasetError when their count is not its length."""
        t = self.table(info.data_file)
        if "episode_index" in t.column_names:
            t = t.filter(pc.equal(t["episode_index"], info.index))
        if "frame_index" in t.column_names:
            t = t.sort_by("frame_index")
        if t.num_rows != info.length:
            raise DatasetError(f"episode {info.index}: {t.num_rows} frames in {info.data_file} but its metadata "
                               f"says {info.length}; the dataset is inconsistent (rewrite it with lerobot)")
        return t

    def episode_info(self, index: int) -> EpisodeInfo:
        for e in self.episodes:
            if e.index == index:
                return e
        raise DatasetError(f"no episode {index} in {self.root} (it has {len(self.episodes)}: "
                           f"{self.episodes[0].index if self.episodes else '-'}..)")

    def episode(self, index: int) -> LeRobotEpisode:
        return LeRobotEpisode(self, self.episode_info(index))

    @property
    def name(self) -> str:
        return self.root.name


def column_array(t: pa.Table, key: str) -> np.ndarray:
    """A fixed-size-list / list / scalar column as an N x D (or N) numpy array."""
    col = t[key].combine_chunks()
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(col), -1) if len(col) else flat.reshape(0, 0)
    return col.to_numpy(zero_copy_only=False)


class LeRobotEpisode(EpisodeSource):
    """One episode of a LeRobot dataset as an episode source (see source.py)."""

    def __init__(self, folder: LeRobotFolder, info: EpisodeInfo) -> None:
        self.folder, self.info = folder, info
        m = folder.mapping
        self.rows = folder.rows(info)
        ts = column_array(self.rows, "timestamp").astype(np.float64) if "timestamp" in self.rows.column_names \
            else np.arange(info.length) / folder.fps
        state = column_array(self.rows, m.state) if m.state else None
        action = column_array(self.rows, m.action) if m.action else None
        meta = {"name": f"{folder.name} #{info.index}", "instruction": info.task, "tasks": info.tasks,
                "episode_index": info.index, "source": str(folder.root), "format": f"lerobot {folder.version}",
                "fps": folder.fps, "mapping": m.to_json()}
        super().__init__(folder.root, meta, ts - (ts[0] if len(ts) else 0.0), state, action, folder.names(m.state))
        self._ts = ts
        self._videos: dict[View, VideoFile] = {}
        self._keys: dict[View, str] = {v: k for v, k in zip(VIEWS, (m.base, m.wrist), strict=True) if k is not None}
        try:
            for view, key in self._keys.items():
                if key in info.videos:
                    self._videos[view] = self._open_video(key)
        except BaseException:
            self.close()
            raise

    def _open_video(self, key: str) -> VideoFile:
        rel, start, end = self.info.videos[key]
        path = self.folder.root / rel
        if not path.exists():
            raise DatasetError(f"video file {path} is missing (camera {key}, episode {self.info.index}); "
                               "the dataset is incomplete: copy or download it again, or map another camera")
        v = VideoFile(path, float(self.folder.features[key].get("info", {}).get("video.fps") or self.folder.fps))
        need = round(start * v.fps) + self.info.length
        have = v.frame_count
        if have and have < need:
            v.close()
            raise DatasetError(f"{path} has {have} frames but episode {self.info.index} needs frames up to {need} "
                               f"({self.info.length} frames from {start:.3f} s): mismatched frame counts; "
                               "re-encode the video or fix the episode metadata")
        return v

    def view_size(self, view: View) -> tuple[int, int] | None:
        key = self._keys.get(view)
        if key is None:
            return None
        shape = self.folder.features[key].get("shape") or []
        names = self.folder.features[key].get("names") or []
        if len(shape) == 3 and names[:1] in (["channels"], ["channel"]):
            return int(shape[1]), int(shape[2])
        return (int(shape[0]), int(shape[1])) if len(shape) == 3 else None

    def image(self, view: View, i: int) -> np.ndarray | None:
        key = self._keys.get(view)
        if key is None:
            return None
        if view in self._videos:
            return self._videos[view].frame_at(self.info.videos[key][1] + float(self._ts[i]))
        cell = self.rows[key][i].as_py()
        data = cell.get("bytes") if isinstance(cell, dict) else cell
        if not data:
            raise DatasetError(f"episode {self.info.index} frame {i}: image {key} has no bytes (path-only "
                               "images are not supported; re-save the dataset with embedded images)")
        return fg.decode_image_bytes(data)

    def _frame(self, i: int, want: set[str]) -> EpisodeFrame:
        views: dict[View, RecordedView] = {}
        cal = self.folder.calibration
        for view in VIEWS:
            rv = RecordedView()
            if "rgb" in want:
                rv.rgb = self.image(view, i)
            if "calibration" in want and cal is not None:
                rv.K = cal.K.get(view)
                rv.T_world_cam = cal.pose(view, self.info.index, i)
            views[view] = rv
        return EpisodeFrame(index=i, stamp=float(self.stamps[i]), base=views["base"], wrist=views["wrist"])

    def close(self) -> None:
        for v in self._videos.values():
            v.close()
        self._videos = {}
