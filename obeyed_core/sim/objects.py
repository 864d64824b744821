"""Procedural grocery objects (the paper's 8 seen + 7 unseen) and tabletop backgrounds for the SAPIEN world.

One module for the sim's procedural visual catalogue (what the world puts on the table): the backgrounds
are face-coloured meshes built with the objects' colour helpers (`color_visuals`, `Rgb`). Its seam, if it
grows, is the backgrounds section at the end, which uses the objects part and is never used by it.

Every object is a stack of convex "segments": a loft between two convex cross-sections (ellipse or rounded
rectangle) at two heights, coloured as body, label band or cap. One description gives the visual mesh (the
segments concatenated, face colours), the collision shape (each segment is one convex part, as SAPIEN's
convex collision needs) and the grasp numbers (width across the fingers is read off the same geometry), so
they cannot drift apart.

Object frame: origin at the bottom centre, z up. Fingers close along the object's local y axis (its narrow
side): `grasp_width` is the object's y extent where the pads touch.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh

from obeyed_core.robot.cell import BIN_SIZE
from obeyed_core.robot.gripper import GRASP_DEPTH, PAD_HEIGHT
from obeyed_core.sim import layout

Rgb = tuple[float, float, float]
Role = Literal["body", "label", "cap"]
SectionKind = Literal["ellipse", "rrect"]

#: The receptacle the world builds; instructions and the VLM name it so (the paper's stage 2a lists
#: the queried object and the receptacle).
BIN_NAME = "grey bin"

#: Object friction, static and dynamic (pad and object friction 1.0 gave 160/160 friction lifts).
FRICTION = 1.0

_ELLIPSE_POINTS = 48  # a multiple of 4, so the outline reaches its exact x / y extents
_CORNER_POINTS = 7


@dataclass(frozen=True)
class ObjectSpec:
    """One grocery object: what it looks like, how heavy it is, and where a parallel gripper holds it.

    `dimensions` is the bounding box (x, y, z) in metres; `grasp_height` is the TCP (pad centre) height
    above the table; `grasp_width` the widest y extent of the object over the pad span there.
    """

    name: str
    seen: bool
    shape: str
    dimensions: tuple[float, float, float]
    body_rgb: Rgb
    label_rgb: Rgb
    cap_rgb: Rgb
    mass: float
    grasp_height: float
    grasp_width: float
    friction: float = FRICTION

    @property
    def height(self) -> float:
        return self.dimensions[2]


@dataclass(frozen=True)
class Segment:
    """A convex loft between the cross-section `bottom` at `z0` and `top` at `z1` (half extents x, y)."""

    z0: float
    z1: float
    bottom: tuple[float, float]
    top: tuple[float, float]
    role: Role
    kind: SectionKind = "ellipse"
    corner: float = 0.0  # corner radius for "rrect", metres

    def half_y_at(self, z: float) -> float:
        t = 0.0 if self.z1 <= self.z0 else float(np.clip((z - self.z0) / (self.z1 - self.z0), 0.0, 1.0))
        return (1.0 - t) * self.bottom[1] + t * self.top[1]


# ----------------------------------------------------------------------------------------------- shapes
# Each builder maps the bounding box (dx, dy, h) to segments; proportions are fixed per shape family.
# A segment row: (z0 / h, z1 / h, bottom scale, top scale, role); scales multiply (dx / 2, dy / 2), and a
# scale given as a pair (sx, sy) scales x and y separately (squeeze bottles round off towards the cap).

_Row = tuple[float, float, float | tuple[float, float], float | tuple[float, float], Role]

_PROFILES: dict[str, tuple[SectionKind, float, list[_Row]]] = {
    # Glass bottle (oil, sauces): straight body, shoulder, narrow neck, screw cap.
    "bottle": (
        "ellipse",
        0.0,
        [
            (0.00, 0.03, 0.94, 1.00, "body"),
            (0.03, 0.22, 1.00, 1.00, "body"),
            (0.22, 0.52, 1.00, 1.00, "label"),
            (0.52, 0.62, 1.00, 1.00, "body"),
            (0.62, 0.76, 1.00, 0.36, "body"),
            (0.76, 0.87, 0.36, 0.34, "body"),
            (0.87, 1.00, 0.42, 0.42, "cap"),
        ],
    ),
    # Squeeze bottle (ketchup, mustard, mayonnaise, relish): oval body rounding into a tapered flip cap.
    "squeeze_bottle": (
        "ellipse",
        0.0,
        [
            (0.00, 0.03, 0.92, 1.00, "body"),
            (0.03, 0.20, 1.00, 1.00, "body"),
            (0.20, 0.60, 1.00, 1.00, "label"),
            (0.60, 0.74, 1.00, 1.00, "body"),
            (0.74, 0.84, 1.00, (0.55, 0.75), "body"),
            (0.84, 1.00, (0.55, 0.75), (0.36, 0.5), "cap"),
        ],
    ),
    # Food can: metal rims (cap colour), a wide paper label.
    "can": (
        "ellipse",
        0.0,
        [
            (0.00, 0.05, 0.93, 1.00, "cap"),
            (0.05, 0.10, 1.00, 1.00, "body"),
            (0.10, 0.90, 1.00, 1.00, "label"),
            (0.90, 0.95, 1.00, 1.00, "body"),
            (0.95, 1.00, 1.00, 0.93, "cap"),
        ],
    ),
    # Luncheon-meat tin: rounded rectangle, slight taper, metal lid.
    "tin": (
        "rrect",
        0.35,
        [
            (0.00, 0.20, 0.95, 0.97, "body"),
            (0.20, 0.80, 0.97, 0.99, "label"),
            (0.80, 0.90, 0.99, 1.00, "body"),
            (0.90, 1.00, 1.00, 1.00, "cap"),
        ],
    ),
    # Coffee bag: gusseted bottom, flattening towards a crimped seal strip (cap colour).
    "bag": (
        "rrect",
        0.2,
        [
            (0.00, 0.15, 1.00, 1.00, "body"),
            (0.15, 0.60, 1.00, (1.0, 0.85), "label"),
            (0.60, 0.88, (1.0, 0.85), (0.97, 0.30), "body"),
            (0.88, 1.00, (0.97, 0.16), (0.97, 0.12), "cap"),
        ],
    ),
    # Wide-mouth jar (nutella): glass body, short shoulder, wide lid.
    "jar": (
        "ellipse",
        0.0,
        [
            (0.00, 0.04, 0.93, 1.00, "body"),
            (0.04, 0.15, 1.00, 1.00, "body"),
            (0.15, 0.70, 1.00, 1.00, "label"),
            (0.70, 0.78, 1.00, 0.95, "body"),
            (0.78, 1.00, 0.97, 0.97, "cap"),
        ],
    ),
    # Spice shaker: slim body, short neck, a cap a little wider than the body.
    "spice_bottle": (
        "ellipse",
        0.0,
        [
            (0.00, 0.12, 0.96, 0.98, "body"),
            (0.12, 0.62, 0.98, 0.98, "label"),
            (0.62, 0.74, 0.98, 0.98, "body"),
            (0.74, 0.78, 0.85, 0.85, "body"),
            (0.78, 1.00, 1.00, 1.00, "cap"),
        ],
    ),
}

SHAPES: tuple[str, ...] = tuple(_PROFILES)


def _scale(s: float | tuple[float, float]) -> tuple[float, float]:
    return (s, s) if isinstance(s, float | int) else (float(s[0]), float(s[1]))


def shape_segments(shape: str, dimensions: tuple[float, float, float]) -> list[Segment]:
    """The convex segments of a shape family at a given bounding box, bottom to top."""
    if shape not in _PROFILES:
        raise ValueError(f"unknown shape {shape!r}; known: {', '.join(SHAPES)}")
    dx, dy, h = (float(v) for v in dimensions)
    if min(dx, dy, h) <= 0:
        raise ValueError(f"{shape}: dimensions must be positive, got {dimensions}")
    kind, corner_frac, rows = _PROFILES[shape]
    hx, hy = dx / 2.0, dy / 2.0
    out = []
    for z0, z1, s0, s1, role in rows:
        (bx, by), (tx, ty) = _scale(s0), _scale(s1)
        out.append(
            Segment(
                z0=z0 * h,
                z1=z1 * h,
                bottom=(bx * hx, by * hy),
                top=(tx * hx, ty * hy),
                role=role,
                kind=kind,
                corner=corner_frac * min(hx, hy),
            )
        )
    return out


def segments(spec: ObjectSpec) -> list[Segment]:
    """The convex segments of one object."""
    return shape_segments(spec.shape, spec.dimensions)


def _outline(kind: SectionKind, hx: float, hy: float, corner: float) -> np.ndarray:
    """Closed convex outline (N x 2) with exact extents hx, hy."""
    if kind == "ellipse":
        a = np.linspace(0.0, 2.0 * np.pi, _ELLIPSE_POINTS, endpoint=False)
        return np.stack([hx * np.cos(a), hy * np.sin(a)], axis=1)
    rc = float(min(corner, 0.999 * hx, 0.999 * hy))
    pts = []
    for cx, cy, a0 in ((1, 1, 0.0), (-1, 1, 0.5 * np.pi), (-1, -1, np.pi), (1, -1, 1.5 * np.pi)):
        a = np.linspace(a0, a0 + 0.5 * np.pi, _CORNER_POINTS)
        pts.append(np.stack([cx * (hx - rc) + rc * np.cos(a), cy * (hy - rc) + rc * np.sin(a)], axis=1))
    return np.concatenate(pts)


def _segment_hull(seg: Segment) -> trimesh.Trimesh:
    lo = _outline(seg.kind, *seg.bottom, seg.corner)
    hi = _outline(seg.kind, *seg.top, seg.corner)
    pts = np.concatenate([np.c_[lo, np.full(len(lo), seg.z0)], np.c_[hi, np.full(len(hi), seg.z1)]])
    return trimesh.convex.convex_hull(pts)


def _rgba(rgb: Rgb) -> np.ndarray:
    return np.array([*(round(255 * float(np.clip(c, 0.0, 1.0))) for c in rgb), 255], np.uint8)


def role_rgb(spec: ObjectSpec, role: Role) -> Rgb:
    return {"body": spec.body_rgb, "label": spec.label_rgb, "cap": spec.cap_rgb}[role]


def color_visuals(mesh: trimesh.Trimesh) -> trimesh.visual.ColorVisuals:
    """The mesh's per-face colour store; every mesh built here is face-coloured, never textured."""
    vis = mesh.visual
    if not isinstance(vis, trimesh.visual.ColorVisuals):
        raise TypeError(f"mesh {mesh.metadata.get('name', '?')!r} has {type(vis).__name__}, not face colours: "
                        "build it with per-face colours (mesh.visual.face_colors = ...)")
    return vis


