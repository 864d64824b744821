"""Recorded episodes -> a LeRobot dataset in format v2.1, the format openpi fine-tunes from (docs/platform-notes.md, openpi wire protocol; LeRobot v2.1).

The files are the ones lerobot 0.3.x writes (docs/platform-notes.md, LeRobot v2.1), so `LeRobotDataset(repo_id, root=out)` and
openpi's data loader read the export as they read a dataset lerobot made itself:

  meta/info.json               codebase_version "v2.1", totals, chunks_size 1000, fps, splits, path
                               templates, features (dtype / shape / names; videos add `info`)
  meta/tasks.jsonl             {"task_index", "task"}: one row per distinct instruction
  meta/episodes.jsonl          {"episode_index", "tasks": [...], "length"}
  meta/episodes_stats.jsonl    {"episode_index", "stats": {feature: {min, max, mean, std, count}}}
  data/chunk-000/episode_000000.parquet      state / action (fixed-size float32 lists) + 5 index columns
  videos/chunk-000/<key>/episode_000000.mp4  one per image key per episode (AV1 yuv420p, as lerobot)

Mirrored details that readers check: timestamps are frame_index / fps exactly (lerobot's
check_timestamps_sync, tolerance 1e-4 s), video frame i has pts i / fps, stats are lerobot's
compute_episode_stats (images sampled with its sample_indices, strided down to ~150 px, per channel, scaled
to 0-1, shape [3][1][1]; `count` shape [1]), the parquet schema carries the `huggingface` features metadata
that `datasets.Dataset.to_parquet` writes. Besides lerobot's files, `meta/obeyed_export.json` records where
each episode came from and which grounding backend made its images (the sim oracle is named as such);
lerobot never reads it.

What goes in: state = the recorded q (6 joint angles + binary gripper), action = the recorded 7-d target,
task = the instruction. Only finished recordings: crashed `.part` files are skipped with a warning (run
`obeyed episodes check --recover` first; recovered files are finished files and are exported, flagged
in the report). Trailing steps without an action (a final observation) are dropped; an episode with an
action missing mid-way is skipped.

Why one module of ~500 lines: it is one file format's writer (plan each episode, write its parquet and
videos, then the meta files) and the path templates, feature names and report are shared by all three
steps; lerobot's statistics and video files, which the dataset writer also uses, are modules of their own.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from obeyed_core.export.lerobot_stats import (
    auto_downsample_height_width,
    feature_stats,
    image_stats,
    sample_indices,
    serialize_stats,
)
from obeyed_core.export.lerobot_video import VideoWriter, pick_encoder, video_info
from obeyed_core.record import EpisodeReader, list_episodes
from obeyed_core.record import foxglove as fg
from obeyed_core.types import View

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v2.1"
CHUNKS_SIZE = 1000  # lerobot DEFAULT_CHUNK_SIZE: episodes per chunk folder
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
INFO_PATH = "meta/info.json"
TASKS_PATH = "meta/tasks.jsonl"
EPISODES_PATH = "meta/episodes.jsonl"
EPISODES_STATS_PATH = "meta/episodes_stats.jsonl"
PROVENANCE_PATH = "meta/obeyed_export.json"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
STATE_DIM = 7
#: lerobot's DEFAULT_FEATURES, in its order: appended after the dataset's own features.
INDEX_FEATURES: tuple[tuple[str, str], ...] = (
    ("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"),
    ("task_index", "int64"),
)  # fmt: skip
Views = Literal["grounded", "raw", "both"]
#: Image key -> (camera, recorded layer). Grounded views keep the short names the policy is trained on.
GROUNDED_KEYS: dict[str, tuple[View, str]] = {
    "observation.images.base": ("base", "grounded"),
    "observation.images.wrist": ("wrist", "grounded"),
}
RAW_KEYS: dict[str, tuple[View, str]] = {
    "observation.images.base_rgb": ("base", "rgb"),
    "observation.images.wrist_rgb": ("wrist", "rgb"),
}



def image_keys(views: Views) -> dict[str, tuple[View, str]]:
    """The video keys an export with `views` has, in feature order."""
    if views == "grounded":
        return dict(GROUNDED_KEYS)
    if views == "raw":
        return dict(RAW_KEYS)
    if views == "both":
        return {**GROUNDED_KEYS, **RAW_KEYS}
    raise ValueError(f"views must be grounded, raw or both, not {views!r}")


# --- report -------------------------------------------------------------------------------------------------
@dataclass
class SkippedEpisode:
    """An input the export left out, and why."""

    path: Path
    reason: str


@dataclass
class ExportedEpisode:
    episode_index: int
    source: Path
    frames: int
    task: str
    recovered: bool = False
    dropped_trailing: int = 0  # final steps without an action
    grounding: str = ""  # the vlm label of the grounded views ("sim oracle", ...), "" for raw-only


@dataclass
class LerobotReport:
    """What `export_lerobot` wrote."""

    out: Path
    repo_id: str
    episodes: list[ExportedEpisode]
    skipped: list[SkippedEpisode]
    tasks: list[str]
    video_keys: list[str]
    encoder: str  # PyAV encoder used, e.g. "libsvtav1"
    codec: str  # codec name as readers report it (info.json video.codec), e.g. "av1"
    fps: int
    seconds: float
    warnings: list[str] = field(default_factory=list)

    @property
    def total_frames(self) -> int:
        return sum(e.frames for e in self.episodes)

    @property
    def recovered(self) -> list[Path]:
        return [e.source for e in self.episodes if e.recovered]

    def text(self) -> str:
        lines = [
            f"LeRobot v2.1 dataset at {self.out}: {len(self.episodes)} episodes, {self.total_frames} frames, "
            f"{len(self.tasks)} tasks, videos {', '.join(self.video_keys)} ({self.codec} via {self.encoder}, "
            f"{self.fps} fps), {self.seconds:.1f} s",
        ]
        labels = sorted({e.grounding for e in self.episodes if e.grounding})
        if labels:
            lines.append(f"  grounded views made with: {', '.join(labels)}")
        lines += [f"  included recovered episode {p}" for p in self.recovered]
        lines += [f"  skipped {s.path}: {s.reason}" for s in self.skipped]
        lines += [f"  warning: {w}" for w in self.warnings]
        lines.append(f'  load: LeRobotDataset(repo_id="{self.repo_id}", root="{self.out}")')
        return "\n".join(lines)


# --- planning: which episodes, which frames -----------------------------------------------------------------
@dataclass
class _Plan:
    source: Path
    frames: int  # steps exported (trailing action-less steps dropped)
    task: str
    state: np.ndarray  # frames x 7 float32
    action: np.ndarray  # frames x 7 float32
    recovered: bool
    dropped_trailing: int
    shapes: dict[str, tuple[int, int, int]]  # image key -> H x W x 3
    grounding: str
    period_s: float  # median recorded step period


def _plan_episode(path: Path, keys: dict[str, tuple[View, str]]) -> _Plan | SkippedEpisode:
    try:
        ep = EpisodeReader(path)
    except Exception as e:  # a file that does not open is a skip, never an export failure
        return SkippedEpisode(path, f"does not open: {e}")
    with ep:
        n_steps = len(ep)
        damaged = ep.verify_chunks()  # a flipped bit: skip it now, not abort the export half-way
        if damaged:
            return SkippedEpisode(path, f"damaged: {'; '.join(damaged)}")
        if ep.status != "ok" or ep.outcome is None:
            return SkippedEpisode(path, "unfinished recording (crashed?); recover it with `obeyed episodes check "
                                        "--recover` and export the recovered file")
        if n_steps == 0:
            return SkippedEpisode(path, "no complete step")
        has_action = np.isin(ep.step_times, ep.log_times("/action"))
        if not has_action.any():
            return SkippedEpisode(path, "no step recorded an action")
        n = int(np.flatnonzero(has_action)[-1]) + 1
        if not has_action[:n].all():
            missing = np.flatnonzero(~has_action[:n]).tolist()
            return SkippedEpisode(path, f"steps {missing[:5]} have no action")
        for key, (view, layer) in keys.items():
            got = np.isin(ep.step_times[:n], ep.log_times(f"/{view}/{layer}"))
            if not got.all():
                hint = "; ground it first with `obeyed ground-episodes`" if layer == "grounded" else ""
                return SkippedEpisode(path, f"{int((~got).sum())} of {n} steps have no {view} {layer} image "
                                            f"(needed for {key}){hint}")
        _, q = ep.joint_series()
        _, actions = ep.action_series()
        if q.shape[1:] != (STATE_DIM,) or actions.shape[1:] != (STATE_DIM,):
            return SkippedEpisode(path, f"state {q.shape[1:]} / action {actions.shape[1:]}, expected ({STATE_DIM},) "
                                        "(6 joints + gripper)")
        state, action = q[:n].astype(np.float32), actions[:n].astype(np.float32)
        if not (np.isfinite(state).all() and np.isfinite(action).all()):
            return SkippedEpisode(path, "non-finite state or action values")
        first = ep.frame(0, include=("instruction", "grounding", *{layer for _, layer in keys.values()}))
        task = (first.instruction or str(ep.meta.get("instruction", ""))).strip()
        if not task:
            return SkippedEpisode(path, "no instruction (the task of a LeRobot episode)")
        shapes: dict[str, tuple[int, int, int]] = {}
        for key, (view, layer) in keys.items():
            img = getattr(first.view(view), layer)
            if img is None or img.ndim != 3 or img.shape[2] != 3:
                return SkippedEpisode(path, f"{key}: not an RGB image")
            shapes[key] = (int(img.shape[0]), int(img.shape[1]), 3)
        grounding = (first.grounding.vlm_label if first.grounding is not None else "") if any(
            layer == "grounded" for _, layer in keys.values()) else ""
        stamps = ep.stamps[:n]
        period = float(np.median(np.diff(stamps))) if n > 1 else 0.0
        recovered = bool(ep.outcome.get("recovered", False)) or "recovery" in ep.metadata
        return _Plan(path, n, task, state, action, recovered, n_steps - n, shapes, grounding, period)


# --- writing -----------------------------------------------------------------------------------------------
def _arrow_schema() -> pa.Schema:
    """Parquet columns in feature order, with the `huggingface` metadata datasets' to_parquet embeds."""
    vec = pa.list_(pa.float32(), STATE_DIM)
    seq = {"feature": {"dtype": "float32", "_type": "Value"}, "length": STATE_DIM, "_type": "Sequence"}
    fields = [pa.field(STATE_KEY, vec), pa.field(ACTION_KEY, vec)]
    hf: dict[str, Any] = {STATE_KEY: seq, ACTION_KEY: seq}
    for name, dtype in INDEX_FEATURES:
        fields.append(pa.field(name, pa.float32() if dtype == "float32" else pa.int64()))
        hf[name] = {"dtype": dtype, "_type": "Value"}
    return pa.schema(fields, metadata={"huggingface": json.dumps({"info": {"features": hf}})})


