"""Scene assembly for the SAPIEN world: the table, floor and bin, objects, background decorations, ids.

Instance segmentation uses STABLE ids that never change across frames or resets, remapped from SAPIEN's
per-scene entity ids through a lookup table:
  0 background (no hit), 1 table, 2 grey bin, 3 floor, 10+ arm links, 30+ gripper links,
  100 + index in ALL_OBJECTS for objects, 200+ background decorations (tablecloth, backdrop, papers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import sapien
import trimesh

from obeyed_core.robot.cell import BIN_SIZE, BIN_WALL
from obeyed_core.robot.geometry import ARM_LINK_NAMES, GRIPPER_LINK_NAMES
from obeyed_core.sim import layout
from obeyed_core.sim.objects import (
    ALL_OBJECTS,
    BIN_NAME,
    MeshPart,
    ObjectSpec,
    get_object,
    mesh_parts,
    object_geometry,
)
from obeyed_core.types import SegInfo, SegKind

#: Friction of the table and bin surfaces.
SURFACE_FRICTION = 0.8
SPAWN_LIFT = 0.002  # objects start this far above the table so no contact starts interpenetrated
FLOOR_Z = -0.75

# Stable segmentation ids (module docstring).
ID_BACKGROUND, ID_TABLE, ID_BIN, ID_FLOOR = 0, 1, 2, 3
ARM_ID0, GRIPPER_ID0, OBJECT_ID0 = 10, 30, 100
DECORATION_IDS: dict[str, tuple[int, SegKind]] = {
    "tablecloth": (200, "table"),
    "backdrop": (201, "background"),
    **{f"paper {i}": (209 + i, "table") for i in range(1, 17)},
}


def stable_segmentation_ids() -> dict[int, SegInfo]:
    """The full id -> (name, kind) map; identical for every world, frame and reset."""
    ids: dict[int, SegInfo] = {
        ID_BACKGROUND: SegInfo("background", "background"),
        ID_TABLE: SegInfo("table", "table"),
        ID_BIN: SegInfo(BIN_NAME, "bin"),
        ID_FLOOR: SegInfo("floor", "background"),
    }
    for i, name in enumerate(ARM_LINK_NAMES):
        ids[ARM_ID0 + i] = SegInfo(name, "robot_arm")
    for i, name in enumerate(GRIPPER_LINK_NAMES):
        ids[GRIPPER_ID0 + i] = SegInfo(name, "gripper")
    for i, name in enumerate(ALL_OBJECTS):
        ids[OBJECT_ID0 + i] = SegInfo(name, "object")
    for name, (sid, kind) in DECORATION_IDS.items():
        ids[sid] = SegInfo(name, kind)
    return ids


def object_id(name: str) -> int:
    """Stable segmentation id of an object name."""
    get_object(name)
    return OBJECT_ID0 + list(ALL_OBJECTS).index(name)


def segmentation_lut(ids: dict[int, int]) -> np.ndarray:
    """SAPIEN per-scene id -> stable id, as an array indexed by the per-scene id (unknown ids -> 0)."""
    lut = np.zeros(max(ids) + 1 if ids else 1, np.int32)
    for raw, stable in ids.items():
        lut[raw] = stable
    return lut


@dataclass
class ObjectState:
    """One object in the scene: its spec, its entity and what judging needs of its shape."""

    spec: ObjectSpec
    entity: sapien.Entity
    local_center: np.ndarray  # object-frame centre of its bounding box
    hull_points: np.ndarray  # object-frame collision vertices (N x 3), for the lowest point
    start_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def center_world(self) -> np.ndarray:
        T = self.entity.pose.to_transformation_matrix()
        return T[:3, :3] @ self.local_center + T[:3, 3]

    def lowest_z(self) -> float:
        """World height of the object's lowest point."""
        T = self.entity.pose.to_transformation_matrix()
        return float((self.hull_points @ T[:3, :3].T + T[:3, 3])[:, 2].min())


