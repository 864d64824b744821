"""Geometric cross-view matching: carry the base selection into the wrist view through 3D, with no VLM call.

The base camera is fixed and calibrated and the wrist camera's pose follows from the joint angles, so a
selected object's base pixels, lifted with depth, land on the same object in the wrist image. None of the
published systems does this; it replaces the paper's second VLM call when depth is metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from obeyed_core.geometry.camera import backproject, project
from obeyed_core.types import CameraFrame, Proposals, Selection


@dataclass(frozen=True)
class GeometricMatchConfig:
    #: Largest gap between a projected point's depth and the wrist depth at that pixel, metres:
    #: beyond it the point is hidden behind something else in the wrist view.
    occlusion_margin: float = 0.03
    #: A wrist proposal is taken when at least this fraction of its pixels is covered by the projection.
    min_proposal_coverage: float = 0.35
    #: ... or when it holds at least this fraction of the visible projected footprint.
    min_footprint_share: float = 0.5
    #: Base mask erosion before lifting (px): mask edges carry depth of the background behind them.
    erode_px: int = 2
    max_points: int = 20000


@dataclass
class GeometricMatch:
    marks: list[int]
    confidence: float  # IoU of the chosen wrist proposals with the projected footprint
    footprint: np.ndarray  # H x W bool in the wrist image


def project_mask(base: CameraFrame, mask: np.ndarray, wrist: CameraFrame,
                 cfg: GeometricMatchConfig = GeometricMatchConfig()) -> np.ndarray:
    """The wrist-image footprint of the base pixels in `mask` (visible points only), as a bool image."""
    if base.depth is None:
        raise ValueError("geometric cross-view matching needs metric depth in the base frame")
    if cfg.erode_px > 0 and mask.sum() > 50:
        k = np.ones((2 * cfg.erode_px + 1,) * 2, np.uint8)
        eroded = cv2.erode(mask.astype(np.uint8), k).astype(bool)
        if eroded.any():
            mask = eroded
    m = mask & (base.depth > 0)
    ys, xs = np.nonzero(m)
    if len(ys) > cfg.max_points:  # uniform subsample keeps the shape, bounds the cost
        step = int(np.ceil(len(ys) / cfg.max_points))
        sel = np.zeros(base.depth.shape, bool)
        sel[ys[::step], xs[::step]] = True
        m = sel
    pts = backproject(base.depth, base.K, base.T_world_cam, mask=m)
    footprint = np.zeros((wrist.height, wrist.width), bool)
    if len(pts) == 0:
        return footprint
    uv, z, valid = project(pts, wrist.K, wrist.T_world_cam, wrist.width, wrist.height)
    u = np.floor(uv[valid, 0]).astype(int)
    v = np.floor(uv[valid, 1]).astype(int)
    z = z[valid]
    if wrist.depth is not None and len(u):
        d = wrist.depth[v, u]
        visible = (d <= 0) | (z <= d + cfg.occlusion_margin)
        u, v, z = u[visible], v[visible], z[visible]
    if len(u) == 0:
        return footprint
    footprint[v, u] = True
    # One base pixel spreads over several wrist pixels when the wrist camera is closer: close the gaps
    # with a kernel sized from the ratio of focal length over depth of the two views.
    scale = (wrist.K[0, 0] / max(float(np.median(z)), 1e-3)) / (
        base.K[0, 0] / max(float(np.median(base.depth[m])), 1e-3))
    r = int(np.clip(np.ceil(scale * 1.5), 1, 25))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    footprint = cv2.morphologyEx(footprint.astype(np.uint8), cv2.MORPH_CLOSE, k).astype(bool)
    return footprint


def match_footprint(footprint: np.ndarray, wrist_props: Proposals,
                    cfg: GeometricMatchConfig = GeometricMatchConfig(),
                    exclude: set[int] | None = None) -> GeometricMatch:
    """Pick the wrist object proposals that the projected footprint covers."""
    exclude = exclude or set()
    area_fp = int(footprint.sum())
    if area_fp == 0 or len(wrist_props) == 0:
        return GeometricMatch([], 0.0, footprint)
    chosen: list[int] = []
    best, best_share = -1, 0.0
    for i in range(len(wrist_props)):
        mark = i + 1
        if wrist_props.classes[i] != "object" or mark in exclude:
            continue
        pm = wrist_props.masks[i]
        area = int(pm.sum())
        if area == 0:
            continue
        inter = int(np.count_nonzero(pm & footprint))
        coverage, share = inter / area, inter / area_fp
        if coverage >= cfg.min_proposal_coverage or share >= cfg.min_footprint_share:
            chosen.append(mark)
        if share > best_share:
            best, best_share = mark, share
    if not chosen and best > 0 and best_share >= 0.2:
        chosen = [best]
    if not chosen:
        return GeometricMatch([], 0.0, footprint)
    union = wrist_props.mask_of(chosen)
    iou = float(np.count_nonzero(union & footprint) / max(np.count_nonzero(union | footprint), 1))
    return GeometricMatch(sorted(chosen), iou, footprint)


def match_geometric(base: CameraFrame, base_props: Proposals, base_sel: Selection, wrist: CameraFrame,
                    wrist_props: Proposals, cfg: GeometricMatchConfig = GeometricMatchConfig()) -> Selection:
    """Wrist selection for every name of `base_sel`, by projection; one wrist mark goes to one name."""
    marks: dict[str, list[int]] = {}
    confidence: dict[str, float] = {}
    taken: set[int] = set()
    # Smaller objects first: a small target inside the bin's footprint must not lose its mark to the bin.
    order = sorted(base_sel.marks, key=lambda n: int(base_props.mask_of(base_sel.marks[n]).sum()))
    for name in order:
        ids = base_sel.marks[name]
        if not ids:
            marks[name], confidence[name] = [], 0.0
            continue
        fp = project_mask(base, base_props.mask_of(ids), wrist, cfg)
        m = match_footprint(fp, wrist_props, cfg, exclude=taken)
        marks[name], confidence[name] = m.marks, m.confidence
        taken.update(m.marks)
    ordered = {n: marks[n] for n in base_sel.marks}
    return Selection(ordered, source="geometric", confidence=confidence)
