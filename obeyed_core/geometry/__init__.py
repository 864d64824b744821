"""Camera maths, depth backends, depth colorization + masking, and openpi's resize-with-pad."""

from obeyed_core.geometry.camera import (
    backproject,
    depth_to_points_cam,
    intrinsics_from_fovy,
    look_at,
    pixel_rays,
    project,
    transform,
)
from obeyed_core.geometry.colorize import colorize_depth, grounded_image, mask_image
from obeyed_core.geometry.depth import DepthAnythingDepth, DepthBackend, SensorDepth, make_depth
from obeyed_core.geometry.resize import resize_with_pad

__all__ = [
    "DepthAnythingDepth",
    "DepthBackend",
    "SensorDepth",
    "backproject",
    "colorize_depth",
    "depth_to_points_cam",
    "grounded_image",
    "intrinsics_from_fovy",
    "look_at",
    "make_depth",
    "mask_image",
    "pixel_rays",
    "project",
    "resize_with_pad",
    "transform",
]
