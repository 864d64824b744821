"""The world's two cameras in SAPIEN: creating them, and turning their pictures into `CameraFrame`s.

Each view renders RGB, metric depth (0 = no hit) and instance segmentation remapped to the stable ids of
`sim.scene`. `T_world_cam` is world-from-camera in the OpenCV convention (x right, y down, z forward).

Shader "minimal" is this package's one-pass copy of SAPIEN's minimal camera shader (`shaders/minimal`): the
same pixels wherever geometry was hit, rendered ~1.5x faster on a CPU rasteriser, because it drops two
costs that add nothing to those pixels (image-based lighting without an environment map, and a composite
pass that only paints the background, which `convert_pictures` repaints anyway).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import sapien

from obeyed_core.sim import layout
from obeyed_core.sim.camera_model import base_camera_look_at
from obeyed_core.sim.scene import ID_BACKGROUND, pose_from_matrix
from obeyed_core.types import CameraFrame, SegInfo

#: RGB of pixels where nothing was hit with the minimal shader (it clears to black; the default shader
#: shows its environment map, ~this grey).
SKY_RGB = np.array([168, 168, 170], np.uint8)

# SAPIEN camera axes (+x forward, +y left, +z up) expressed in OpenCV axes (x right, y down, z forward):
# T_world_cv = T_world_sapien @ SAPIEN_FROM_CV.
SAPIEN_FROM_CV = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)


@dataclass(frozen=True, eq=False)
class Cameras:
    """The base (over-the-shoulder) and wrist cameras at one size, and their shared intrinsics."""

    base: Any  # sapien.render.RenderCameraComponent
    wrist: Any
    K: np.ndarray

    @property
    def by_view(self) -> dict[str, Any]:
        return {"base": self.base, "wrist": self.wrist}


#: Camera shader folders: this package's one-pass minimal shader, or SAPIEN's built-in default.
SHADER_DIRS = {"minimal": str(Path(__file__).parent / "shaders" / "minimal"), "default": "default"}


def make_cameras(scene: sapien.Scene, wrist_mount: sapien.Entity, width: int, height: int, fovy_deg: float,
                 shader: str) -> Cameras:
    """Both cameras at width x height with the same vertical field of view; the wrist one on its mount."""
    fovy = math.radians(fovy_deg)
    near, far = layout.CAMERA_NEAR, layout.CAMERA_FAR
    sapien.render.set_camera_shader_dir(SHADER_DIRS[shader])  # global in SAPIEN: read at camera creation
    base = scene.add_camera("base", width, height, fovy, near, far)
    _, T_cv = base_camera_look_at()
    base.entity.set_pose(pose_from_matrix(T_cv @ np.linalg.inv(SAPIEN_FROM_CV)))
    wrist = scene.add_mounted_camera("wrist", wrist_mount, sapien.Pose(), width, height, fovy, near, far)
    # OpenCV pixel indices name pixel centres, and SAPIEN's optical axis passes through the image
    # centre, i.e. between pixels (W - 1) / 2 and (H - 1) / 2 (checked against the Position picture).
    f = (height / 2.0) / math.tan(fovy / 2.0)
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Cameras(base, wrist, K)


def camera_pose(cam: Any) -> np.ndarray:
    """World-from-camera 4x4, OpenCV convention."""
    return cam.get_global_pose().to_transformation_matrix().astype(float) @ SAPIEN_FROM_CV


def read_pictures(cam: Any, shader: str) -> tuple[np.ndarray, Any]:
    """Wait for the camera's picture and read back colour (H x W x 4 uint8) and the geometry picture."""
    color = cam.get_picture("Color")
    geometry = cam.get_picture("PositionSegmentation" if shader == "minimal" else "Position")
    if shader != "minimal":
        geometry = (geometry, cam.get_picture("Segmentation"))
    return color, geometry


@functools.lru_cache(maxsize=4)
def _sky(height: int, width: int) -> np.ndarray:
    """A read-only image of SKY_RGB, the source the sky pixels are copied from."""
    sky = np.empty((height, width, 3), np.uint8)
    sky[:] = SKY_RGB
    sky.flags.writeable = False
    return sky


def convert_pictures(color: np.ndarray, geometry: Any, *, shader: str, lut: np.ndarray, K: np.ndarray,
                     T_world_cam: np.ndarray, seg_ids: dict[int, SegInfo], stamp: float) -> CameraFrame:
    """Pictures -> CameraFrame: RGB, metric depth and stable ids (numpy work only)."""
    if shader == "minimal":
        raw = geometry[..., 3]
        hit = raw > 0
        # xyz in integer millimetres, truncated towards zero: add half a millimetre back.
        depth = geometry[..., 2].astype(np.float32)
        depth *= -1e-3
        depth += 0.5e-3
        depth[~hit] = 0.0
    else:
        pos, segp = geometry
        raw = segp[..., 1].astype(np.int64)
        hit = pos[..., 3] < 1.0
        depth = np.where(hit, -pos[..., 2], 0.0).astype(np.float32)
    # cv2 drops the alpha and paints the sky in ~0.3 ms at 720x540, where numpy's strided copy and boolean
    # assignment took ~14 ms.
    rgb = cv2.cvtColor(color, cv2.COLOR_RGBA2RGB) if color.dtype == np.uint8 else \
        (np.clip(color[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if shader == "minimal":
        cv2.copyTo(_sky(*rgb.shape[:2]), (~hit).view(np.uint8), rgb)
    seg = np.take(lut, raw, mode="clip").astype(np.int32, copy=False)
    seg[raw >= len(lut)] = ID_BACKGROUND
    return CameraFrame(rgb=rgb, K=K.copy(), T_world_cam=T_world_cam, depth=depth, seg=seg,
                       seg_ids=dict(seg_ids), stamp=stamp)