def _features(keys: dict[str, tuple[View, str]], shapes: dict[str, tuple[int, int, int]],
              infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
    names = list(fg.JOINT_NAMES)
    feats: dict[str, Any] = {
        STATE_KEY: {"dtype": "float32", "shape": [STATE_DIM], "names": names},
        ACTION_KEY: {"dtype": "float32", "shape": [STATE_DIM], "names": names},
    }
    for key in keys:
        feats[key] = {"dtype": "video", "shape": list(shapes[key]), "names": ["height", "width", "channels"],
                      "info": infos[key]}
    for name, dtype in INDEX_FEATURES:
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        for row in rows:
            f.write(json.dumps(row, ensure_ascii=False) + "\n")


def _json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=4, ensure_ascii=False)


def _frames(path: Path, n: int, layers: tuple[str, ...]) -> Iterator[dict[tuple[View, str], np.ndarray]]:
    with EpisodeReader(path) as ep:
        for i in range(n):
            fr = ep.frame(i, include=layers)
            yield {(v, layer): getattr(fr.view(v), layer) for v in ("base", "wrist") for layer in layers}


def _write_episode(root: Path, plan: _Plan, episode_index: int, first_index: int, task_index: int,
                   keys: dict[str, tuple[View, str]], encoder: str, fps: int, bar: tqdm) -> dict[str, Any]:
    """Parquet + one video per key for one episode; returns its stats row (lerobot's compute_episode_stats)."""
    n, chunk = plan.frames, episode_index // CHUNKS_SIZE
    writers = {}
    for key in keys:
        h, w, _ = plan.shapes[key]
        path = root / VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=episode_index)
        writers[key] = VideoWriter(path, encoder, fps, h, w)
    sampled = sample_indices(n)
    picks: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    wanted = set(sampled)
    layers = tuple(sorted({layer for _, layer in keys.values()}))
    try:
        for i, images in enumerate(_frames(plan.source, n, layers)):
            for key, (view, layer) in keys.items():
                img = images[(view, layer)]
                if img is None or tuple(img.shape) != plan.shapes[key]:
                    got = None if img is None else img.shape
                    raise ValueError(f"{plan.source.name} step {i}: {key} is {got}, expected {plan.shapes[key]}")
                writers[key].add(img)
                if i in wanted:
                    picks[key].append(auto_downsample_height_width(np.transpose(img, (2, 0, 1))))
            bar.update(1)
    finally:
        for wr in writers.values():
            wr.close()

    frame_index = np.arange(n, dtype=np.int64)
    columns = {
        STATE_KEY: plan.state, ACTION_KEY: plan.action,
        "timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
        "episode_index": np.full(n, episode_index, np.int64), "index": first_index + frame_index,
        "task_index": np.full(n, task_index, np.int64),
    }  # fmt: skip
    schema = _arrow_schema()  # video features are not parquet columns
    arrays = [
        pa.FixedSizeListArray.from_arrays(pa.array(columns[f.name].reshape(-1), pa.float32()), STATE_DIM)
        if pa.types.is_fixed_size_list(f.type) else pa.array(columns[f.name], f.type)
        for f in schema
    ]
    data_path = root / DATA_PATH.format(episode_chunk=chunk, episode_index=episode_index)
    data_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), data_path)

    stats: dict[str, dict[str, np.ndarray]] = {}
    for name in (STATE_KEY, ACTION_KEY):
        stats[name] = feature_stats(columns[name], axis=0, keepdims=False)
    for key in keys:
        stats[key] = image_stats(np.stack(picks[key]))
    for name, _ in INDEX_FEATURES:
        stats[name] = feature_stats(columns[name], axis=0, keepdims=True)
    return {"episode_index": episode_index, "stats": serialize_stats(stats)}


