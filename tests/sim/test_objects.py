"""Grocery object catalogue, meshes, collision parts and backgrounds (no renderer needed)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from obeyed_core.robot.cell import BIN_SIZE
from obeyed_core.robot.gripper import GRIPPER_STROKE, PAD_HEIGHT
from obeyed_core.sim import layout
from obeyed_core.sim.objects import (
    ALL_OBJECTS,
    BACKGROUND_MAX_Z,
    BACKGROUNDS,
    BIN_NAME,
    SEEN_OBJECTS,
    UNSEEN_OBJECTS,
    ObjectSpec,
    background_meshes,
    footprint_radius,
    get_object,
    object_collision,
    object_mesh,
    role_rgb,
    shape_segments,
    split_by_color,
)
from obeyed_core.sim.scenarios import base_camera_look_at

PAPER_SEEN = [
    "spice bottle", "green coffee bag", "mustard bottle", "ketchup bottle",
    "mayonnaise bottle", "food can", "spam tin", "green oil bottle",
]  # fmt: skip
PAPER_UNSEEN_SHARED = [
    "orange coffee bag", "white sauce bottle", "hoisin sauce bottle", "relish bottle", "yellow oil bottle",
]  # fmt: skip
SPECS = list(ALL_OBJECTS.values())


def _rgba(rgb: tuple[float, float, float]) -> tuple[int, ...]:
    return (*(round(255 * c) for c in rgb), 255)


def test_catalogue_matches_the_paper() -> None:
    assert len(SEEN_OBJECTS) == 8 and len(UNSEEN_OBJECTS) == 7 and len(ALL_OBJECTS) == 15
    assert [s.name for s in SEEN_OBJECTS] == PAPER_SEEN
    unseen = [s.name for s in UNSEEN_OBJECTS]
    assert set(PAPER_UNSEEN_SHARED) <= set(unseen)
    assert any("nutella" in n for n in unseen)
    extra_bag = [n for n in unseen if "coffee bag" in n and n != "orange coffee bag"]
    assert len(extra_bag) == 1 and extra_bag[0] not in PAPER_SEEN  # its own name, not the seen green bag
    assert all(s.seen for s in SEEN_OBJECTS) and not any(s.seen for s in UNSEEN_OBJECTS)
    assert list(ALL_OBJECTS) == PAPER_SEEN + unseen  # fixed order: seen first
    assert BIN_NAME == "grey bin" and BIN_NAME not in ALL_OBJECTS


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_spec_is_physically_plausible(spec: ObjectSpec) -> None:
    assert 0.05 <= spec.mass <= 1.0
    assert spec.friction == 1.0
    assert 0.0 < spec.grasp_width <= 0.075 < GRIPPER_STROKE
    assert PAD_HEIGHT / 2 <= spec.grasp_height <= spec.height
    assert all(0.02 <= d <= 0.35 for d in spec.dimensions)
    for rgb in (spec.body_rgb, spec.label_rgb, spec.cap_rgb):
        assert len(rgb) == 3 and all(0.0 <= c <= 1.0 for c in rgb)
    assert spec.label_rgb != spec.body_rgb


def test_objects_are_tellable_apart_by_colour() -> None:
    for a, b in itertools.combinations(SPECS, 2):
        va = np.array([*a.body_rgb, *a.label_rgb, *a.cap_rgb])
        vb = np.array([*b.body_rgb, *b.label_rgb, *b.cap_rgb])
        assert np.linalg.norm(va - vb) > 0.25, (a.name, b.name)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_visual_mesh_geometry_and_colours(spec: ObjectSpec) -> None:
    mesh = object_mesh(spec)
    assert len(mesh.faces) > 100
    lo, hi = mesh.bounds
    np.testing.assert_allclose(hi - lo, spec.dimensions, atol=1e-6)
    np.testing.assert_allclose(lo[2], 0.0, atol=1e-9)  # origin at the bottom centre
    np.testing.assert_allclose((lo + hi)[:2], 0.0, atol=1e-9)
    colors = np.asarray(mesh.visual.face_colors)
    assert colors.shape == (len(mesh.faces), 4)
    want = {_rgba(role_rgb(spec, r)) for r in ("body", "label", "cap")}
    assert {tuple(int(v) for v in c) for c in np.unique(colors, axis=0)} == want
    label = np.all(colors == _rgba(spec.label_rgb), axis=1)
    share = mesh.area_faces[label].sum() / mesh.area
    assert 0.15 < share < 0.9  # a real band, neither a sliver nor the whole object
    cap = np.all(colors == _rgba(spec.cap_rgb), axis=1)
    assert mesh.triangles_center[cap][:, 2].max() > 0.9 * spec.height or spec.shape == "can"


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_collision_parts_are_convex_and_cover_the_mesh(spec: ObjectSpec) -> None:
    parts = object_collision(spec)
    assert len(parts) >= 3
    for p in parts:
        assert p.is_watertight and p.is_convex and p.is_winding_consistent and p.volume > 0
    union = trimesh.util.concatenate(parts)
    np.testing.assert_allclose(union.bounds, object_mesh(spec).bounds, atol=1e-6)
    stacked = sorted(parts, key=lambda p: p.bounds[0, 2])
    for a, b in itertools.pairwise(stacked):  # a stack without gaps: the object is one rigid piece
        assert b.bounds[0, 2] <= a.bounds[1, 2] + 1e-9


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_grasp_width_is_the_mesh_width_under_the_pads(spec: ObjectSpec) -> None:
    mesh = object_mesh(spec)
    widths = []
    for z in spec.grasp_height + np.linspace(-PAD_HEIGHT / 2, PAD_HEIGHT / 2, 41)[1:-1] + 1.3e-5:
        section = mesh.section(plane_origin=[0, 0, z], plane_normal=[0, 0, 1])
        assert section is not None
        widths.append(np.ptp(section.vertices[:, 1]))
    # Sampling can only miss the exact maximum between two samples (1 mm apart).
    assert max(widths) <= spec.grasp_width + 1e-4
    assert max(widths) >= spec.grasp_width - 2.5e-3


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_footprint_radius_is_the_outline_radius(spec: ObjectSpec) -> None:
    r = footprint_radius(spec)
    verts = object_mesh(spec).vertices
    np.testing.assert_allclose(r, np.linalg.norm(verts[:, :2], axis=1).max(), atol=1e-9)
    dx, dy, _ = spec.dimensions
    assert max(dx, dy) / 2 - 1e-9 <= r <= np.hypot(dx, dy) / 2 + 1e-9


def test_split_by_color_keeps_every_face() -> None:
    mesh = object_mesh(get_object("spam tin"))
    parts = split_by_color(mesh)
    assert len(parts) == 3
    assert sum(len(p.faces) for p, _ in parts) == len(mesh.faces)
    for part, rgba in parts:
        assert np.all(np.asarray(part.visual.face_colors)[:, :3] == np.round(np.array(rgba[:3]) * 255))
    np.testing.assert_allclose(sum(p.area for p, _ in parts), mesh.area)


def test_split_by_color_names_a_textured_mesh() -> None:
    mesh = trimesh.creation.box()
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.zeros((len(mesh.vertices), 2)))
    mesh.metadata["name"] = "crate"
    with pytest.raises(TypeError, match="'crate' has TextureVisuals, not face colours"):
        split_by_color(mesh)


def test_unknown_object_and_shape_raise() -> None:
    with pytest.raises(ValueError, match="unknown object"):
        get_object("banana")
    with pytest.raises(ValueError, match="unknown shape"):
        shape_segments("pyramid", (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="positive"):
        shape_segments("can", (0.1, 0.0, 0.1))


# ----------------------------------------------------------------------------------------------- backgrounds


def _world_vertices(mesh: trimesh.Trimesh, pose: np.ndarray) -> np.ndarray:
    return mesh.vertices @ pose[:3, :3].T + pose[:3, 3]


def test_background_parts_per_variant() -> None:
    names = {}
    for b in BACKGROUNDS:
        names[b] = [m.metadata["name"] for m, _ in background_meshes(b, np.random.default_rng(3))]
    assert names["none"] == []
    assert names["tablecloth"] == ["tablecloth"]
    assert names["backdrop"] == ["backdrop"]
    assert names["tablecloth+backdrop"] == ["tablecloth", "backdrop"]
    assert 5 <= len(names["papers"]) <= 8 and all(n.startswith("paper") for n in names["papers"])
    with pytest.raises(ValueError, match="unknown background"):
        background_meshes("jungle", np.random.default_rng(0))


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_table_backgrounds_are_flat_thin_and_patterned(seed: int) -> None:
    for name in ("tablecloth", "papers"):
        for mesh, pose in background_meshes(name, np.random.default_rng(seed)):
            z = _world_vertices(mesh, pose)[:, 2]
            assert z.min() > 0.0 and z.max() <= BACKGROUND_MAX_Z and np.ptp(z) < 1e-9
            assert np.all(mesh.face_normals @ pose[:3, :3].T @ [0, 0, 1] > 0.99)  # facing up
    cloth, pose = background_meshes("tablecloth", np.random.default_rng(seed))[0]
    assert len(np.unique(np.asarray(cloth.visual.face_colors), axis=0)) >= 2  # a pattern, not a plain sheet
    xy = _world_vertices(cloth, pose)[:, :2]
    assert xy[:, 0].min() <= layout.WORKSPACE_X[0] - 0.1 and xy[:, 0].max() >= layout.WORKSPACE_X[1] + 0.1
    assert xy[:, 1].min() <= layout.WORKSPACE_Y[0] - 0.1 and xy[:, 1].max() >= layout.BIN_CENTER[1]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_papers_are_saturated_and_off_the_bin(seed: int) -> None:
    papers = background_meshes("papers", np.random.default_rng(seed))
    heights = []
    for mesh, pose in papers:
        rgb = np.asarray(mesh.visual.face_colors)[0, :3] / 255
        assert rgb.max() - rgb.min() > 0.4
        v = _world_vertices(mesh, pose)
        heights.append(v[0, 2])
        bx, by = layout.BIN_CENTER
        inside = (np.abs(v[:, 0] - bx) < BIN_SIZE[0] / 2) & (np.abs(v[:, 1] - by) < BIN_SIZE[1] / 2)
        assert not inside.any()
        centre = v.mean(axis=0)
        assert layout.WORKSPACE_X[0] - 0.1 < centre[0] < layout.WORKSPACE_X[1] + 0.1
    assert len(set(heights)) == len(heights)  # stacked apart: overlapping sheets do not z-fight


def test_backdrop_stands_behind_the_workspace_facing_the_base_camera() -> None:
    mesh, pose = background_meshes("backdrop", np.random.default_rng(0))[0]
    assert len(np.unique(np.asarray(mesh.visual.face_colors), axis=0)) >= 4
    normal = pose[:3, :3] @ [0, 0, 1]
    assert abs(normal[2]) < 1e-9  # vertical
    eye = layout.BASE_CAMERA_EYE
    centre = pose[:3, 3]
    assert normal @ (eye - centre) > 0  # faces the camera
    # Every workspace / bin point lies on the camera's side of the backdrop plane.
    corners = [(x, y, 0.3) for x in layout.WORKSPACE_X for y in layout.WORKSPACE_Y]
    bx, by = layout.BIN_CENTER
    corners += [(bx + sx * BIN_SIZE[0] / 2, by + sy * BIN_SIZE[1] / 2, 0.1) for sx in (-1, 1) for sy in (-1, 1)]
    assert all(normal @ (np.array(c) - centre) > 0.05 for c in corners)
    # It fills the top of the base image: the image's top corners' rays hit it before anything else.
    K, T = base_camera_look_at()
    for u in (0.0, layout.IMAGE_SIZE[0]):
        ray = T[:3, :3] @ np.linalg.inv(K) @ [u, 0.0, 1.0]
        t = normal @ (centre - eye) / (normal @ ray)
        hit_local = np.linalg.inv(pose) @ np.r_[eye + t * ray, 1.0]
        w, h = mesh.extents[:2]
        assert t > 0 and abs(hit_local[0]) < w / 2 and abs(hit_local[1]) < h / 2


def test_backgrounds_are_deterministic_in_the_rng() -> None:
    def digest(seed: int) -> list[bytes]:
        out = []
        for m, p in background_meshes("tablecloth+backdrop", np.random.default_rng(seed)):
            out.append(np.asarray(m.visual.face_colors).tobytes() + p.tobytes())
        return out

    assert digest(7) == digest(7)
    assert digest(7) != digest(8)
    papers = [[p.tobytes() for _, p in background_meshes("papers", np.random.default_rng(s))] for s in (1, 2)]
    assert papers[0] != papers[1]
