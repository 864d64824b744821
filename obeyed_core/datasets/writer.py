"""Write the fine-tuning copy of a dataset: a NEW LeRobot dataset whose camera streams are the grounded views.

views="grounded": the mapped base / wrist camera keys keep their names and carry the grounded images (a
training config made for the raw dataset trains on grounded views unchanged); views="both": the raw
streams stay under their keys and the grounded ones are added as `<key>_grounded`. Unmapped cameras are
carried over (decoded and re-encoded). Every other column (state, action, extra features, indices,
timestamps) and the tasks are kept as they are; statistics are recomputed the way lerobot computes them
(per episode; v3.0 also aggregated into meta/stats.json). The format is the input's (fmt="same") or
"v2.1" (what openpi's lerobot reads) or "v3.0". v3.0 output packs every episode into one data file and
one video file per camera. Everything is written to `<out>.tmp` and renamed to `out` at the end, so a
failure never leaves half a dataset; the input is only read. `meta/obeyed_grounding.json` records which
backends made the grounded views (lerobot never reads it).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from obeyed_core.datasets.catalog import LeRobotDataset, McapDataset
from obeyed_core.datasets.lerobot import INDEX_COLUMNS, EpisodeInfo, column_array
from obeyed_core.datasets.source import DatasetError
from obeyed_core.export.lerobot import _commit
from obeyed_core.export.lerobot_stats import (
    auto_downsample_height_width,
    feature_stats,
    image_stats,
    sample_indices,
)
from obeyed_core.export.lerobot_video import VideoWriter, pick_encoder, video_info
from obeyed_core.record import EpisodeReader
from obeyed_core.types import VIEWS, View

V21_DATA = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
V30_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V30_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
CHUNKS_SIZE = 1000
PROVENANCE = "meta/obeyed_grounding.json"


def video_path(key: str, episode: int, v3: bool) -> str:
    """Where stream `key` holds `episode`'s frames, relative to the dataset root: v2.1 one file per episode
    in the episode's chunk (episode // CHUNKS_SIZE), v3.0 one file shared by every episode."""
    if v3:
        return V30_VIDEO.format(video_key=key, chunk_index=0, file_index=0)
    return V21_VIDEO.format(episode_chunk=episode // CHUNKS_SIZE, video_key=key, episode_index=episode)


def check_output(src: Path, out: Path, overwrite: bool) -> None:
    s, o = src.resolve(), out.resolve()
    if o == s or s in o.parents or o in s.parents:
        raise DatasetError(f"the output {out} must lie outside the input {src} (and not contain it)")
    if out.exists() and not overwrite and (out.is_file() or any(out.iterdir())):
        raise DatasetError(f"{out} exists and is not empty; pass --overwrite to replace it")


def _prepare_tmp(out: Path) -> Path:
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():  # a previous write that died before its rename: ours by name, never finished
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    tmp.mkdir(parents=True)
    return tmp


def _plan_streams(ds: LeRobotDataset, views: str) -> dict[str, tuple[str, View | None]]:
    """Output video key -> (source: "grounded" | "raw", view or the input key's view)."""
    m, folder = ds.mapping, ds.folder
    role: dict[str, View] = {k: v for v, k in zip(VIEWS, (m.base, m.wrist), strict=True) if k is not None}
    streams: dict[str, tuple[str, View | None]] = {}
    for key in folder.cameras:
        if folder.features[key]["dtype"] != "video":
            if key in role:
                raise DatasetError(f"camera {key} is stored as images in the parquet, not as a video; the grounded "
                                   "writer writes video streams only (re-save the dataset with videos)")
            continue
        if key in role and views == "grounded":
            streams[key] = ("grounded", role[key])
        else:
            streams[key] = ("raw", role.get(key))
            if key in role:
                streams[f"{key}_grounded"] = ("grounded", role[key])
    if views not in ("grounded", "both"):
        raise DatasetError(f"views must be grounded or both, not {views!r}")
    return streams


def _numeric_stats(t: pa.Table, features: dict[str, Any]) -> dict[str, dict[str, np.ndarray]]:
    stats = {}
    for name, f in features.items():
        if f.get("dtype") in ("video", "image", "string") or name not in t.column_names:
            continue
        arr = column_array(t, name).astype(np.float64)
        stats[name] = feature_stats(arr, axis=0, keepdims=arr.ndim == 1)
    return stats


def _aggregate(per_episode: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, Any]]:
    """lerobot's aggregate_stats: min of mins, max of maxes, count-weighted mean, pooled variance."""
    out: dict[str, dict[str, Any]] = {}
    for key in per_episode[0]:
        sts = [s[key] for s in per_episode if key in s]
        counts = np.array([float(np.asarray(s["count"]).ravel()[0]) for s in sts])
        w = counts / counts.sum()
        means = np.stack([np.asarray(s["mean"], np.float64) for s in sts])
        wshape = (-1,) + (1,) * (means.ndim - 1)
        mean = (means * w.reshape(wshape)).sum(0)
        var = ((np.stack([np.asarray(s["std"], np.float64) ** 2 for s in sts]) + (means - mean) ** 2)
               * w.reshape(wshape)).sum(0)
        out[key] = {"min": np.min(np.stack([s["min"] for s in sts]), 0).tolist(),
                    "max": np.max(np.stack([s["max"] for s in sts]), 0).tolist(),
                    "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    return out


def _ser(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {f: {k: np.asarray(v).tolist() for k, v in st.items()} for f, st in stats.items()}


def _jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows), encoding="utf-8")


