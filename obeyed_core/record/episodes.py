"""One recorded episode as the `EpisodeRunner` feeds it: names the file, writes the typed meta and outcome.

Used by `obeyed sim demo --record` and by the studio, so every episode (expert, teleop, policy) lands in
the catalog the same way: an `EpisodeMeta` first, the steps, then the `Outcome`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.episode.meta import EpisodeMeta, Outcome
from obeyed_core.record.writer import EpisodeRecorder
from obeyed_core.types import GroundedObservation, Observation


def episode_path(out_dir: Path, scenario: Any, policy: str, index: int) -> Path:
    """`<protocol>-k<k>-s<seed>-<policy>-<index>.mcap`, with a timestamp when that name is taken."""
    safe_policy = "".join(c if c.isalnum() or c in "-_" else "_" for c in policy)
    stem = f"{scenario.protocol}-k{scenario.k}-s{scenario.seed}-{safe_policy}-{index:03d}"
    path = Path(out_dir) / f"{stem}.mcap"
    n = 1
    while path.exists() or path.with_name(path.name + ".part").exists():
        n += 1
        path = Path(out_dir) / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}-{n}.mcap"
    return path


class EpisodeRecording:
    """The runner's recording: every step into one MCAP file, finished with the episode's `Outcome`.

    Args:
        path: the .mcap file to write.
        meta: the episode's metadata, stored before any frame.
        background: encode and write on a worker thread (see EpisodeRecorder).
    """

    def __init__(self, path: Path, meta: EpisodeMeta, *, background: bool = True) -> None:
        self.meta = meta
        self.recorder = EpisodeRecorder(path, meta, background=background)

    @property
    def path(self) -> Path:
        return self.recorder.path

    @classmethod
    def for_scenario(cls, out_dir: Path, scenario: Any, *, policy: str, index: int, **meta: Any) -> EpisodeRecording:
        """A recording named after `scenario` and `policy`; `meta` fills the remaining EpisodeMeta fields."""
        return cls(episode_path(out_dir, scenario, policy, index),
                   EpisodeMeta.for_scenario(scenario, policy=policy, **meta))

    def add_step(self, t: float, obs: Observation, grounded: GroundedObservation | None, action: np.ndarray,
                 *, T_world_tcp: np.ndarray | None = None) -> None:
        self.recorder.add_step(t, obs, grounded, action, T_world_tcp=T_world_tcp)

    def finish(self, outcome: Outcome) -> Path:
        return self.recorder.finish(outcome)
