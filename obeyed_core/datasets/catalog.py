"""Open any supported data by path, list its episodes, flag them, compute its statistics.

`open_dataset(PATH)`: a folder with meta/info.json is a LeRobot dataset (v2.1 / v3.0); an .mcap file is
one episode recorded by another tool. Both answer `episodes()` (one row per episode: index, frames,
seconds, task, flag, note), `episode(i)` (an episode source), `mapping` / `save_mapping`, `sidecar`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from obeyed_core.datasets.lerobot import LeRobotFolder, column_array
from obeyed_core.datasets.mapping import Mapping, Sidecar
from obeyed_core.datasets.mcap_source import McapRecording
from obeyed_core.datasets.source import DatasetError, EpisodeSource
from obeyed_core.datasets.stats import DatasetStats, StatsConfig, dataset_stats


@dataclass
class EpisodeRow:
    index: int
    name: str
    frames: int
    duration_s: float
    task: str
    flag: str = ""
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class Dataset(Protocol):
    name: str
    kind: str
    mapping: Mapping
    sidecar: Sidecar
    fps: float
    cameras: list[str]

    def episodes(self) -> list[EpisodeRow]: ...
    def episode(self, index: int) -> EpisodeSource: ...
    def save_mapping(self, m: Mapping) -> None: ...
    def motion_rows(self) -> list[tuple[int, str, np.ndarray, float]]: ...


class LeRobotDataset:
    """A LeRobot folder as a Dataset."""

    def __init__(self, path: Path, sidecar: str | Path | None = None) -> None:
        self.folder = LeRobotFolder(path, sidecar=sidecar)
        self.root, self.name, self.fps = self.folder.root, self.folder.name, self.folder.fps
        self.kind = f"lerobot {self.folder.version}"
        self.cameras = self.folder.cameras

    @property
    def mapping(self) -> Mapping:
        return self.folder.mapping

    @property
    def sidecar(self) -> Sidecar:
        return self.folder.sidecar

    def save_mapping(self, m: Mapping) -> None:
        self.folder.save_mapping(m)

    def episodes(self) -> list[EpisodeRow]:
        return [EpisodeRow(e.index, f"{self.name} #{e.index}", e.length, e.length / self.fps, e.task,
                           **self.sidecar.episode(e.index)) for e in self.folder.episodes]

    def episode(self, index: int) -> EpisodeSource:
        return self.folder.episode(index)

    def motion_rows(self) -> list[tuple[int, str, np.ndarray, float]]:
        key = self.mapping.action or self.mapping.state
        if key is None:
            raise DatasetError("no action or state key mapped; set one with `obeyed dataset map PATH --action KEY`")
        return [(e.index, e.task, column_array(self.folder.rows(e), key).reshape(e.length, -1), e.length / self.fps)
                for e in self.folder.episodes]


class McapDataset:
    """One MCAP recording as a one-episode Dataset (the motion statistics use its joint states)."""

    def __init__(self, path: Path, sidecar: str | Path | None = None) -> None:
        self.path, self.name, self.kind = Path(path), Path(path).stem, "mcap"
        self._sidecar = sidecar
        with self._open() as rec:
            self.cameras = rec.image_topics
            self.mapping, self.sidecar = rec.mapping, rec.sidecar
            self.fps = len(rec) / rec.duration_s if rec.duration_s > 0 else 1.0
            self._row = EpisodeRow(0, self.name, len(rec), rec.duration_s, str(rec.meta.get("instruction", "")))

    def _open(self) -> McapRecording:
        return McapRecording(self.path, sidecar=self._sidecar)

    def save_mapping(self, m: Mapping) -> None:
        with self._open() as rec:
            rec.save_mapping(m)
        self.mapping = m

    def episodes(self) -> list[EpisodeRow]:
        return [EpisodeRow(**{**self._row.to_json(), **self.sidecar.episode(0)})]

    def episode(self, index: int) -> EpisodeSource:
        if index != 0:
            raise DatasetError(f"{self.path.name} is one episode (index 0), not {index}")
        return self._open()

    def motion_rows(self) -> list[tuple[int, str, np.ndarray, float]]:
        with self._open() as rec:
            _, q = rec.joint_series()
            return [(0, self._row.task, q, rec.duration_s)]


def open_dataset(path: str | Path, *, sidecar: str | Path | None = None) -> LeRobotDataset | McapDataset:
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        return McapDataset(p, sidecar)
    if p.is_dir() and (p / "meta" / "info.json").exists():
        return LeRobotDataset(p, sidecar)
    if not p.exists():
        raise DatasetError(f"{p} does not exist")
    raise DatasetError(f"{p} is neither a LeRobot dataset (a folder with meta/info.json) nor an .mcap file")


def stats_of(ds: LeRobotDataset | McapDataset, config: StatsConfig | None = None) -> DatasetStats:
    return dataset_stats(ds.motion_rows(), ds.fps, config)