def _tasks_parquet(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes lerobot's tasks frame: the task strings are its index "task"."""
    pandas_meta = {"index_columns": ["task"], "column_indexes": [], "columns": [
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
         "metadata": None}], "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
    schema = pa.schema([pa.field("task_index", pa.int64()), pa.field("task", pa.string())],
                       metadata={"pandas": json.dumps(pandas_meta)})
    pq.write_table(pa.table({"task_index": list(range(len(tasks))), "task": tasks}, schema=schema), path)


def write_grounded_dataset(ds: LeRobotDataset | McapDataset, grounded: dict[int, Path], out: Path, *,
                           fmt: str = "same", views: str = "grounded", overwrite: bool = False,
                           video_codec: str = "auto", progress: bool = True,
                           provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """See the module docstring; returns a summary dict (format, episodes, frames, video_keys, encoder)."""
    if not isinstance(ds, LeRobotDataset):
        raise DatasetError(f"{ds.name} is an MCAP recording (no actions): it grounds into recorded episodes, not "
                           "into a LeRobot dataset; export those with `obeyed export ...`")
    folder = ds.folder
    version = folder.version if fmt == "same" else fmt
    version = "v2.1" if version == "v2.0" else version
    if version not in ("v2.1", "v3.0"):
        raise DatasetError(f"--format {fmt}: choose same, v2.1 or v3.0")
    check_output(folder.root, out, overwrite)
    streams = _plan_streams(ds, views)
    encoder = pick_encoder(video_codec)
    os.environ.setdefault("SVT_LOG", "1")
    fps = int(round(folder.fps))
    tmp = _prepare_tmp(out)
    try:
        summary = _write(ds, grounded, tmp, version, streams, encoder, fps, progress)
        prov = {"writer": "obeyed-studio dataset ground", "source": str(folder.root),
                "source_format": folder.version, "views": views, "streams": {k: s for k, (s, _) in streams.items()},
                "mapping": ds.mapping.to_json(), "encoder": encoder, **(provenance or {})}
        (tmp / PROVENANCE).write_text(json.dumps(prov, indent=2), encoding="utf-8")
        _commit(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {**summary, "format": version, "out": str(out), "video_keys": list(streams), "encoder": encoder}


def _write(ds: LeRobotDataset, grounded: dict[int, Path], tmp: Path, version: str,
           streams: dict[str, tuple[str, View | None]], encoder: str, fps: int, progress: bool) -> dict[str, Any]:
    folder = ds.folder
    v3 = version == "v3.0"
    tasks: list[str] = list(dict.fromkeys(folder.tasks[i] for i in sorted(folder.tasks)))
    ep_rows: list[dict[str, Any]] = []
    ep_stats: list[dict[str, dict[str, np.ndarray]]] = []
    tables: list[pa.Table] = []
    videos = _Videos(tmp, encoder, fps, v3)
    frames_so_far = 0
    total = sum(e.length for e in folder.episodes)
    try:
        with tqdm(total=total, unit="frame", desc="write dataset", disable=not progress) as bar:
            for info in folder.episodes:
                if info.index not in grounded:
                    raise DatasetError(f"episode {info.index} has no grounded episode")
                t, st = _write_episode(ds, info, grounded[info.index], streams, videos, bar)
                if v3:
                    tables.append(t)
                ep_stats.append(st)
                ep_rows.append(_episode_row(info, frames_so_far, streams, fps, v3))
                frames_so_far += info.length
        videos.close_all()
    finally:
        videos.abandon()
    first = folder.episodes[0].index
    infos = {k: video_info(tmp / video_path(k, first, v3)) for k in streams}
    features = _features(folder.features, streams, videos.shapes, infos)
    _write_meta(ds, tmp, version, features, tasks, ep_rows, ep_stats, tables, frames_so_far, fps, len(streams))
    return {"episodes": len(ep_rows), "frames": frames_so_far, "tasks": len(tasks)}


@dataclass
class _Videos:
    """Run state of the video streams: the open writers and the frame shape each key has (one LeRobot
    dataset has one shape per key). v2.1 has one video file per episode, v3.0 one per key."""

    tmp: Path
    encoder: str
    fps: int
    v3: bool
    writers: dict[str, VideoWriter] = field(default_factory=dict)
    shapes: dict[str, tuple[int, int, int]] = field(default_factory=dict)

    def add(self, key: str, img: np.ndarray, episode: int, i: int) -> None:
        """Frame `i` of `episode` for stream `key`; opens its video file on the first frame."""
        if key not in self.shapes:
            self.shapes[key] = tuple(int(s) for s in img.shape)  # type: ignore[assignment]
        elif tuple(img.shape) != self.shapes[key]:
            raise DatasetError(f"episode {episode} frame {i}: {key} is {img.shape}, earlier "
                               f"frames {self.shapes[key]} (one LeRobot dataset has one shape per key)")
        if key not in self.writers:
            self.writers[key] = VideoWriter(self.tmp / video_path(key, episode, self.v3), self.encoder, self.fps,
                                            img.shape[0], img.shape[1])
        self.writers[key].add(img)

    def close_all(self) -> None:
        """Close and forget every open video writer."""
        while self.writers:
            self.writers.popitem()[1].close()

    def abandon(self) -> None:
        """Close what is still open, ignoring errors: only after a failure, whose output is removed anyway."""
        for w in self.writers.values():
            with contextlib.suppress(Exception):
                w.close()


def _write_episode(ds: LeRobotDataset, info: EpisodeInfo, grounded: Path, streams: dict[str, tuple[str, View | None]],
                   videos: _Videos, bar: tqdm) -> tuple[pa.Table, dict[str, dict[str, np.ndarray]]]:
    """One episode's frames into the videos (v2.1: also its data file, its videos closed); returns its
    table and its statistics (images sampled as lerobot samples them)."""
    t = ds.folder.rows(info)
    n = info.length
    picks: dict[str, list[np.ndarray]] = {k: [] for k in streams}
    wanted = set(sample_indices(n))
    for i, images in enumerate(_iter_images(ds, info.index, grounded, streams, n)):
        for key, img in images.items():
            videos.add(key, img, info.index, i)
            if i in wanted:
                picks[key].append(auto_downsample_height_width(np.transpose(img, (2, 0, 1))))
        bar.update(1)
    if not videos.v3:
        videos.close_all()
        rel = V21_DATA.format(episode_chunk=info.index // CHUNKS_SIZE, episode_index=info.index)
        (videos.tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(t, videos.tmp / rel)
    st = _numeric_stats(t, ds.folder.features)
    for key in streams:
        st[key] = image_stats(np.stack(picks[key]))
    return t, st


def _episode_row(info: EpisodeInfo, start: int, streams: dict[str, tuple[str, View | None]], fps: int,
                 v3: bool) -> dict[str, Any]:
    """The episode's row of meta/episodes; v3.0 adds where its frames lie in the shared data and video files."""
    n = info.length
    row: dict[str, Any] = {"episode_index": info.index, "tasks": info.tasks, "length": n}
    if v3:
        row.update({"data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": start,
                    "dataset_to_index": start + n})
        for key in streams:
            row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                        f"videos/{key}/from_timestamp": start / fps,
                        f"videos/{key}/to_timestamp": (start + n) / fps})
    return row


def _iter_images(ds: LeRobotDataset, index: int, grounded: Path, streams: dict[str, tuple[str, View | None]], n: int):  # noqa: ANN202
    from obeyed_core.datasets.video import VideoFile

    raw = [k for k, (s, _) in streams.items() if s == "raw"]
    info = ds.folder.episode_info(index)
    rows = ds.folder.rows(info)
    ts = column_array(rows, "timestamp").astype(np.float64) if "timestamp" in rows.column_names else \
        np.arange(n) / ds.folder.fps
    vids: dict[str, VideoFile] = {}
    try:
        for k in raw:
            rel, _, _ = info.videos[k]
            if not (ds.folder.root / rel).exists():
                raise DatasetError(f"video file {ds.folder.root / rel} is missing (camera {k}, episode {index})")
            vids[k] = VideoFile(ds.folder.root / rel, ds.folder.fps)
        with EpisodeReader(grounded) as g:
            if len(g) != n:
                raise DatasetError(f"grounded episode {grounded.name} has {len(g)} frames, the dataset episode "
                                   f"{n}: mismatched frame counts; remove it and rerun to ground it again")
            for i in range(n):
                fr = g.frame(i, include=("grounded",))
                out: dict[str, np.ndarray] = {}
                for key, (kind, view) in streams.items():
                    if kind == "grounded":
                        assert view is not None  # _plan_streams gives every grounded stream its view
                        img = fr.view(view).grounded
                        if img is None:
                            raise DatasetError(f"{grounded.name} frame {i} has no grounded {view} view")
                        out[key] = img
                    else:
                        out[key] = vids[key].frame_at(info.videos[key][1] + float(ts[i]))
                yield out
    finally:
        for v in vids.values():
            v.close()


def _features(src: dict[str, Any], streams: dict[str, tuple[str, View | None]], shapes: dict[str, tuple[int, int, int]],
              infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The input's features in order, video features rewritten, `<key>_grounded` after their raw key."""
    feats: dict[str, Any] = {}
    video = {k: {"dtype": "video", "shape": list(shapes[k]), "names": ["height", "width", "channels"], "info": infos[k]}
             for k in streams}
    for name, f in src.items():
        if name in INDEX_COLUMNS:
            continue
        if f.get("dtype") == "video":
            if name in video:
                feats[name] = video[name]
            if f"{name}_grounded" in video:
                feats[f"{name}_grounded"] = video[f"{name}_grounded"]
        else:
            feats[name] = f
    for name in INDEX_COLUMNS:
        if name in src:
            feats[name] = src[name]
    return feats


def _write_meta(ds: LeRobotDataset, tmp: Path, version: str, features: dict[str, Any], tasks: list[str],
                ep_rows: list[dict[str, Any]], ep_stats: list[dict[str, dict[str, np.ndarray]]],
                tables: list[pa.Table], frames: int, fps: int, n_streams: int) -> None:
    src = ds.folder.info
    n = len(ep_rows)
    base = {"codebase_version": version, "robot_type": src.get("robot_type"), "total_episodes": n,
            "total_frames": frames, "total_tasks": len(tasks)}
    meta = tmp / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    if version == "v2.1":
        # chunk folders chunk-000 .. the last episode's, however the source numbered its episodes
        chunks = max(r["episode_index"] for r in ep_rows) // CHUNKS_SIZE + 1
        info = {**base, "total_videos": n * n_streams, "total_chunks": chunks,
                "chunks_size": CHUNKS_SIZE, "fps": fps, "splits": {"train": f"0:{n}"}, "data_path": V21_DATA,
                "video_path": V21_VIDEO, "features": features}
        _jsonl(meta / "tasks.jsonl", [{"task_index": i, "task": t} for i, t in enumerate(tasks)])
        _jsonl(meta / "episodes.jsonl", ep_rows)
        _jsonl(meta / "episodes_stats.jsonl", [{"episode_index": r["episode_index"], "stats": _ser(s)}
                                               for r, s in zip(ep_rows, ep_stats, strict=True)])
    else:
        info = {**base, "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
                "fps": fps, "splits": {"train": f"0:{n}"}, "data_path": V30_DATA, "video_path": V30_VIDEO,
                "features": features}
        (tmp / "data/chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables, promote_options="none"), tmp / V30_DATA.format(chunk_index=0,
                                                                                               file_index=0))
        _tasks_parquet(meta / "tasks.parquet", tasks)
        rows = []
        for r, s in zip(ep_rows, ep_stats, strict=True):
            row = dict(r)
            for feat, st in _ser(s).items():
                for k, v in st.items():
                    row[f"stats/{feat}/{k}"] = np.asarray(v, np.float64).ravel().tolist() if k != "count" else \
                        [int(np.asarray(v).ravel()[0])]
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            rows.append(row)
        (meta / "episodes/chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows), meta / "episodes/chunk-000/file-000.parquet")
        (meta / "stats.json").write_text(json.dumps(_aggregate(ep_stats), indent=4), encoding="utf-8")
    (meta / "info.json").write_text(json.dumps(info, indent=4, ensure_ascii=False), encoding="utf-8")
