"""LeRobot datasets written the way lerobot writes them (pyarrow + PyAV, v2.1 and v3.0), for the readers.

Frame i of episode e shows a frame code: the left half has red = 20 + 9 * i, green = 40 * e + 20 (so a
decoded frame tells which frame and episode it is, to within video compression), the right half is the
camera's own grey. State = [0.1 * i + e, ...] (7-d: 6 joints + gripper), action = state + 0.5.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

H, W, FPS = 48, 64, 10
CAMERAS = ("observation.images.front", "observation.images.wrist")
CAMERA_GREY = {"observation.images.front": 90, "observation.images.wrist": 170}


def frame_image(camera: str, e: int, i: int) -> np.ndarray:
    img = np.full((H, W, 3), CAMERA_GREY[camera], np.uint8)
    img[:, : W // 2] = ((20 + 9 * i) % 256, (40 * e + 20) % 256, 60)
    return img


def frame_code(img: np.ndarray) -> tuple[int, int]:
    """(frame, episode) back from a decoded frame."""
    r, g = img[8:-8, 4 : W // 2 - 4, 0].mean(), img[8:-8, 4 : W // 2 - 4, 1].mean()
    return round((r - 20) / 9), round((g - 20) / 40)


def state_row(e: int, i: int) -> list[float]:
    return [0.1 * i + e + 0.01 * d for d in range(6)] + [float(i >= 3)]


def _encode(path: Path, frames: list[np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264", rate=FPS, options={"g": "2", "crf": "18"})
        s.pix_fmt, s.width, s.height = "yuv420p", W, H
        s.codec_context.time_base = Fraction(1, FPS)
        for k, img in enumerate(frames):
            f = av.VideoFrame.from_ndarray(img, format="rgb24")
            f.pts, f.time_base = k, Fraction(1, FPS)
            for p in s.encode(f):
                out.mux(p)
        for p in s.encode():
            out.mux(p)


def _features() -> dict[str, Any]:
    names = [f"j{d}" for d in range(6)] + ["gripper"]
    feats: dict[str, Any] = {
        "observation.state": {"dtype": "float32", "shape": [7], "names": names},
        "action": {"dtype": "float32", "shape": [7], "names": names},
        "observation.extra": {"dtype": "float32", "shape": [2], "names": ["a", "b"]},
    }
    for cam in CAMERAS:
        feats[cam] = {"dtype": "video", "shape": [H, W, 3], "names": ["height", "width", "channels"],
                      "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                               "video.height": H, "video.width": W, "video.is_depth_map": False,
                               "video.channels": 3, "has_audio": False}}
    for name, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                     ("index", "int64"), ("task_index", "int64")):
        feats[name] = {"dtype": dt, "shape": [1], "names": None}
    return feats


def _table(e: int, n: int, first: int, task_index: int) -> pa.Table:
    vec = lambda rows, d: pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(rows, np.float32).ravel()), d)  # noqa: E731
    st = [state_row(e, i) for i in range(n)]
    return pa.table({
        "observation.state": vec(st, 7), "action": vec([[v + 0.5 for v in r] for r in st], 7),
        "observation.extra": vec([[e, i] for i in range(n)], 2),
        "timestamp": pa.array(np.arange(n) / FPS, pa.float32()), "frame_index": pa.array(np.arange(n), pa.int64()),
        "episode_index": pa.array(np.full(n, e), pa.int64()), "index": pa.array(first + np.arange(n), pa.int64()),
        "task_index": pa.array(np.full(n, task_index), pa.int64()),
    })  # fmt: skip


def write_v21(root: Path, episodes: list[tuple[int, str]], first: int = 0) -> Path:
    """Episode indices start at `first`; episode e lies in chunk e // 1000 (lerobot's chunks_size)."""
    tasks = list(dict.fromkeys(t for _, t in episodes))
    index = 0
    indices = range(first, first + len(episodes))
    for e, (n, task) in zip(indices, episodes, strict=True):
        path = root / f"data/chunk-{e // 1000:03d}/episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_table(e, n, index, tasks.index(task)), path)
        for cam in CAMERAS:
            _encode(root / f"videos/chunk-{e // 1000:03d}/{cam}/episode_{e:06d}.mp4",
                    [frame_image(cam, e, i) for i in range(n)])
        index += n
    info = {"codebase_version": "v2.1", "robot_type": "test_arm", "total_episodes": len(episodes),
            "total_frames": index, "total_tasks": len(tasks), "total_videos": 2 * len(episodes),
            "total_chunks": indices[-1] // 1000 + 1, "chunks_size": 1000, "fps": FPS, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "features": _features()}
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n"
                                                   for i, t in enumerate(tasks)))
    (root / "meta/episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": e, "tasks": [t], "length": n}) + "\n"
        for e, (n, t) in zip(indices, episodes, strict=True)))
    return root


def write_v30(root: Path, episodes: list[tuple[int, str]]) -> Path:
    """Every episode in one data file and one video file per camera, as lerobot >= 0.4 packs small datasets."""
    tasks = list(dict.fromkeys(t for _, t in episodes))
    tables, rows, index = [], [], 0
    for e, (n, task) in enumerate(episodes):
        tables.append(_table(e, n, index, tasks.index(task)))
        row: dict[str, Any] = {"episode_index": e, "tasks": [task], "length": n, "data/chunk_index": 0,
                               "data/file_index": 0, "dataset_from_index": index, "dataset_to_index": index + n}
        for cam in CAMERAS:
            row.update({f"videos/{cam}/chunk_index": 0, f"videos/{cam}/file_index": 0,
                        f"videos/{cam}/from_timestamp": index / FPS, f"videos/{cam}/to_timestamp": (index + n) / FPS})
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        rows.append(row)
        index += n
    (root / "data/chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.concat_tables(tables), root / "data/chunk-000/file-000.parquet")
    for cam in CAMERAS:
        _encode(root / f"videos/{cam}/chunk-000/file-000.mp4",
                [frame_image(cam, e, i) for e, (n, _) in enumerate(episodes) for i in range(n)])
    (root / "meta/episodes/chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks}),
                   root / "meta/tasks.parquet")
    info = {"codebase_version": "v3.0", "robot_type": "test_arm", "total_episodes": len(episodes),
            "total_frames": index, "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": FPS, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "features": _features()}
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return root


EPISODES = [(6, "pick up the red cube"), (4, "put the cube in the bowl"), (5, "pick up the red cube")]


@pytest.fixture
def make_dataset(tmp_path: Path) -> Callable[..., Path]:
    def make(version: str, episodes: list[tuple[int, str]] = EPISODES, name: str | None = None,
             first: int = 0) -> Path:
        """`first`: the first episode's index (v2.1 only; >= 1000 puts it in chunk-001)."""
        root = tmp_path / (name or f"ds_{version}")
        if version == "v2.1":
            return write_v21(root, episodes, first)
        assert first == 0, "the v3.0 builder numbers episodes from 0"
        return write_v30(root, episodes)

    return make