def object_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """Visual mesh, origin at the bottom centre, z up, face colours per body / label band / cap."""
    return _painted(spec, object_collision(spec))


def _painted(spec: ObjectSpec, hulls: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """The segments' hulls (which it colours in place) concatenated into the object's visual mesh."""
    for seg, hull in zip(segments(spec), hulls, strict=True):
        color_visuals(hull).face_colors = np.tile(_rgba(role_rgb(spec, seg.role)), (len(hull.faces), 1))
    mesh = trimesh.util.concatenate(hulls)
    if not isinstance(mesh, trimesh.Trimesh):  # concatenate returns a Trimesh for a list of Trimesh
        raise TypeError(f"{spec.name}: concatenating its segments gave {type(mesh).__name__}, not a Trimesh")
    mesh.metadata["name"] = spec.name
    return mesh


def object_collision(spec: ObjectSpec) -> list[trimesh.Trimesh]:
    """Convex, watertight collision parts in the object frame (one per segment)."""
    return [_segment_hull(seg) for seg in segments(spec)]


@dataclass(frozen=True, eq=False)
class MeshPart:
    """The faces of one colour of a face-coloured mesh, split at sharp edges so that smooth vertex normals
    shade it (a SAPIEN render mesh has one material). Arrays are read-only."""

    vertices: np.ndarray  # N x 3 float32
    faces: np.ndarray  # M x 3 uint32
    normals: np.ndarray  # N x 3 float32
    rgba: tuple[float, float, float, float]  # 0-1


def mesh_parts(mesh: trimesh.Trimesh) -> tuple[MeshPart, ...]:
    """`mesh` as one `MeshPart` per face colour."""
    parts = []
    for sub, rgba in split_by_color(mesh):
        shaded = sub.smooth_shaded if len(sub.faces) < 20000 else sub
        parts.append(MeshPart(_read_only(shaded.vertices, np.float32), _read_only(shaded.faces, np.uint32),
                              _read_only(shaded.vertex_normals, np.float32), rgba))
    return tuple(parts)


@dataclass(frozen=True, eq=False)
class ObjectGeometry:
    """All the world and the 3D view build an object from. Arrays are read-only."""

    collision: tuple[np.ndarray, ...]  # each convex part's vertices, object frame, float32 (what PhysX takes)
    hull_points: np.ndarray  # all the convex parts' vertices together, object frame, float64 (for judging)
    volume: float  # of the convex parts together, m^3
    parts: tuple[MeshPart, ...]  # the visual mesh, one part per colour
    center: np.ndarray  # the visual mesh's bounding-box centre, object frame


@functools.cache
def object_geometry(spec: ObjectSpec) -> ObjectGeometry:
    """`spec`'s geometry, built once per process: the hulls, the colour split and the smooth normals take
    ~0.15 s per object, which every scenario reset would otherwise pay again for the same objects."""
    hulls = object_collision(spec)
    collision = tuple(_read_only(h.vertices, np.float32) for h in hulls)
    hull_points = _read_only(np.concatenate([h.vertices for h in hulls]), np.float64)
    volume = sum(float(h.volume) for h in hulls)
    mesh = _painted(spec, hulls)
    lo, hi = mesh.bounds
    return ObjectGeometry(collision, hull_points, volume, mesh_parts(mesh), _read_only((lo + hi) / 2.0, np.float64))


def _read_only(a: np.ndarray, dtype: type) -> np.ndarray:
    out: np.ndarray = np.array(a, dtype)
    out.flags.writeable = False
    return out


def footprint_radius(spec: ObjectSpec) -> float:
    """Radius of the smallest origin-centred disc holding the object's outline: placement spacing for any yaw."""
    r = 0.0
    for seg in segments(spec):
        for hx, hy in (seg.bottom, seg.top):
            r = max(r, float(np.linalg.norm(_outline(seg.kind, hx, hy, seg.corner), axis=1).max()))
    return r


def split_by_color(mesh: trimesh.Trimesh) -> list[tuple[trimesh.Trimesh, tuple[float, float, float, float]]]:
    """One sub-mesh per face colour, with that colour as 0–1 RGBA.

    SAPIEN's `RenderShapeTriangleMesh` takes one material per mesh, so a face-coloured mesh is added as
    one render shape per colour.
    """
    colors = np.asarray(color_visuals(mesh).face_colors, np.uint8)
    uniq, inverse = np.unique(colors, axis=0, return_inverse=True)
    out = []
    for i, c in enumerate(uniq):
        faces = np.flatnonzero(inverse.ravel() == i)
        sub = mesh.submesh([faces], append=True, repair=False)
        if not isinstance(sub, trimesh.Trimesh):  # append=True joins the one face group into one mesh
            raise TypeError(f"submesh with append=True gave {type(sub).__name__}, not a Trimesh")
        r, g, b, a = (float(v) / 255.0 for v in c)
        out.append((sub, (r, g, b, a)))
    return out


# ----------------------------------------------------------------------------------------------- catalogue


def _grasp(shape: str, dimensions: tuple[float, float, float]) -> tuple[float, float]:
    """(grasp_height, grasp_width) for a top-down grasp: pads GRASP_DEPTH below the top, above the table."""
    h = dimensions[2]
    height = max(h - GRASP_DEPTH, min(PAD_HEIGHT / 2.0 + 0.005, h / 2.0))
    return height, grasp_width_at(shape_segments(shape, dimensions), height)


def grasp_width_at(segs: list[Segment], tcp_height: float) -> float:
    """Widest y extent of the segments over the pad span [tcp - PAD_HEIGHT / 2, tcp + PAD_HEIGHT / 2]."""
    lo, hi = tcp_height - PAD_HEIGHT / 2.0, tcp_height + PAD_HEIGHT / 2.0
    best = 0.0
    for s in segs:
        a, b = max(lo, s.z0), min(hi, s.z1)
        if a <= b:  # the extent is linear in z inside a segment: its maximum is at an end
            best = max(best, 2.0 * s.half_y_at(a), 2.0 * s.half_y_at(b))
    return best


def _make(
    name: str, seen: bool, shape: str, dims: tuple[float, float, float], body: Rgb, label: Rgb, cap: Rgb, mass: float
) -> ObjectSpec:
    gh, gw = _grasp(shape, dims)
    return ObjectSpec(name, seen, shape, dims, body, label, cap, mass, round(gh, 4), round(gw, 4))


# The paper's training objects (experiments, "Training data curation"), in its order. Sizes are typical retail
# packs; masses are filled packs, kept within what the friction grasps
# of docs/platform-notes.md ("SAPIEN on CPU") lifted reliably.
SEEN_OBJECTS: tuple[ObjectSpec, ...] = (
    _make("spice bottle", True, "spice_bottle", (0.045, 0.045, 0.115),
          (0.78, 0.42, 0.18), (0.95, 0.90, 0.75), (0.08, 0.08, 0.08), 0.09),
    _make("green coffee bag", True, "bag", (0.12, 0.05, 0.17),
          (0.10, 0.50, 0.20), (0.95, 0.85, 0.30), (0.04, 0.28, 0.10), 0.25),
    _make("mustard bottle", True, "squeeze_bottle", (0.065, 0.042, 0.20),
          (0.96, 0.80, 0.05), (0.10, 0.20, 0.70), (0.85, 0.15, 0.10), 0.30),
    _make("ketchup bottle", True, "squeeze_bottle", (0.06, 0.045, 0.19),
          (0.75, 0.04, 0.04), (0.97, 0.97, 0.93), (0.95, 0.95, 0.95), 0.35),
    _make("mayonnaise bottle", True, "squeeze_bottle", (0.072, 0.05, 0.18),
          (0.96, 0.93, 0.80), (0.15, 0.30, 0.75), (0.10, 0.25, 0.62), 0.35),
    _make("food can", True, "can", (0.066, 0.066, 0.11),
          (0.74, 0.74, 0.77), (0.20, 0.55, 0.75), (0.55, 0.55, 0.58), 0.40),
    _make("spam tin", True, "tin", (0.10, 0.06, 0.085),
          (0.10, 0.20, 0.55), (0.98, 0.80, 0.10), (0.70, 0.70, 0.72), 0.34),
    _make("green oil bottle", True, "bottle", (0.065, 0.065, 0.28),
          (0.20, 0.42, 0.12), (0.85, 0.70, 0.30), (0.12, 0.12, 0.12), 0.50),
)  # fmt: skip

# The paper's held-out objects (experiments, "Fine-grained language following on unseen objects"). The paper
# lists "green coffee bag" in both sets; the unseen one is made a visibly different brown bag.
UNSEEN_OBJECTS: tuple[ObjectSpec, ...] = (
    _make("brown coffee bag", False, "bag", (0.11, 0.055, 0.16),
          (0.55, 0.38, 0.22), (0.96, 0.96, 0.96), (0.30, 0.18, 0.10), 0.25),
    _make("orange coffee bag", False, "bag", (0.13, 0.05, 0.19),
          (0.95, 0.50, 0.08), (0.10, 0.10, 0.10), (0.62, 0.28, 0.04), 0.25),
    _make("white sauce bottle", False, "bottle", (0.06, 0.06, 0.20),
          (0.97, 0.97, 0.97), (0.10, 0.60, 0.30), (0.05, 0.40, 0.18), 0.30),
    _make("hoisin sauce bottle", False, "bottle", (0.055, 0.055, 0.18),
          (0.25, 0.12, 0.08), (0.80, 0.10, 0.10), (0.85, 0.65, 0.20), 0.40),
    _make("relish bottle", False, "squeeze_bottle", (0.065, 0.045, 0.17),
          (0.45, 0.62, 0.15), (0.96, 0.94, 0.82), (0.00, 0.42, 0.20), 0.30),
    _make("nutella jar", False, "jar", (0.07, 0.07, 0.105),
          (0.30, 0.15, 0.08), (0.85, 0.10, 0.10), (0.99, 0.99, 0.99), 0.45),
    _make("yellow oil bottle", False, "bottle", (0.07, 0.07, 0.30),
          (0.95, 0.85, 0.25), (0.80, 0.15, 0.10), (0.10, 0.45, 0.20), 0.50),
)  # fmt: skip

ALL_OBJECTS: dict[str, ObjectSpec] = {s.name: s for s in (*SEEN_OBJECTS, *UNSEEN_OBJECTS)}
SEEN_NAMES: tuple[str, ...] = tuple(s.name for s in SEEN_OBJECTS)
UNSEEN_NAMES: tuple[str, ...] = tuple(s.name for s in UNSEEN_OBJECTS)


def get_object(name: str) -> ObjectSpec:
    try:
        return ALL_OBJECTS[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; known: {', '.join(ALL_OBJECTS)}") from None


# ----------------------------------------------------------------------------------------------- backgrounds
# The paper's four background shifts (experiments, "Robustness to background changes"): a new tablecloth,
# a new backdrop, multi-coloured papers on the table, tablecloth + backdrop. Meshes are visual only; the
# table-lying ones stay below BACKGROUND_MAX_Z so objects resting at z = 0 sink in invisibly (if the world
# gives them collision, it should drop objects from BACKGROUND_MAX_Z instead).

BACKGROUNDS: tuple[str, ...] = ("none", "tablecloth", "backdrop", "papers", "tablecloth+backdrop")
BACKGROUND_MAX_Z = 0.002
TABLECLOTH_Z = 0.001
PAPER_Z0, PAPER_DZ = 0.0004, 0.0002  # papers are stacked a hair apart so overlaps do not z-fight
BACKDROP_DISTANCE = 2.0  # metres from the base camera, horizontally: past the bin and the workspace
BACKDROP_SIZE = (2.4, 1.8)  # width, height
BACKDROP_Z = (-0.75, 1.05)  # bottom, top: stands on the floor behind the table

_SATURATED: tuple[Rgb, ...] = (
    (0.90, 0.10, 0.10), (0.10, 0.35, 0.90), (0.10, 0.70, 0.20), (0.98, 0.80, 0.05), (0.95, 0.45, 0.05),
    (0.60, 0.15, 0.75), (0.95, 0.30, 0.60), (0.05, 0.70, 0.75), (0.55, 0.85, 0.10), (0.15, 0.15, 0.75),
)  # fmt: skip

CellColors = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _uniform(rgb: np.ndarray) -> CellColors:
    """One colour for every cell."""
    return lambda x, y: np.tile(rgb, (len(x), 1))


def _grid(width: float, height: float, cell: float, colors: CellColors) -> trimesh.Trimesh:
    """A flat width x height grid in local xy (centred, normal +z); colors(x, y) -> N x 3 (0–1) per cell."""
    nx, ny = max(1, round(width / cell)), max(1, round(height / cell))
    xs, ys = np.linspace(-width / 2, width / 2, nx + 1), np.linspace(-height / 2, height / 2, ny + 1)
    vx, vy = np.meshgrid(xs, ys, indexing="xy")
    verts = np.c_[vx.ravel(), vy.ravel(), np.zeros(vx.size)]
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    v00 = (j * (nx + 1) + i).ravel()
    v10, v01, v11 = v00 + 1, v00 + nx + 1, v00 + nx + 2
    faces = np.concatenate([np.c_[v00, v10, v11], np.c_[v00, v11, v01]])
    cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
    gx, gy = np.meshgrid(cx, cy, indexing="xy")
    rgb = np.asarray(colors(gx.ravel(), gy.ravel()), float)
    rgba = np.c_[np.round(255 * np.clip(rgb, 0, 1)), np.full(len(rgb), 255)].astype(np.uint8)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    color_visuals(mesh).face_colors = np.concatenate([rgba, rgba])
    return mesh


def _pick_colors(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [np.array(_SATURATED[i]) for i in rng.choice(len(_SATURATED), n, replace=False)]


def _cloth_pattern(rng: np.random.Generator) -> tuple[CellColors, float]:
    """A random gingham, checkerboard or floral pattern, and the grid cell size it needs."""
    kind = ("gingham", "check", "floral")[int(rng.integers(3))]
    c1, c2 = _pick_colors(rng, 2)
    white = np.array([0.97, 0.97, 0.95])
    if kind == "gingham":
        w = float(rng.uniform(0.03, 0.06))

        def gingham(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            n = ((np.floor(x / w) % 2 == 0).astype(int) + (np.floor(y / w) % 2 == 0).astype(int))[:, None]
            return np.where(n == 2, c1, np.where(n == 1, 0.5 * (c1 + white), white))

        return gingham, w / 2
    if kind == "check":
        w = float(rng.uniform(0.05, 0.09))

        def check(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            odd = ((np.floor(x / w) + np.floor(y / w)) % 2 == 1)[:, None]
            return np.where(odd, c1, c2)

        return check, w
    spacing = float(rng.uniform(0.10, 0.14))
    base, petal = 0.35 * c1 + 0.65 * white, c2
    centre = np.array([0.98, 0.85, 0.15])
    jitter = rng.uniform(-0.3, 0.3, (64, 64, 2)) * spacing

    def floral(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix, iy = np.floor(x / spacing).astype(int), np.floor(y / spacing).astype(int)
        fx = (ix + 0.5) * spacing + jitter[ix % 64, iy % 64, 0] * 0.5
        fy = (iy + 0.5) * spacing + jitter[ix % 64, iy % 64, 1] * 0.5
        dx, dy = x - fx, y - fy
        r, a = np.hypot(dx, dy), np.arctan2(dy, dx)
        petal_r = 0.018 + 0.014 * np.cos(5 * a)  # five-petal rose curve
        out = np.where((r < petal_r)[:, None], petal, base)
        return np.where((r < 0.009)[:, None], centre, out)

    return floral, 0.01


def _tablecloth(rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray]:
    colors, cell = _cloth_pattern(rng)
    w, h = layout.TABLE_X[1] - layout.TABLE_X[0], layout.TABLE_Y[1] - layout.TABLE_Y[0]
    mesh = _grid(w, h, cell, colors)
    mesh.metadata["name"] = "tablecloth"
    pose = np.eye(4)
    pose[:3, 3] = (sum(layout.TABLE_X) / 2, sum(layout.TABLE_Y) / 2, TABLECLOTH_Z)
    return mesh, pose


def backdrop_pose() -> np.ndarray:
    """Pose of the backdrop: upright, facing the base camera, BACKDROP_DISTANCE beyond its eye (horizontally)."""
    eye, target = layout.BASE_CAMERA_EYE, layout.BASE_CAMERA_TARGET
    d = np.array([target[0] - eye[0], target[1] - eye[1], 0.0])
    d /= np.linalg.norm(d)
    right = np.array([d[1], -d[0], 0.0])  # image right as the base camera sees it
    up = np.array([0.0, 0.0, 1.0])
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = right, up, np.cross(right, up)  # local +z faces the camera
    centre = np.array([eye[0], eye[1], 0.0]) + BACKDROP_DISTANCE * d
    pose[:3, 3] = (centre[0], centre[1], sum(BACKDROP_Z) / 2)
    return pose


def _backdrop(rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A painted scene (sky bands, sun, rolling hills, a few long-necked creatures) unlike a plain wall."""
    width, height = BACKDROP_SIZE
    z_bottom = BACKDROP_Z[0]
    skies = [np.array(c) for c in ((0.35, 0.60, 0.92), (0.50, 0.72, 0.95), (0.68, 0.84, 0.98))]
    hill_a, hill_b = np.array([0.20, 0.55, 0.18]), np.array([0.35, 0.68, 0.22])
    sun = np.array([0.99, 0.85, 0.20])
    creature = _pick_colors(rng, 1)[0] * 0.6
    sun_x, sun_z = rng.uniform(-0.8, 0.8), rng.uniform(0.55, 0.75)
    phase, freq = rng.uniform(0, 2 * np.pi, 2), rng.uniform(2.0, 4.0, 2)
    bodies = [(rng.uniform(-1.0, 1.0), rng.uniform(0.14, 0.2), rng.uniform(0.08, 0.12)) for _ in range(3)]

    def scene(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        z = y + z_bottom + height / 2  # world height of the cell
        band = np.clip(((z - 0.3) / 0.25).astype(int), 0, 2)
        out = np.stack(skies)[band]
        out = np.where((np.hypot(x - sun_x, z - sun_z) < 0.09)[:, None], sun, out)
        far = 0.22 + 0.05 * np.sin(freq[0] * x + phase[0])
        near = 0.12 + 0.05 * np.sin(freq[1] * x + phase[1])
        out = np.where((z < far)[:, None], hill_b, out)
        out = np.where((z < near)[:, None], hill_a, out)
        for bx, bz, s in bodies:
            body = ((x - bx) / s) ** 2 + ((z - bz) / (0.5 * s)) ** 2 < 1
            neck = (np.abs(x - bx - 0.8 * s) < 0.12 * s) & (z > bz) & (z < bz + 1.1 * s)
            head = np.hypot(x - bx - 0.95 * s, z - bz - 1.1 * s) < 0.22 * s
            legs = ((np.abs(x - bx - 0.45 * s) < 0.1 * s) | (np.abs(x - bx + 0.45 * s) < 0.1 * s)) & (
                (z < bz) & (z > bz - 0.9 * s)
            )
            out = np.where((body | neck | head | legs)[:, None], creature, out)
        return out

    mesh = _grid(width, height, 0.02, scene)
    mesh.metadata["name"] = "backdrop"
    return mesh, backdrop_pose()


def _papers(rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
    """5–8 saturated paper sheets spread over the workspace, kept off the bin."""
    n = int(rng.integers(5, 9))
    colors = [np.array(_SATURATED[i]) for i in rng.permutation(len(_SATURATED))]
    bx, by = layout.BIN_CENTER
    out: list[tuple[trimesh.Trimesh, np.ndarray]] = []
    for i in range(n):
        w, h = float(rng.uniform(0.12, 0.30)), float(rng.uniform(0.09, 0.21))
        for _ in range(100):
            x = rng.uniform(layout.WORKSPACE_X[0] - 0.08, layout.WORKSPACE_X[1] + 0.08)
            y = rng.uniform(layout.WORKSPACE_Y[0] - 0.08, layout.WORKSPACE_Y[1] + 0.04)
            reach = np.hypot(w, h) / 2  # bounding circle of the sheet vs the bin's rectangle
            gap_x = abs(x - bx) - BIN_SIZE[0] / 2
            gap_y = abs(y - by) - BIN_SIZE[1] / 2
            if np.hypot(max(gap_x, 0.0), max(gap_y, 0.0)) > reach:
                break
        else:  # pragma: no cover - the sampling box lies far from the bin
            raise RuntimeError("papers: could not keep a sheet off the bin")
        c = colors[i % len(colors)]
        mesh = _grid(w, h, max(w, h), _uniform(c))
        mesh.metadata["name"] = f"paper {i + 1}"
        yaw = rng.uniform(-np.pi, np.pi)
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        pose[:3, 3] = (x, y, PAPER_Z0 + i * PAPER_DZ)
        out.append((mesh, pose))
    return out


def background_meshes(name: str, rng: np.random.Generator) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
    """Visual meshes (face-coloured, local frame) with their 4x4 world poses for one background variant."""
    if name not in BACKGROUNDS:
        raise ValueError(f"unknown background {name!r}; known: {', '.join(BACKGROUNDS)}")
    parts: list[tuple[trimesh.Trimesh, np.ndarray]] = []
    if name in ("tablecloth", "tablecloth+backdrop"):
        parts.append(_tablecloth(rng))
    if name in ("backdrop", "tablecloth+backdrop"):
        parts.append(_backdrop(rng))
    if name == "papers":
        parts.extend(_papers(rng))
    return parts
