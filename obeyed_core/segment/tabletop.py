"""A weight-free RGB-D segmenter: whatever sticks out of the table plane is an object (or the robot).

Steps: back-project the depth; fit the table plane by RANSAC (preferring planes that are horizontal in the
world); keep pixels more than `min_height` above it; when the joint angles are given, take out as
`robot_arm` (one proposal, listed last) the pixels whose 3D point lies within `robot_margin` of the robot;
open away speckle; cut the rest along depth discontinuities so objects that touch in the image but lie at
different depths separate; take 4-connected components.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from obeyed_core.geometry.camera import backproject, project
from obeyed_core.segment.robot_solids import Capsule, capsule_distance, ur10e_distance
from obeyed_core.types import CameraFrame, ProposalClass, Proposals

#: (q6 joint angles, gripper command in [0, 1] with 1 = closed) -> world capsules of arm and gripper.
CapsuleFn = Callable[[np.ndarray, float], Sequence[Capsule]]
#: (N x 3 world points, q6 joint angles) -> distance (m) of each point from the robot's surface.
RobotDistanceFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

__all__ = ["Capsule", "CapsuleFn", "Plane", "RobotDistanceFn", "TabletopSegmenter", "capsule_distance",
           "capsule_mask", "fit_plane_ransac"]


@dataclass(frozen=True)
class Plane:
    """n . x + d = 0 in world coordinates, with n pointing to the camera's side."""

    normal: np.ndarray
    offset: float
    inlier_ratio: float


