"""Dataset statistics from the actions: episode lengths, still episodes and jerky ones.

Per episode, over the action vectors a[0..N-1] at the dataset's fps:
  motion = mean over steps of ||a[t+1] - a[t]||            (action units per step)
  jerk   = 95th percentile of ||a[t+3] - 3a[t+2] + 3a[t+1] - a[t]|| * fps^3   (units / s^3)
An episode is STILL when its motion is below `still_ratio` (default 0.1) times the dataset's median motion,
or below `still_abs` (1e-4) outright: the arm hardly moved (a failed or idle demo). It is JERKY when its
jerk exceeds `jerky_ratio` (default 3) times the dataset's median jerk: teleoperation spikes, dropped
frames. The thresholds are relative to the dataset because action units differ between robots (radians,
metres, motor ticks); episodes shorter than 4 frames have no jerk and are never jerky.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class StatsConfig:
    still_ratio: float = 0.1
    still_abs: float = 1e-4
    jerky_ratio: float = 3.0


@dataclass
class EpisodeStats:
    index: int
    frames: int
    duration_s: float
    task: str
    motion: float
    jerk: float
    still: bool = False
    jerky: bool = False


@dataclass
class DatasetStats:
    episodes: list[EpisodeStats]
    config: StatsConfig
    median_motion: float
    median_jerk: float
    lengths: dict[str, float] = field(default_factory=dict)

    @property
    def still(self) -> list[int]:
        return [e.index for e in self.episodes if e.still]

    @property
    def jerky(self) -> list[int]:
        return [e.index for e in self.episodes if e.jerky]

    def to_json(self) -> dict[str, Any]:
        return {"episodes": len(self.episodes), "frames": sum(e.frames for e in self.episodes),
                "lengths": self.lengths, "median_motion": self.median_motion, "median_jerk": self.median_jerk,
                "still": self.still, "jerky": self.jerky, "thresholds": asdict(self.config)}


def motion_and_jerk(action: np.ndarray, fps: float) -> tuple[float, float]:
    a = np.asarray(action, np.float64)
    if a.ndim != 2 or len(a) < 2:
        return 0.0, float("nan")
    a = np.nan_to_num(a)
    motion = float(np.linalg.norm(np.diff(a, axis=0), axis=1).mean())
    if len(a) < 4:
        return motion, float("nan")
    j = np.linalg.norm(np.diff(a, n=3, axis=0), axis=1) * fps**3
    return motion, float(np.percentile(j, 95))


def dataset_stats(rows: list[tuple[int, str, np.ndarray, float]], fps: float,
                  config: StatsConfig | None = None) -> DatasetStats:
    """rows = (episode index, task, actions N x D, duration s) per episode."""
    cfg = config or StatsConfig()
    eps = []
    for index, task, action, duration in rows:
        m, j = motion_and_jerk(action, fps)
        eps.append(EpisodeStats(index, len(action), duration, task, m, j))
    motions = np.array([e.motion for e in eps]) if eps else np.zeros(0)
    jerks = np.array([e.jerk for e in eps if np.isfinite(e.jerk)])
    med_m = float(np.median(motions)) if len(motions) else 0.0
    med_j = float(np.median(jerks)) if len(jerks) else float("nan")
    for e in eps:
        e.still = bool(e.motion < cfg.still_abs or e.motion < cfg.still_ratio * med_m)
        e.jerky = bool(np.isfinite(e.jerk) and np.isfinite(med_j) and med_j > 0 and e.jerk > cfg.jerky_ratio * med_j)
    lengths = np.array([e.frames for e in eps]) if eps else np.zeros(1)
    return DatasetStats(eps, cfg, med_m, med_j, {
        "min": float(lengths.min()), "median": float(np.median(lengths)), "mean": float(lengths.mean()),
        "max": float(lengths.max())})