# ----------------------------------------------------------------------------------------------- helpers


def pose_from_matrix(T: np.ndarray) -> sapien.Pose:
    return sapien.Pose(np.asarray(T, np.float32))


def pose7(p: sapien.Pose) -> list[float]:
    return [float(v) for v in (*p.p, *p.q)]  # q is (w, x, y, z)


def render_shapes(parts: tuple[MeshPart, ...], *, roughness: float = 0.6) -> list[sapien.render.RenderShape]:
    """One render shape per part (a SAPIEN mesh has one material)."""
    shapes = []
    for part in parts:
        uvs = np.zeros((len(part.vertices), 2), np.float32)
        mat = sapien.render.RenderMaterial(base_color=list(part.rgba), roughness=roughness, metallic=0.0)
        shapes.append(sapien.render.RenderShapeTriangleMesh(part.vertices, part.faces, part.normals, uvs, mat))
    return shapes


#: Set when building a render-enabled scene failed: SAPIEN has been seen to segfault when a process tried
#: again after "failed to find a rendering device", so the decision is made once per process.
_RENDER_FAILURE: str | None = None


#: Renderer names that mean the pictures are rasterised on the CPU (Mesa's lavapipe reports "llvmpipe").
SOFTWARE_RENDERERS = ("llvmpipe", "lavapipe", "softpipe", "swiftshader")


def is_software_renderer(device_name: str) -> bool:
    """Whether a render device's name is one of the CPU rasterisers (no GPU draws for it)."""
    name = device_name.lower()
    return any(s in name for s in SOFTWARE_RENDERERS)


def new_scene() -> sapien.Scene:
    global _RENDER_FAILURE
    if _RENDER_FAILURE is not None:
        raise RuntimeError(_RENDER_FAILURE)
    try:
        return sapien.Scene()
    except RuntimeError as e:  # pragma: no cover - depends on the machine's Vulkan driver
        _RENDER_FAILURE = f"SAPIEN rendering is unavailable ({e}); run `obeyed doctor` for the fix"
        raise RuntimeError(_RENDER_FAILURE) from e


# ----------------------------------------------------------------------------------------------- building


def build_lights(scene: sapien.Scene, *, shadows: bool) -> None:
    scene.set_ambient_light([0.35, 0.35, 0.35])
    scene.add_directional_light([0.35, 0.25, -1.0], [0.95, 0.93, 0.9], shadow=shadows,
                                shadow_scale=2.0, shadow_map_size=2048)
    scene.add_directional_light([-0.5, -0.4, -0.7], [0.35, 0.35, 0.38])


def static_box_entity(scene: sapien.Scene, surface: sapien.physx.PhysxMaterial, name: str,
                      boxes: list[tuple[np.ndarray, np.ndarray]], rgba: list[float],
                      *, collide: bool = True, roughness: float = 0.7) -> sapien.Entity:
    """A static entity made of boxes (centre, half size) in its own frame at the world origin."""
    builder = scene.create_actor_builder()
    mat = sapien.render.RenderMaterial(base_color=rgba, roughness=roughness, metallic=0.0)
    for centre, half in boxes:
        pose = sapien.Pose(np.asarray(centre, np.float32))
        builder.add_box_visual(pose=pose, half_size=half, material=mat)
        if collide:
            builder.add_box_collision(pose=pose, half_size=half, material=surface)
    return builder.build_static(name=name)


