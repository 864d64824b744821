"""The two small recordings the annotation API tests read, shared by every test that needs them.

`demo` has 4 frames of proposals (an apple that moves right one pixel a frame, and the robot arm); `sim` has
one frame with sim ground truth (a mug). Not a test module: tests import it by name (pytest puts `tests/` on
the import path, see `pythonpath` in pyproject.toml).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from obeyed_core.record import EpisodeRecorder
from obeyed_core.types import (
    CameraFrame,
    GroundedObservation,
    GroundedView,
    Observation,
    Proposals,
    SegInfo,
    Selection,
)

H, W = 60, 80
K = np.array([[80.0, 0, W / 2], [0, 80.0, H / 2], [0, 0, 1]])
#: The annotation API's address of the demo episode's frame 1, base view.
FRAME = "/api/annotate/episodes/demo/frames/1/base"


def masks(f: int) -> np.ndarray:
    """The demo episode's two proposal masks at frame `f` (apple, robot arm)."""
    m = np.zeros((2, H, W), bool)
    m[0, 10:30, 10 + f : 30 + f] = True
    m[1, 35:60, 50:80] = True
    return m


def _gv(p: Proposals) -> GroundedView:
    z = np.zeros((H, W), bool)
    return GroundedView(np.zeros((H, W, 3), np.uint8), np.zeros((224, 224, 3), np.uint8), z, z, p,
                        Selection({}, "t"))


def record_demo_episodes(root: Path) -> Path:
    """Record `root/episodes/demo.mcap` and `root/episodes/sim.mcap`; returns the episodes folder."""
    eps = root / "episodes"
    rng = np.random.default_rng(0)
    with EpisodeRecorder(eps / "demo.mcap", {"scenario": "distractors", "seed": 3}) as rec:
        for f in range(4):
            rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
            p = Proposals(masks(f), ["object", "robot_arm"], np.ones(2, np.float32), ["apple", "robot_arm"])
            cam = CameraFrame(rgb, K, np.eye(4))
            rec.add_step(0.1 * f, Observation(cam, cam, q=np.zeros(7)),
                         GroundedObservation(_gv(p), _gv(p), []))
        rec.finish({"success": True})
    seg = np.zeros((H, W), np.int32)
    seg[5:25, 5:25] = 30
    ids = {0: SegInfo("background", "background"), 30: SegInfo("mug", "object")}
    with EpisodeRecorder(eps / "sim.mcap", {"scenario": "spatial", "seed": 1}) as rec:
        cam = CameraFrame(np.zeros((H, W, 3), np.uint8), K, np.eye(4), seg=seg, seg_ids=ids)
        rec.add_step(0.0, Observation(cam, cam, q=np.zeros(7)))
        rec.finish({"success": True})
    return eps