def _prepare_out(out: Path, overwrite: bool) -> Path:
    if out.exists() and not overwrite and (out.is_file() or any(out.iterdir())):
        raise FileExistsError(f"{out} exists and is not empty; pass overwrite=True (--overwrite) to replace it")
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():  # a previous export that died before its rename: ours by name, never finished
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    tmp.mkdir(parents=True)
    return tmp


def _commit(tmp: Path, out: Path) -> None:
    """Rename the finished folder into place; an old `out` (overwrite) is moved aside first, then removed."""
    old = None
    if out.exists():
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        else:
            old = out.with_name(out.name + ".old")
            if old.exists():
                shutil.rmtree(old) if old.is_dir() else old.unlink()
            os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old) if old.is_dir() else old.unlink()


def export_lerobot(
    episodes_dir: str | Path,
    out: str | Path,
    *,
    views: Views = "grounded",
    fps: int = 10,
    repo_id: str = "local/obeyed",
    robot_type: str = "ur10e",
    video_codec: str = "auto",
    overwrite: bool = False,
    progress: bool = True,
) -> LerobotReport:
    """Export every finished episode in `episodes_dir` to a LeRobot v2.1 dataset folder `out`.

    Args:
        episodes_dir: folder of MCAP episodes (`obeyed sim demo`, `obeyed ground-episodes`, the studio).
        out: the dataset folder; written as "<out>.tmp" and renamed when complete, so a crash never leaves
            a half dataset under `out`.
        views: "grounded" (observation.images.base / .wrist: what the policy sees), "raw" (.base_rgb /
            .wrist_rgb camera colour) or "both".
        fps: the control rate; timestamps are frame_index / fps (the recordings step at 10 Hz).
        repo_id: the id to load it under (`LeRobotDataset(repo_id, root=out)`); shown in the report.
        robot_type: info.json robot_type.
        video_codec: "auto" (AV1 via libsvtav1 like lerobot, else H.264), or an encoder / codec name.
        overwrite: replace a non-empty `out`; without it a non-empty `out` is refused.
        progress: a progress bar over frames and the summary on stderr.
    """
    t0 = time.perf_counter()
    src, out = Path(episodes_dir), Path(out)
    keys = image_keys(views)
    fps = _check_fps(fps)
    if src.resolve() == out.resolve() or out.resolve() in src.resolve().parents:
        raise ValueError(f"the dataset folder {out} must not contain the episodes folder {src}")
    encoder = pick_encoder(video_codec)
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner for every video otherwise
    plans, skipped, warnings = _plan_episodes(src, keys, fps)

    tmp = _prepare_out(out, overwrite)
    try:
        tasks, exported, stats_rows = _write_episodes(tmp, plans, keys, encoder, fps, progress)
        infos = {k: video_info(tmp / VIDEO_PATH.format(episode_chunk=0, video_key=k, episode_index=0)) for k in keys}
        _write_meta(tmp, _info(keys, plans[0].shapes, infos, exported, tasks, fps, robot_type), tasks, exported,
                    stats_rows)
        _write_provenance(tmp, views, keys, encoder, repo_id, exported, skipped)
        _commit(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    codec = str(next(iter(infos.values()))["video.codec"])
    report = LerobotReport(out=out, repo_id=repo_id, episodes=exported, skipped=skipped, tasks=tasks,
                           video_keys=list(keys), encoder=encoder, codec=codec, fps=fps,
                           seconds=time.perf_counter() - t0, warnings=warnings)
    if progress:
        print(report.text(), file=sys.stderr)
    return report


def _write_provenance(tmp: Path, views: Views, keys: dict[str, tuple[View, str]], encoder: str, repo_id: str,
                      exported: list[ExportedEpisode], skipped: list[SkippedEpisode]) -> None:
    """meta/obeyed_export.json: which recording each episode came from, how it was grounded, and what was
    skipped and why; lerobot never reads it, a person auditing the dataset does."""
    _json(tmp / PROVENANCE_PATH, {
        "exporter": "obeyed-studio export lerobot", "views": views, "video_keys": list(keys),
        "encoder": encoder, "repo_id": repo_id,
        "episodes": [{"episode_index": e.episode_index, "source": e.source.name, "frames": e.frames,
                      "recovered": e.recovered, "dropped_trailing_steps": e.dropped_trailing,
                      "grounding": e.grounding} for e in exported],
        "skipped": [{"source": s.path.name, "reason": s.reason} for s in skipped],
    })  # fmt: skip


def _check_fps(fps: float) -> int:
    if int(fps) != fps or fps <= 0:
        raise ValueError(f"fps must be a positive integer, got {fps}")
    return int(fps)


def _plan_episodes(src: Path, keys: dict[str, tuple[View, str]],
                   fps: int) -> tuple[list[_Plan], list[SkippedEpisode], list[str]]:
    """The episodes to export (one image shape per key, as the first's), the skipped ones with the reason
    (each logged and printed), and warnings; ValueError when nothing is left to export."""
    summaries = list_episodes(src)
    if not summaries:
        raise FileNotFoundError(f"no episodes (*.mcap) in {src}")
    plans: list[_Plan] = []
    skipped: list[SkippedEpisode] = []
    for s in summaries:
        p = _plan_episode(s.path, keys)
        if isinstance(p, _Plan):
            plans.append(p)
        else:
            skipped.append(p)
    if plans:
        ref = plans[0].shapes
        for p in plans[1:]:
            if p.shapes != ref:
                skipped.append(SkippedEpisode(p.source, f"image sizes {p.shapes} differ from the first episode's "
                                                        f"{ref} (one LeRobot dataset has one shape per key)"))
        plans = [p for p in plans if p.shapes == ref]
    for sk in skipped:
        log.warning("export lerobot: skipping %s: %s", sk.path, sk.reason)
        print(f"export lerobot: skipped {sk.path.name}: {sk.reason}", file=sys.stderr)
    if not plans:
        raise ValueError(f"nothing to export from {src}: "
                         + "; ".join(f"{s.path.name}: {s.reason}" for s in skipped))
    warnings = [f"{p.source.name} steps every {p.period_s:.3f} s but is exported at {fps} fps"
                for p in plans if p.period_s > 0 and abs(p.period_s * fps - 1.0) > 0.1]
    return plans, skipped, warnings


def _write_episodes(tmp: Path, plans: list[_Plan], keys: dict[str, tuple[View, str]], encoder: str, fps: int,
                    progress: bool) -> tuple[list[str], list[ExportedEpisode], list[dict[str, Any]]]:
    """Each plan's parquet and videos under `tmp`: the tasks in first-seen order, the exported episodes
    and their statistics rows."""
    tasks: list[str] = []
    exported: list[ExportedEpisode] = []
    stats_rows: list[dict[str, Any]] = []
    with tqdm(total=sum(p.frames for p in plans), unit="frame", desc="export lerobot",
              disable=not progress) as bar:
        index = 0
        for ei, p in enumerate(plans):
            if p.task not in tasks:
                tasks.append(p.task)
            stats_rows.append(_write_episode(tmp, p, ei, index, tasks.index(p.task), keys, encoder, fps, bar))
            index += p.frames
            exported.append(ExportedEpisode(ei, p.source, p.frames, p.task, p.recovered, p.dropped_trailing,
                                            p.grounding))
    return tasks, exported, stats_rows


def _info(keys: dict[str, tuple[View, str]], shapes: dict[str, tuple[int, int, int]],
          infos: dict[str, dict[str, Any]], exported: list[ExportedEpisode], tasks: list[str], fps: int,
          robot_type: str) -> dict[str, Any]:
    """meta/info.json as lerobot 0.3 writes it."""
    n_eps = len(exported)
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": n_eps,
        "total_frames": sum(e.frames for e in exported), "total_tasks": len(tasks),
        "total_videos": n_eps * len(keys), "total_chunks": math.ceil(n_eps / CHUNKS_SIZE),
        "chunks_size": CHUNKS_SIZE, "fps": fps, "splits": {"train": f"0:{n_eps}"}, "data_path": DATA_PATH,
        "video_path": VIDEO_PATH, "features": _features(keys, shapes, infos),
    }  # fmt: skip


def _write_meta(tmp: Path, info: dict[str, Any], tasks: list[str], exported: list[ExportedEpisode],
                stats_rows: list[dict[str, Any]]) -> None:
    _json(tmp / INFO_PATH, info)
    _jsonl(tmp / TASKS_PATH, [{"task_index": i, "task": t} for i, t in enumerate(tasks)])
    _jsonl(tmp / EPISODES_PATH, [{"episode_index": e.episode_index, "tasks": [e.task], "length": e.frames}
                                 for e in exported])
    _jsonl(tmp / EPISODES_STATS_PATH, stats_rows)