def build_static(scene: sapien.Scene, surface: sapien.physx.PhysxMaterial
                 ) -> tuple[sapien.Entity, dict[int, int]]:
    """Table (top and legs), floor and bin; returns the bin entity and their per-scene -> stable ids."""
    tx, ty, th = layout.TABLE_X, layout.TABLE_Y, layout.TABLE_THICKNESS
    top = (np.array([sum(tx) / 2, sum(ty) / 2, -th / 2]),
           np.array([(tx[1] - tx[0]) / 2, (ty[1] - ty[0]) / 2, th / 2]))
    legs = [(np.array([x, y, (FLOOR_Z - th) / 2]), np.array([0.03, 0.03, (-th - FLOOR_Z) / 2]))
            for x in (tx[0] + 0.06, tx[1] - 0.06) for y in (ty[0] + 0.06, ty[1] - 0.06)]
    table = static_box_entity(scene, surface, "table", [top, *legs], [0.74, 0.62, 0.47, 1.0])
    floor_box = (np.array([0.4, 0.0, FLOOR_Z - 0.01]), np.array([4.0, 4.0, 0.01]))
    floor = static_box_entity(scene, surface, "floor", [floor_box], [0.32, 0.32, 0.34, 1.0])
    bx, by = layout.BIN_CENTER
    sx, sy, sz = BIN_SIZE
    w = BIN_WALL
    bin_boxes = [
        (np.array([0.0, 0.0, w / 2]), np.array([sx / 2, sy / 2, w / 2])),  # floor
        (np.array([(sx - w) / 2, 0.0, sz / 2]), np.array([w / 2, sy / 2, sz / 2])),
        (np.array([-(sx - w) / 2, 0.0, sz / 2]), np.array([w / 2, sy / 2, sz / 2])),
        (np.array([0.0, (sy - w) / 2, sz / 2]), np.array([sx / 2 - w, w / 2, sz / 2])),
        (np.array([0.0, -(sy - w) / 2, sz / 2]), np.array([sx / 2 - w, w / 2, sz / 2])),
    ]
    bin_entity = static_box_entity(scene, surface, BIN_NAME, bin_boxes, [0.52, 0.53, 0.55, 1.0], roughness=0.8)
    bin_entity.set_pose(sapien.Pose([bx, by, 0.0]))
    ids = {table.per_scene_id: ID_TABLE, floor.per_scene_id: ID_FLOOR, bin_entity.per_scene_id: ID_BIN}
    return bin_entity, ids


def add_object(scene: sapien.Scene, spec: ObjectSpec, x: float, y: float, yaw: float) -> ObjectState:
    """A dynamic object standing at (x, y) turned by yaw, its mass spread over its convex parts."""
    entity = sapien.Entity()
    entity.set_name(spec.name)
    body = sapien.physx.PhysxRigidDynamicComponent()
    geo = object_geometry(spec)
    material = sapien.physx.PhysxMaterial(spec.friction, spec.friction, 0.0)
    for vertices in geo.collision:
        shape = sapien.physx.PhysxCollisionShapeConvexMesh(vertices, np.ones(3, np.float32), material)
        shape.set_density(spec.mass / geo.volume)
        body.attach(shape)
    render = sapien.render.RenderBodyComponent()
    for rs in render_shapes(geo.parts):
        render.attach(rs)
    entity.add_component(body)
    entity.add_component(render)
    entity.set_pose(sapien.Pose([x, y, SPAWN_LIFT], [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]))
    scene.add_entity(entity)
    return ObjectState(spec, entity, geo.center, geo.hull_points)


def add_decoration(scene: sapien.Scene, mesh: trimesh.Trimesh, pose: np.ndarray) -> tuple[sapien.Entity, int]:
    """A render-only background mesh (tablecloth, backdrop, paper); returns its entity and stable id."""
    name = str(mesh.metadata.get("name", ""))
    if name not in DECORATION_IDS:
        raise ValueError(f"background mesh {name!r} has no stable segmentation id")
    entity = sapien.Entity()
    entity.set_name(name)
    render = sapien.render.RenderBodyComponent()
    for rs in render_shapes(mesh_parts(mesh), roughness=0.9):
        render.attach(rs)
    entity.add_component(render)
    entity.set_pose(pose_from_matrix(pose))
    scene.add_entity(entity)
    return entity, DECORATION_IDS[name][0]
