"""A synthetic recorded episode (moving camera poses, a coke can and a bin in ground truth, a grounded view
per step) that the recorder, reader and catalog tests write and read back.

Not a test module: tests import it by name (pytest puts `tests/` on the import path, see `pythonpath` in
pyproject.toml).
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
    Timings,
)

H, W = 96, 128
SEG_IDS = {1: SegInfo("table", "table"), 7: SegInfo("coke_can", "object"), 9: SegInfo("bin", "bin")}


def pose(i: int, dx: float) -> np.ndarray:
    """Camera/TCP pose of step `i`: turning about z and rising, `dx` metres along x."""
    a = 0.1 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = (dx, -0.5, 0.6 + 0.01 * i)
    return T


def synthetic_camera(i: int, dx: float) -> CameraFrame:
    rng = np.random.default_rng(i)
    yy, xx = np.mgrid[0:H, 0:W]
    rgb = np.stack([(2 * xx + 5 * i) % 256, (3 * yy) % 256, (xx + yy + 9 * i) % 256], -1).astype(np.uint8)
    depth = (0.8 + 0.003 * yy + 0.001 * xx + rng.uniform(0, 0.002, (H, W))).astype(np.float32)
    seg = np.ones((H, W), np.int32)
    x0 = 20 + i % 10
    seg[30:60, x0 : x0 + 25] = 7
    seg[50:80, 80:120] = 9
    depth[seg == 7] -= 0.1
    depth[:3, :5] = 0.0  # no return
    depth[3, 0] = np.nan  # no return either
    return CameraFrame(rgb=rgb, K=np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]]),
                       T_world_cam=pose(i, dx), depth=depth, seg=seg, seg_ids=dict(SEG_IDS), stamp=0.1 * i)


def synthetic_grounded_view(cam: CameraFrame) -> GroundedView:
    assert cam.seg is not None and cam.depth is not None
    can, bin_ = cam.seg == 7, cam.seg == 9
    arm = np.zeros_like(can)
    arm[25:45, 35:70] = True  # overlaps the can: masks need not be disjoint
    proposals = Proposals(np.stack([can, bin_, arm]), ["object", "object", "robot_arm"],
                          np.array([0.9, 0.8, 0.7], np.float32), ["coke_can", "bin", None])
    selection = Selection({"coke can": [1], "bin": [2]}, "sim oracle", {"coke can": 0.95}, raw='{"coke can": [1]}')
    keep = can | bin_ | arm
    image = (cam.rgb * keep[..., None]).astype(np.uint8)
    return GroundedView(image=image, policy_image=np.zeros((224, 224, 3), np.uint8), mask=can | bin_,
                        keep_mask=keep, proposals=proposals, selection=selection, depth=cam.depth)


def synthetic_step(i: int) -> tuple[Observation, GroundedObservation]:
    base, wrist = synthetic_camera(i, 0.0), synthetic_camera(i + 100, 0.3)
    q = np.r_[np.sin(0.1 * i + np.arange(6)), float(i % 2)]
    obs = Observation(base, wrist, q=q, instruction="put the coke can in the bin", stamp=0.1 * i)
    g = GroundedObservation(synthetic_grounded_view(base), synthetic_grounded_view(wrist), ["coke can", "bin"],
                            regrounded=i == 0, vlm_calls=1, vlm_label="sim oracle",
                            timings=Timings({"segment": 2.5, "vlm": 10.0}), q=q, instruction=obs.instruction)
    return obs, g


META = {"scenario": "distractors", "protocol": "distractors", "seed": 3, "k": 4, "background": "tablecloth",
        "instruction": "put the coke can in the bin", "target": "coke_can", "policy": "expert", "vlm": "sim oracle"}


def write_episode(path: Path, n: int = 6, *, grounded_every: int = 1) -> Path:
    """Record `n` synthetic steps (grounded every `grounded_every`-th) to `path` and finish it successfully."""
    with EpisodeRecorder(path, META) as rec:
        for i in range(n):
            obs, g = synthetic_step(i)
            rec.add_step(0.1 * i, obs, g if i % grounded_every == 0 else None, np.r_[obs.q[:6] + 0.01, 1.0],
                         T_world_tcp=pose(i, 0.2))
        rec.finish({"success": True, "abstained": False, "reason": ""})
    return path


#: Every channel a recorded episode carries, with its schema name.
EXPECTED_SCHEMAS = {
    "/base/rgb": "foxglove.CompressedImage", "/wrist/rgb": "foxglove.CompressedImage",
    "/base/depth": "foxglove.RawImage", "/wrist/depth": "foxglove.RawImage",
    "/base/seg": "foxglove.RawImage", "/wrist/seg": "foxglove.RawImage",
    "/base/grounded": "foxglove.CompressedImage", "/wrist/grounded": "foxglove.CompressedImage",
    "/base/marks": "foxglove.ImageAnnotations", "/wrist/marks": "foxglove.ImageAnnotations",
    "/base/calibration": "foxglove.CameraCalibration", "/wrist/calibration": "foxglove.CameraCalibration",
    "/base/proposals": "obeyed.Proposals", "/wrist/proposals": "obeyed.Proposals",
    "/tf": "foxglove.FrameTransforms", "/grounding": "obeyed.Grounding", "/joint_states": "obeyed.JointState",
    "/action": "obeyed.Action", "/instruction": "obeyed.Instruction",
    "/segmentation_info": "obeyed.SegmentationInfo",
}  # fmt: skip
