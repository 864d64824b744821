"""Geometric cross-view matching: carry the base selection into the wrist view through 3D, with no VLM call.

The base camera is fixed and calibrated and the wrist camera's pose follows from the joint angles, so a
selected object's base pixels, lifted with depth, land on the same object in the wrist image. None of the
published systems does this; it replaces the paper's second VLM call when depth is metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from obeyed_core.geometry.camera import project
from obeyed_core.types import CameraFrame, Proposals, Selection


@dataclass(frozen=True)
class GeometricMatchConfig:
    #: Largest gap between a projected point's depth and the wrist depth at that pixel, metres:
    #: beyond it the point is hidden behind something else in the wrist view.
    occlusion_margin: float = 0.03
    #: ... widened to the object's extent (up to this much) for views from another side.
    max_object_margin: float = 0.25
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


def _bbox(mask: np.ndarray) -> tuple[slice, slice] | None:
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    return None if w == 0 or h == 0 else (slice(y, y + h), slice(x, x + w))


def project_mask(base: CameraFrame, mask: np.ndarray, wrist: CameraFrame,
                 cfg: GeometricMatchConfig = GeometricMatchConfig()) -> tuple[np.ndarray, tuple[slice, slice] | None]:
    """The wrist-image footprint of the base pixels in `mask` (visible points only), and its bounding box.

    All image work stays inside bounding boxes: a selection is a small part of either image.
    """
    if base.depth is None:
        raise ValueError("geometric cross-view matching needs metric depth in the base frame")
    footprint = np.zeros((wrist.height, wrist.width), bool)
    box = _bbox(np.ascontiguousarray(mask))
    if box is None:
        return footprint, None
    local = mask[box] & (base.depth[box] > 0)
    if cfg.erode_px > 0 and local.sum() > 50:
        k = np.ones((2 * cfg.erode_px + 1,) * 2, np.uint8)
        eroded = cv2.erode(local.astype(np.uint8), k).astype(bool)
        if eroded.any():
            local = eroded
    ys, xs = np.nonzero(local)
    if len(ys) > cfg.max_points:  # uniform subsample keeps the shape, bounds the cost
        step = int(np.ceil(len(ys) / cfg.max_points))
        ys, xs = ys[::step], xs[::step]
    if len(ys) == 0:
        return footprint, None
    ys, xs = ys + box[0].start, xs + box[1].start
    z_base = base.depth[ys, xs].astype(np.float64)
    K = base.K
    pc = np.stack([(xs - K[0, 2]) / K[0, 0] * z_base, (ys - K[1, 2]) / K[1, 1] * z_base, z_base], axis=1)
    pts = pc @ base.T_world_cam[:3, :3].T + base.T_world_cam[:3, 3]
    uv, z, valid = project(pts, wrist.K, wrist.T_world_cam, wrist.width, wrist.height)
    u = np.clip(np.rint(uv[valid, 0]), 0, wrist.width - 1).astype(int)
    v = np.clip(np.rint(uv[valid, 1]), 0, wrist.height - 1).astype(int)
    z = z[valid]
    if wrist.depth is not None and len(u):
        # The wrist may see the object from another side (a bottle's cap from above, its body from the
        # base): the base-visible surface then lies up to the object's own size behind what the wrist
        # sees, and is no less the same object.
        extent = float(np.max(np.ptp(pts, axis=0))) if len(pts) > 1 else 0.0
        margin = max(cfg.occlusion_margin, min(extent, cfg.max_object_margin))
        d = wrist.depth[v, u]
        visible = (d <= 0) | (z <= d + margin)
        u, v, z = u[visible], v[visible], z[visible]
    if len(u) == 0:
        return footprint, None
    # One base pixel spreads over several wrist pixels when the wrist camera is closer: close the gaps
    # with a kernel sized from the ratio of focal length over depth of the two views.
    scale = (wrist.K[0, 0] / max(float(np.median(z)), 1e-3)) / (base.K[0, 0] / max(float(np.median(z_base)), 1e-3))
    r = int(np.clip(np.ceil(scale * 1.5), 1, 25))
    u0, u1 = max(int(u.min()) - r, 0), min(int(u.max()) + r + 1, wrist.width)
    v0, v1 = max(int(v.min()) - r, 0), min(int(v.max()) + r + 1, wrist.height)
    patch = np.zeros((v1 - v0, u1 - u0), np.uint8)
    patch[v - v0, u - u0] = 1
    close_k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    footprint[v0:v1, u0:u1] = cv2.morphologyEx(patch, cv2.MORPH_CLOSE, close_k).astype(bool)
    return footprint, (slice(v0, v1), slice(u0, u1))


def match_footprint(footprint: np.ndarray, box: tuple[slice, slice] | None, wrist_props: Proposals,
                    cfg: GeometricMatchConfig = GeometricMatchConfig(),
                    exclude: set[int] | None = None) -> GeometricMatch:
    """Pick the wrist object proposals that the projected footprint covers."""
    exclude = exclude or set()
    if box is None or len(wrist_props) == 0:
        return GeometricMatch([], 0.0, footprint)
    fp = footprint[box]
    area_fp = int(np.count_nonzero(fp))
    if area_fp == 0:
        return GeometricMatch([], 0.0, footprint)
    areas = wrist_props.masks.reshape(len(wrist_props), -1).sum(axis=1)
    inters = (wrist_props.masks[(slice(None), *box)] & fp).reshape(len(wrist_props), -1).sum(axis=1)
    chosen: list[int] = []
    best, best_share = -1, 0.0
    for i in range(len(wrist_props)):
        mark = i + 1
        if wrist_props.classes[i] != "object" or mark in exclude or areas[i] == 0:
            continue
        coverage, share = inters[i] / areas[i], inters[i] / area_fp
        if coverage >= cfg.min_proposal_coverage or share >= cfg.min_footprint_share:
            chosen.append(mark)
        if share > best_share:
            best, best_share = mark, float(share)
    if not chosen and best > 0 and best_share >= 0.2:
        chosen = [best]
    if not chosen:
        return GeometricMatch([], 0.0, footprint)
    inter = int(sum(inters[m - 1] for m in chosen))
    union = int(sum(areas[m - 1] for m in chosen)) + area_fp - inter
    return GeometricMatch(sorted(chosen), float(inter / max(union, 1)), footprint)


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
        fp, box = project_mask(base, base_props.mask_of(ids), wrist, cfg)
        m = match_footprint(fp, box, wrist_props, cfg, exclude=taken)
        marks[name], confidence[name] = m.marks, m.confidence
        taken.update(m.marks)
    ordered = {n: marks[n] for n in base_sel.marks}
    return Selection(ordered, source="geometric", confidence=confidence)
