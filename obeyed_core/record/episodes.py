"""One recorded sim episode: names the file, fills the metadata, hooks into `run_episode`'s on_step.

Used by `obeyed sim demo --record` and the studio, so every episode (expert, teleop, policy) lands in the
catalog the same way.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.record.writer import EpisodeRecorder
from obeyed_core.sim.layout import CONTROL_HZ
from obeyed_core.types import GroundedObservation, Observation


def episode_path(out_dir: Path, scenario: Any, policy: str, index: int) -> Path:
    """`<protocol>-k<k>-s<seed>-<policy>-<index>.mcap`, with a timestamp when that name is taken."""
    safe_policy = "".join(c if c.isalnum() or c in "-_" else "_" for c in policy)
    stem = f"{scenario.protocol}-k{scenario.k}-s{scenario.seed}-{safe_policy}-{index:03d}"
    path = Path(out_dir) / f"{stem}.mcap"
    if path.exists() or path.with_suffix(".mcap.part").exists():
        path = Path(out_dir) / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    return path


def scenario_meta(scenario: Any, *, policy: str, vlm: str | None = None) -> dict[str, Any]:
    return {"scenario": scenario.to_dict(), "protocol": scenario.protocol, "k": scenario.k,
            "background": scenario.background, "seed": scenario.seed, "instruction": scenario.instruction,
            "target": scenario.target, "policy": policy, "vlm": vlm or "", "fps": CONTROL_HZ}


class EpisodeRecording:
    """Records what `run_episode` sees, plus the grounded observation when the policy is a grounded one.

    Args:
        path: the .mcap file to write.
        meta: episode metadata.
        world: the sim world, for the TCP pose of each step (optional).
        runner: the policy; its `last` grounded observation is recorded when it has one.
        grounder: grounds each step for the recording when the policy does not (the scripted expert), so
            every episode carries marks, selections and grounded views like the studio's.
    """

    def __init__(self, path: Path, meta: dict[str, Any], *, world: Any = None, runner: Any = None,
                 grounder: Any = None, background: bool = True) -> None:
        self.recorder = EpisodeRecorder(path, meta, background=background)
        self.path = Path(path)
        self.world = world
        self.runner = runner
        self.grounder = grounder
        self._grounding_started = False

    @classmethod
    def for_scenario(cls, out_dir: Path, scenario: Any, *, policy: str, index: int, world: Any = None,
                     runner: Any = None, grounder: Any = None, vlm: str | None = None) -> EpisodeRecording:
        return cls(episode_path(out_dir, scenario, policy, index), scenario_meta(scenario, policy=policy, vlm=vlm),
                   world=world, runner=runner, grounder=grounder)

    def on_step(self, step: int, obs: Observation, action: np.ndarray | None,
                grounded: GroundedObservation | None = None) -> None:
        if grounded is None and self.runner is not None:
            grounded = getattr(self.runner, "last", None)
        if grounded is None and self.grounder is not None:
            if self._grounding_started:
                grounded = self.grounder.step(obs)
            else:
                grounded = self.grounder.start(obs.instruction, obs)
                self._grounding_started = True
        tcp = self.world.tcp_pose if self.world is not None else None
        self.recorder.add_step(step / CONTROL_HZ, obs, grounded, action, T_world_tcp=tcp)

    def close(self, result: Any) -> Path:
        """Finish the file with the episode's outcome (an EpisodeResult or a dict)."""
        outcome = result if isinstance(result, dict) else {
            "success": bool(result.success), "abstained": bool(result.abstained), "steps": int(result.steps),
            "target": result.target, "reason": result.reason, "in_bin": list(result.in_bin)}
        return self.recorder.finish(outcome)