def fit_plane_ransac(
    points: np.ndarray,
    *,
    iters: int = 200,
    tol: float = 0.006,
    up: np.ndarray | None = None,
    max_tilt_deg: float = 25.0,
    rng: np.random.Generator | None = None,
) -> Plane:
    """The plane with most inliers among `iters` random 3-point hypotheses, refined by least squares.

    Hypotheses are scored all at once (one M x iters distance matrix). With `up` given, only planes whose
    normal is within `max_tilt_deg` of it count, so a large box side or a wall cannot win over the table.
    """
    pts = np.asarray(points, np.float64)
    if len(pts) < 3:
        raise ValueError("fit_plane_ransac: fewer than 3 points")
    rng = rng or np.random.default_rng(0)
    idx = rng.integers(0, len(pts), size=(iters, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n / np.where(ok, norm, 1.0)[:, None]
    if up is not None:
        ok &= np.abs(n @ (np.asarray(up, np.float64) / np.linalg.norm(up))) >= np.cos(
            np.deg2rad(max_tilt_deg)
        )
    if not ok.any():
        raise ValueError(
            "fit_plane_ransac: no valid plane hypothesis (degenerate points or none near horizontal)"
        )
    n, a = n[ok], a[ok]
    d = -np.einsum("ij,ij->i", n, a)
    counts = (np.abs(pts @ n.T + d) < tol).sum(axis=0)
    best = int(np.argmax(counts))
    normal, offset = n[best], float(d[best])
    for _ in range(2):  # least-squares refinement on the inliers
        inl = pts[np.abs(pts @ normal + offset) < tol]
        if len(inl) < 3:
            break
        centre = inl.mean(axis=0)
        normal = np.linalg.svd(inl - centre, full_matrices=False)[2][-1]
        offset = -float(normal @ centre)
    ratio = float(np.mean(np.abs(pts @ normal + offset) < tol))
    return Plane(normal, offset, ratio)


def _discontinuity_edges(depth: np.ndarray, valid: np.ndarray, jump: float) -> np.ndarray:
    """Far-side pixels of every 4-neighbour depth jump larger than `jump` x depth (so N and F never touch)."""
    d = np.where(valid, depth, np.inf)
    edge = np.zeros(depth.shape, bool)
    for axis in (0, 1):
        a = d[:-1, :] if axis == 0 else d[:, :-1]
        b = d[1:, :] if axis == 0 else d[:, 1:]
        with np.errstate(invalid="ignore"):
            big = np.abs(a - b) > jump * np.minimum(a, b)
        far_a = big & (a > b)
        far_b = big & (b > a)
        if axis == 0:
            edge[:-1, :] |= far_a
            edge[1:, :] |= far_b
        else:
            edge[:, :-1] |= far_a
            edge[:, 1:] |= far_b
    return edge


def _regrow(
    labels: np.ndarray, todo: np.ndarray, depth: np.ndarray, jump: float, rounds: int = 2
) -> np.ndarray:
    """Give cut-out edge pixels the label of a 4-neighbour they are depth-continuous with (sparse: edge pixels only)."""
    lab = labels.copy()
    h, w = lab.shape
    ys, xs = np.nonzero(todo & (lab == 0))
    for _ in range(rounds):
        if len(ys) == 0:
            break
        got = np.zeros(len(ys), np.int32)
        for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            ny, nx = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
            nb = lab[ny, nx]
            ok = (got == 0) & (nb > 0) & (np.abs(depth[ny, nx] - depth[ys, xs]) <= jump * depth[ys, xs])
            got[ok] = nb[ok]
        lab[ys, xs] = got
        keep = got == 0
        ys, xs = ys[keep], xs[keep]
    return lab


def capsule_mask(
    capsules: Sequence[Capsule],
    K: np.ndarray,
    T_world_cam: np.ndarray,
    width: int,
    height: int,
    samples: int = 16,
) -> np.ndarray:
    """Image mask of capsules: discs of the projected radius along each projected segment."""
    out = np.zeros((height, width), np.uint8)
    f = float(K[0, 0])
    for p0, p1, r in capsules:
        t = np.linspace(0.0, 1.0, samples)[:, None]
        pts = (1 - t) * np.asarray(p0, np.float64) + t * np.asarray(p1, np.float64)
        uv, z, _ = project(pts, K, T_world_cam, width, height)
        front = z > 0.01
        prev: tuple[tuple[int, int], int] | None = None
        for (u, v), zi, ok in zip(uv, z, front, strict=True):
            if not ok or abs(u) > 4 * width or abs(v) > 4 * height:
                prev = None
                continue
            c, rad = (int(round(u)), int(round(v))), max(1, int(round(f * r / zi)))
            cv2.circle(out, c, rad, 1, -1)
            if prev is not None:
                cv2.line(out, prev[0], c, 1, thickness=max(1, min(rad, prev[1]) * 2))
            prev = (c, rad)
    return out > 0


def _ur10e_capsules(q6: np.ndarray, gripper: float) -> Sequence[Capsule]:
    """The UR10e + 2F-85 capsules; the gripper command maps to finger travel (0 open .. stroke closed)."""
    from obeyed_core.robot.capsules import link_capsules  # numpy only, but not needed until a frame comes
    from obeyed_core.robot.gripper import FINGER_STROKE

    return link_capsules(q6, float(np.clip(gripper, 0.0, 1.0)) * FINGER_STROKE)


@dataclass
class TabletopSegmenter:
    """Plane + connected components on RGB-D, robot from joint angles. No weights; needs metric depth.

    The robot is told apart in 3D, not in the image: a pixel is the robot when its back-projected point lies
    within `robot_margin` of the arm or gripper (posed by the joint angles). An object the gripper holds, or
    one the arm passes over, shares image area with the robot's projection but not its volume, so it stays
    an object of its own. The capsules say where in the image to look; the distance is measured to the
    robot's solids (`robot_solids.ur10e_distance`), since a capsule around the palm box would swallow
    the top of a held object.

    Args:
        min_height: metres above the table for a pixel to count as an object (1 cm).
        max_height: metres above the table beyond which points are ignored (walls, people).
        depth_jump: relative depth jump between neighbours that separates two surfaces (2 % of depth).
        min_area: smallest component kept, pixels.
        robot_margin: metres from a capsule surface within which a point is the robot.
        robot_search: metres added to every capsule radius for the image region where robot points are
            looked for (only those pixels are back-projected and measured).
        capsules: (q6, gripper command 0..1) -> capsules; default `obeyed_core.robot.capsules.link_capsules`.
        robot_distance: (points, q6) -> metres from the robot; default the UR10e's solids when `capsules`
            is the default, else the distance to `capsules`.
    """

    min_height: float = 0.01
    max_height: float = 1.5
    depth_jump: float = 0.02
    min_area: int = 150
    plane_tol: float = 0.006
    ransac_iters: int = 200
    plane_stride: int = 4
    plane_points: int = 4000
    robot_margin: float = 0.01
    robot_search: float = 0.03
    capsules: CapsuleFn | None = None
    robot_distance: RobotDistanceFn | None = None
    seed: int = 0
    name: str = "tabletop"
    last_plane: Plane | None = field(default=None, init=False)

    def segment(self, frame: CameraFrame, q: np.ndarray | None = None) -> Proposals:
        if frame.depth is None:
            raise ValueError("segmenter 'tabletop' needs a metric depth image (frame.depth is None)")
        depth = np.asarray(frame.depth, np.float64)
        h, w = depth.shape
        valid = np.isfinite(depth) & (depth > 0)
        height = self._height_above_table(frame, depth, valid) if valid.sum() >= 100 else None
        if height is None:
            return Proposals.empty(h, w)
        above = valid & (height > self.min_height) & (height < self.max_height)
        robot = self._robot_pixels(frame, depth, valid, q) & above
        objects = above & ~robot
        objects = cv2.morphologyEx(objects.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
        labels = self._components(objects, depth, valid)
        return self._proposals(labels, robot)

    def _height_above_table(self, frame: CameraFrame, depth: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
        """Height (m) of every pixel above the RANSAC table plane; None when no horizontal plane is in view."""
        h, w = depth.shape
        T = np.asarray(frame.T_world_cam, np.float64)
        s = self.plane_stride
        rng = np.random.default_rng(self.seed)
        grid = np.zeros((h, w), bool)
        grid[::s, ::s] = True
        sample = backproject(depth, frame.K, T, grid & valid)
        if len(sample) > self.plane_points:
            sample = sample[rng.choice(len(sample), self.plane_points, replace=False)]
        self.last_plane = None
        if len(sample) < 3:
            return None
        try:
            plane = fit_plane_ransac(
                sample, iters=self.ransac_iters, tol=self.plane_tol, up=np.array([0.0, 0.0, 1.0]), rng=rng
            )
        except ValueError:  # no horizontal surface in view (e.g. the wrist camera against a wall): no table
            return None
        normal, offset = plane.normal, plane.offset
        if normal @ T[:3, 3] + offset < 0:  # orient towards the camera: "above" is the camera's side
            normal, offset = -normal, -offset
        self.last_plane = Plane(normal, offset, plane.inlier_ratio)
        # Height above the plane per pixel without building world points: the normal in camera axes
        # dotted with the z = 1 ray (x, y, 1), times depth, plus the camera's own height.
        n_cam = T[:3, :3].T @ normal
        K = np.asarray(frame.K, np.float64)
        rx = (np.arange(w) - K[0, 2]) / K[0, 0]
        ry = (np.arange(h) - K[1, 2]) / K[1, 1]
        out: np.ndarray = depth * (n_cam[0] * rx[None, :] + n_cam[1] * ry[:, None] + n_cam[2]) + (
            normal @ T[:3, 3] + offset
        )
        return out

    def _robot_pixels(
        self, frame: CameraFrame, depth: np.ndarray, valid: np.ndarray, q: np.ndarray | None
    ) -> np.ndarray:
        """Pixels whose 3D point is within `robot_margin` of the robot's capsules (none without `q`).

        Points are measured on every second row and column of the capsules' image region (each stands for
        its 2 x 2 block): the robot's outline moves by at most a pixel, the cost drops four-fold.
        """
        h, w = depth.shape
        if q is None:
            return np.zeros((h, w), bool)
        qa = np.asarray(q, np.float64).ravel()
        T = np.asarray(frame.T_world_cam, np.float64)
        grid = np.zeros((h, w), bool)
        grid[::2, ::2] = True
        # The gripper state is a command: "closed" says the fingers were driven shut, not where they stopped,
        # and closed on an object they stop at its sides. The open fingers lie outside anything held, and
        # fingers closed on an object are within the margin of them, so the open pose is the one measured.
        caps = [(p0, p1, float(r)) for p0, p1, r in (self.capsules or _ur10e_capsules)(qa[:6], 0.0)]
        search = capsule_mask([(p0, p1, float(r) + self.robot_search) for p0, p1, r in caps], frame.K, T, w, h)
        search &= valid & grid
        near = np.zeros((h, w), bool)
        if search.any():
            pts = backproject(depth, frame.K, T, search)
            if self.robot_distance is not None:
                dist = self.robot_distance(pts, qa[:6])
            elif self.capsules is not None:
                dist = capsule_distance(pts, caps)
            else:
                dist = ur10e_distance(pts, qa[:6])
            near[search] = dist < self.robot_margin
        near = np.repeat(np.repeat(near[::2, ::2], 2, axis=0), 2, axis=1)[:h, :w]
        return near & valid

    def _components(self, objects: np.ndarray, depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Labels of the object pixels: 4-connected pieces cut along depth discontinuities."""
        edges = _discontinuity_edges(depth, valid, self.depth_jump)
        core = (objects & ~edges).view(np.uint8)
        _, labels = cv2.connectedComponents(core, connectivity=4, ltype=cv2.CV_32S)
        return _regrow(labels, objects & edges, np.where(valid, depth, 0.0), self.depth_jump)

    def _proposals(self, labels: np.ndarray, robot: np.ndarray) -> Proposals:
        """Every component of at least `min_area` pixels as an object; the robot pixels as one proposal, last."""
        h, w = labels.shape
        areas = np.bincount(labels.ravel())
        masks = [labels == k for k in range(1, len(areas)) if areas[k] >= self.min_area]
        classes: list[ProposalClass] = ["object"] * len(masks)
        labels_out: list[str | None] = [None] * len(masks)
        if robot.sum() >= self.min_area:
            masks.append(robot)
            classes.append("robot_arm")
            labels_out.append("robot_arm")
        if not masks:
            return Proposals.empty(h, w)
        return Proposals(np.stack(masks), classes, np.ones(len(masks), np.float32), labels_out)
