"""Segmentation proposals: the Segmenter protocol and its backends (sim ground truth, tabletop RGB-D, YOLO-seg)."""

from obeyed_core.segment.base import Segmenter, drop_small_fragments, make_segmenter
from obeyed_core.segment.sim import SimSegmenter
from obeyed_core.segment.tabletop import TabletopSegmenter, fit_plane_ransac

__all__ = [
    "Segmenter",
    "SimSegmenter",
    "TabletopSegmenter",
    "drop_small_fragments",
    "fit_plane_ransac",
    "make_segmenter",
]
