"""The SAPIEN UR10e tabletop world: one scene per process, reset per scenario, two cameras with ground truth.

Physics follows REFERENCE §8, the settings that gave 160/160 friction lifts: TGS, 20 position / 1 velocity
solver iterations, dt 1/250 s, pad and object friction 1.0, restitution 0, finger drives in force mode
(stiffness 1e4, damping 300, 50 N) coupled by the URDF mimic (a fixed tendon) and both driven to one target
ramped at 0.15 m/s. The arm is PD-driven with gravity / Coriolis compensation through `set_qf`.

Cameras render RGB, metric depth (0 = no hit) and instance segmentation remapped from SAPIEN's per-scene
entity ids to STABLE ids that never change across frames or resets:
  0 background (no hit), 1 table, 2 grey bin, 3 floor, 10+ arm links, 30+ gripper links,
  100 + index in ALL_OBJECTS for objects, 200+ background decorations (tablecloth, backdrop, papers).
`T_world_cam` is world-from-camera in the OpenCV convention (x right, y down, z forward).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import sapien
import trimesh

from obeyed_core.robot.cell import BIN_SIZE, BIN_WALL
from obeyed_core.robot.geometry import ARM_LINK_NAMES, GRIPPER_LINK_NAMES
from obeyed_core.robot.gripper import FINGER_STROKE
from obeyed_core.robot.ur10e import Q_HOME
from obeyed_core.sim import layout
from obeyed_core.sim.camera_model import base_camera_look_at
from obeyed_core.sim.objects import (
    ALL_OBJECTS,
    BIN_NAME,
    ObjectSpec,
    background_meshes,
    get_object,
    object_collision,
    object_mesh,
    split_by_color,
)
from obeyed_core.sim.scenarios import Scenario
from obeyed_core.sim.ur10e import load_robot
from obeyed_core.types import CameraFrame, Observation, SegInfo, SegKind

Shader = Literal["minimal", "default"]

# ----------------------------------------------------------------------------------------------- constants

CONTROL_PERIOD = 1.0 / layout.CONTROL_HZ
#: Finger target ramp speed, m/s (REFERENCE §8: closing ramped at ~0.15 m/s).
FINGER_RAMP_SPEED = 0.15
#: Friction of the table and bin surfaces.
SURFACE_FRICTION = 0.8
SETTLE_SECONDS = 0.3
SPAWN_LIFT = 0.002  # objects start this far above the table so no contact starts interpenetrated
#: An object counts as in the bin if its centre is in the bin's inner box and below rim + this margin.
BIN_RIM_MARGIN = 0.03
FLOOR_Z = -0.75
#: RGB of pixels where nothing was hit with the minimal shader (it clears to black; the default shader
#: shows its environment map, ~this grey).
SKY_RGB = np.array([168, 168, 170], np.uint8)

# Stable segmentation ids (module docstring).
ID_BACKGROUND, ID_TABLE, ID_BIN, ID_FLOOR = 0, 1, 2, 3
ARM_ID0, GRIPPER_ID0, OBJECT_ID0 = 10, 30, 100
DECORATION_IDS: dict[str, tuple[int, SegKind]] = {
    "tablecloth": (200, "table"),
    "backdrop": (201, "background"),
    **{f"paper {i}": (209 + i, "table") for i in range(1, 17)},
}

# SAPIEN camera axes (+x forward, +y left, +z up) expressed in OpenCV axes (x right, y down, z forward):
# T_world_cv = T_world_sapien @ _SAPIEN_FROM_CV.
_SAPIEN_FROM_CV = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)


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


# ----------------------------------------------------------------------------------------------- config


def default_assets_dir() -> Path:
    """Where generated robot assets are cached: $OBEYED_CACHE or ~/.cache/obeyed, then /robot."""
    root = os.environ.get("OBEYED_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "obeyed")
    return Path(root) / "robot"


@dataclass(frozen=True)
class WorldConfig:
    """How to build the world. `shader` "minimal" is ~2x faster than "default" (REFERENCE §8)."""

    width: int = layout.IMAGE_SIZE[0]
    height: int = layout.IMAGE_SIZE[1]
    shader: Shader = "minimal"
    shadows: bool = False
    timestep: float = 1.0 / 250.0
    fovy_deg: float = layout.FOVY_DEG
    assets_dir: Path | None = None
    settle_seconds: float = SETTLE_SECONDS

    def __post_init__(self) -> None:
        if self.shader not in ("minimal", "default"):
            raise ValueError(f"shader must be 'minimal' or 'default', got {self.shader!r}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"bad camera size {self.width} x {self.height}")
        if not 0.0 < self.timestep <= 0.02:
            raise ValueError(f"timestep must be in (0, 0.02] s, got {self.timestep}")
        if abs(CONTROL_PERIOD / self.timestep - round(CONTROL_PERIOD / self.timestep)) > 1e-6:
            raise ValueError(f"the control period {CONTROL_PERIOD} s must be a whole number of timesteps")


@dataclass(frozen=True)
class Evaluation:
    """Outcome of one episode as the world judges it; truthy when it succeeded."""

    success: bool
    in_bin: tuple[str, ...]
    reason: str

    def __bool__(self) -> bool:
        return self.success


@dataclass
class _ObjectState:
    spec: ObjectSpec
    entity: sapien.Entity
    local_center: np.ndarray  # object-frame centre of its bounding box
    hull_points: np.ndarray  # object-frame collision vertices (N x 3), for the lowest point
    start_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))


# ----------------------------------------------------------------------------------------------- helpers


def _pose_from_matrix(T: np.ndarray) -> sapien.Pose:
    return sapien.Pose(np.asarray(T, np.float32))


def _pose7(p: sapien.Pose) -> list[float]:
    return [float(v) for v in (*p.p, *p.q)]  # q is (w, x, y, z)


def _render_shapes(mesh: trimesh.Trimesh, *, roughness: float = 0.6) -> list[sapien.render.RenderShape]:
    """One render shape per face colour (a SAPIEN mesh has one material), split at sharp edges for shading."""
    shapes = []
    for sub, rgba in split_by_color(mesh):
        shaded = sub.smooth_shaded if len(sub.faces) < 20000 else sub
        verts = np.asarray(shaded.vertices, np.float32)
        faces = np.asarray(shaded.faces, np.uint32)
        normals = np.asarray(shaded.vertex_normals, np.float32)
        uvs = np.zeros((len(verts), 2), np.float32)
        mat = sapien.render.RenderMaterial(base_color=list(rgba), roughness=roughness, metallic=0.0)
        shapes.append(sapien.render.RenderShapeTriangleMesh(verts, faces, normals, uvs, mat))
    return shapes


#: Set when building a render-enabled scene failed: REFERENCE §8 saw a segfault when a process tried
#: again after "failed to find a rendering device", so the decision is made once per process.
_RENDER_FAILURE: str | None = None


def _new_scene() -> sapien.Scene:
    global _RENDER_FAILURE
    if _RENDER_FAILURE is not None:
        raise RuntimeError(_RENDER_FAILURE)
    try:
        return sapien.Scene()
    except RuntimeError as e:  # pragma: no cover - depends on the machine's Vulkan driver
        _RENDER_FAILURE = f"SAPIEN rendering is unavailable ({e}); run `obeyed doctor` for the fix"
        raise RuntimeError(_RENDER_FAILURE) from e


# ----------------------------------------------------------------------------------------------- the world


class SimWorld:
    """The tabletop world. Build one per process, then `reset(scenario)` for every episode.

    Control: `set_targets(target7)` (6 joint targets + gripper 0 open / 1 close), then `step_control()`
    advances one 0.1 s control period; joint targets are interpolated linearly inside the period (as a UR
    controller's servoj does) and the finger target is ramped at FINGER_RAMP_SPEED.
    """

    def __init__(self, config: WorldConfig | None = None) -> None:
        self.config = config or WorldConfig()
        cfg = self.config
        sapien.render.set_viewer_shader_dir(cfg.shader)
        # Colour read back as 8-bit unorm (the GPU rounds the same shading): 4x fewer bytes than float32
        # RGBA and no float -> uint8 conversion per frame. A process-wide setting, read at camera creation.
        sapien.render.set_picture_format("Color", "r8g8b8a8unorm")
        sapien.physx.set_scene_config(enable_tgs=True, bounce_threshold=2.0)
        sapien.physx.set_body_config(solver_position_iterations=20, solver_velocity_iterations=1)
        self.scene = _new_scene()
        self.scene.set_timestep(cfg.timestep)
        self._substeps = round(CONTROL_PERIOD / cfg.timestep)
        self._surface = sapien.physx.PhysxMaterial(SURFACE_FRICTION, SURFACE_FRICTION, 0.0)
        self._seg_ids = stable_segmentation_ids()
        self._static_ids: dict[int, int] = {}  # SAPIEN per_scene_id -> stable id (fixed entities)
        self._objects: dict[str, _ObjectState] = {}
        self._decorations: list[sapien.Entity] = []
        self._dynamic_ids: dict[int, int] = {}
        self._lut = np.zeros(1, np.int32)
        self.scenario: Scenario | None = None
        self.time = 0.0
        self._build_lights()
        self._build_static()
        self._build_robot()
        self._build_cameras()
        self._rebuild_lut()

    # ------------------------------------------------------------------------------------------- building
    def _build_lights(self) -> None:
        s = self.scene
        s.set_ambient_light([0.35, 0.35, 0.35])
        s.add_directional_light([0.35, 0.25, -1.0], [0.95, 0.93, 0.9], shadow=self.config.shadows,
                                shadow_scale=2.0, shadow_map_size=2048)
        s.add_directional_light([-0.5, -0.4, -0.7], [0.35, 0.35, 0.38])

    def _static_box_entity(self, name: str, boxes: list[tuple[np.ndarray, np.ndarray]], rgba: list[float],
                           *, collide: bool = True, roughness: float = 0.7) -> sapien.Entity:
        """A static entity made of boxes (centre, half size) in its own frame at the world origin."""
        builder = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=rgba, roughness=roughness, metallic=0.0)
        for centre, half in boxes:
            pose = sapien.Pose(np.asarray(centre, np.float32))
            builder.add_box_visual(pose=pose, half_size=half, material=mat)
            if collide:
                builder.add_box_collision(pose=pose, half_size=half, material=self._surface)
        return builder.build_static(name=name)

    def _build_static(self) -> None:
        tx, ty, th = layout.TABLE_X, layout.TABLE_Y, layout.TABLE_THICKNESS
        top = (np.array([sum(tx) / 2, sum(ty) / 2, -th / 2]),
               np.array([(tx[1] - tx[0]) / 2, (ty[1] - ty[0]) / 2, th / 2]))
        legs = [(np.array([x, y, (FLOOR_Z - th) / 2]), np.array([0.03, 0.03, (-th - FLOOR_Z) / 2]))
                for x in (tx[0] + 0.06, tx[1] - 0.06) for y in (ty[0] + 0.06, ty[1] - 0.06)]
        table = self._static_box_entity("table", [top, *legs], [0.74, 0.62, 0.47, 1.0])
        floor_box = (np.array([0.4, 0.0, FLOOR_Z - 0.01]), np.array([4.0, 4.0, 0.01]))
        floor = self._static_box_entity("floor", [floor_box], [0.32, 0.32, 0.34, 1.0])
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
        self.bin = self._static_box_entity(BIN_NAME, bin_boxes, [0.52, 0.53, 0.55, 1.0], roughness=0.8)
        self.bin.set_pose(sapien.Pose([bx, by, 0.0]))
        self._static_ids[table.per_scene_id] = ID_TABLE
        self._static_ids[floor.per_scene_id] = ID_FLOOR
        self._static_ids[self.bin.per_scene_id] = ID_BIN

    def _build_robot(self) -> None:
        rig = load_robot(self.scene, Path(self.config.assets_dir or default_assets_dir()))
        self.robot = rig.articulation
        self.links = rig.links
        self._arm_idx, self._finger_idx = rig.arm_idx, rig.finger_idx
        self._arm_joints, self._finger_joints = rig.arm_joints, rig.finger_joints
        for i, name in enumerate(ARM_LINK_NAMES):
            self._static_ids[self.links[name].entity.per_scene_id] = ARM_ID0 + i
        for i, name in enumerate(GRIPPER_LINK_NAMES):
            self._static_ids[self.links[name].entity.per_scene_id] = GRIPPER_ID0 + i
        self._tcp_link = rig.tcp_link
        self._arm_target = Q_HOME.copy()
        self._arm_prev = Q_HOME.copy()
        self._grip_cmd = 0.0
        self._finger_target = 0.0
        self._home_robot()

    def _build_cameras(self) -> None:
        self._cameras: dict[str, sapien.render.RenderCameraComponent] = {}
        self.set_camera_size(self.config.width, self.config.height)

    def set_camera_size(self, width: int, height: int) -> None:
        """(Re)create both cameras at width x height (same field of view); K follows."""
        if width <= 0 or height <= 0:
            raise ValueError(f"bad camera size {width} x {height}")
        if self._cameras:
            # scene.remove_camera() removes the camera's entity: for the wrist that is the robot link itself
            self.scene.remove_entity(self.base_camera.entity)
            self.wrist_camera.entity.remove_component(self.wrist_camera)
        self.config = replace(self.config, width=int(width), height=int(height))
        fovy = math.radians(self.config.fovy_deg)
        near, far = layout.CAMERA_NEAR, layout.CAMERA_FAR
        sapien.render.set_camera_shader_dir(self.config.shader)  # global in SAPIEN: read at camera creation
        self.base_camera = self.scene.add_camera("base", width, height, fovy, near, far)
        _, T_cv = base_camera_look_at()
        self.base_camera.entity.set_pose(_pose_from_matrix(T_cv @ np.linalg.inv(_SAPIEN_FROM_CV)))
        mount = self.links["wrist_camera_link"].entity
        self.wrist_camera = self.scene.add_mounted_camera("wrist", mount, sapien.Pose(), width, height, fovy,
                                                          near, far)
        self._cameras = {"base": self.base_camera, "wrist": self.wrist_camera}
        # OpenCV pixel indices name pixel centres, and SAPIEN's optical axis passes through the image
        # centre, i.e. between pixels (W - 1) / 2 and (H - 1) / 2 (checked against the Position picture).
        f = (height / 2.0) / math.tan(fovy / 2.0)
        self.K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])

    def _home_robot(self) -> None:
        qpos = np.zeros(self.robot.dof, np.float32)
        qpos[self._arm_idx] = Q_HOME
        self.robot.set_qpos(qpos)
        self.robot.set_qvel(np.zeros(self.robot.dof, np.float32))
        self._arm_target = Q_HOME.copy()
        self._arm_prev = Q_HOME.copy()
        self._grip_cmd = 0.0
        self._finger_target = 0.0
        self._apply_drive_targets(Q_HOME, np.zeros(6))

    # ------------------------------------------------------------------------------------------- scenario
    def reset(self, scenario: Scenario) -> None:
        """Clear the table, place the scenario's objects and background, home the robot, let things settle."""
        for st in self._objects.values():
            self.scene.remove_entity(st.entity)
        for e in self._decorations:
            self.scene.remove_entity(e)
        self._objects.clear()
        self._decorations.clear()
        self._dynamic_ids.clear()
        self.scenario = scenario
        for p in scenario.placements:
            self._add_object(get_object(p.name), p.x, p.y, p.yaw)
        rng = np.random.default_rng(scenario.seed)
        for mesh, pose in background_meshes(scenario.background, rng):
            self._add_decoration(mesh, pose)
        self._rebuild_lut()
        self._home_robot()
        self.time = 0.0
        for _ in range(round(self.config.settle_seconds / self.config.timestep)):
            self._physics_substep(Q_HOME, np.zeros(6))
        for st in self._objects.values():
            st.start_xyz = self._center_world(st)
        self.time = 0.0

    def _add_object(self, spec: ObjectSpec, x: float, y: float, yaw: float) -> None:
        if spec.name in self._objects:
            raise ValueError(f"scenario places {spec.name!r} twice")
        entity = sapien.Entity()
        entity.set_name(spec.name)
        body = sapien.physx.PhysxRigidDynamicComponent()
        parts = object_collision(spec)
        volume = sum(float(p.volume) for p in parts)
        material = sapien.physx.PhysxMaterial(spec.friction, spec.friction, 0.0)
        for part in parts:
            shape = sapien.physx.PhysxCollisionShapeConvexMesh(
                np.asarray(part.vertices, np.float32), np.ones(3, np.float32), material)
            shape.set_density(spec.mass / volume)
            body.attach(shape)
        render = sapien.render.RenderBodyComponent()
        mesh = object_mesh(spec)
        for rs in _render_shapes(mesh):
            render.attach(rs)
        entity.add_component(body)
        entity.add_component(render)
        entity.set_pose(sapien.Pose([x, y, SPAWN_LIFT], [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]))
        self.scene.add_entity(entity)
        lo, hi = mesh.bounds
        st = _ObjectState(spec, entity, (lo + hi) / 2.0, np.concatenate([p.vertices for p in parts]))
        self._objects[spec.name] = st
        self._dynamic_ids[entity.per_scene_id] = object_id(spec.name)

    def _add_decoration(self, mesh: trimesh.Trimesh, pose: np.ndarray) -> None:
        name = str(mesh.metadata.get("name", ""))
        if name not in DECORATION_IDS:
            raise ValueError(f"background mesh {name!r} has no stable segmentation id")
        entity = sapien.Entity()
        entity.set_name(name)
        render = sapien.render.RenderBodyComponent()
        for rs in _render_shapes(mesh, roughness=0.9):
            render.attach(rs)
        entity.add_component(render)
        entity.set_pose(_pose_from_matrix(pose))
        self.scene.add_entity(entity)
        self._decorations.append(entity)
        self._dynamic_ids[entity.per_scene_id] = DECORATION_IDS[name][0]

    def _rebuild_lut(self) -> None:
        ids = {**self._static_ids, **self._dynamic_ids}
        lut = np.zeros(max(ids) + 1 if ids else 1, np.int32)
        for raw, stable in ids.items():
            lut[raw] = stable
        self._lut = lut

    # ------------------------------------------------------------------------------------------- control
    def set_targets(self, target7: np.ndarray) -> None:
        """6 joint targets (rad) + gripper command (0 open, 1 close; >= 0.5 closes) for the next period."""
        t = np.asarray(target7, float).reshape(-1)
        if t.shape != (7,) or not np.all(np.isfinite(t)):
            raise ValueError(f"target must be 7 finite numbers (6 joints + gripper), got {target7!r}")
        self._arm_prev = self._arm_target.copy()
        self._arm_target = t[:6].copy()
        self._grip_cmd = 1.0 if t[6] >= 0.5 else 0.0

    def step_control(self) -> None:
        """Advance one control period (0.1 s) of physics substeps towards the last targets."""
        n = self._substeps
        vel = (self._arm_target - self._arm_prev) / CONTROL_PERIOD
        for i in range(n):
            self._physics_substep(self._arm_prev + (i + 1) / n * (self._arm_target - self._arm_prev), vel)
        self._arm_prev = self._arm_target.copy()

    def _apply_drive_targets(self, q: np.ndarray, dq: np.ndarray) -> None:
        for j, qi, vi in zip(self._arm_joints, q, dq, strict=True):
            j.set_drive_target(float(qi))
            j.set_drive_velocity_target(float(vi))
        for j in self._finger_joints:
            j.set_drive_target(float(self._finger_target))

    def _physics_substep(self, q: np.ndarray, dq: np.ndarray) -> None:
        dt = self.config.timestep
        goal = FINGER_STROKE if self._grip_cmd > 0.5 else 0.0
        step = FINGER_RAMP_SPEED * dt
        self._finger_target += float(np.clip(goal - self._finger_target, -step, step))
        self._apply_drive_targets(q, dq)
        self.robot.set_qf(self.robot.compute_passive_force(gravity=True, coriolis_and_centrifugal=True))
        self.scene.step()
        self.time += dt

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return self._substeps

    def step_physics(self) -> None:
        """One physics substep holding the current targets (for benchmarks)."""
        self._physics_substep(self._arm_target, np.zeros(6))

    # ------------------------------------------------------------------------------------------- state
    @property
    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos(), float)[self._arm_idx]

    @property
    def finger_positions(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos(), float)[self._finger_idx]

    @property
    def gripper_opening(self) -> float:
        """Distance between the pads, metres (2 x FINGER_STROKE when open)."""
        return float(2.0 * FINGER_STROKE - self.finger_positions.sum())

    @property
    def gripper_command(self) -> float:
        return self._grip_cmd

    @property
    def q(self) -> np.ndarray:
        """The paper's proprioception: 6 joint angles + binary gripper state (1 = commanded closed)."""
        return np.concatenate([self.joint_positions, [self._grip_cmd]])

    @property
    def bin_xy(self) -> tuple[float, float]:
        """Centre of the bin's floor, world x / y (where the expert drops what it carries)."""
        return float(layout.BIN_CENTER[0]), float(layout.BIN_CENTER[1])

    @property
    def tcp_pose(self) -> np.ndarray:
        """World-from-TCP 4x4 as simulated."""
        return self._tcp_link.entity_pose.to_transformation_matrix()

    @property
    def object_names(self) -> list[str]:
        return list(self._objects)

    def object_spec(self, name: str) -> ObjectSpec:
        return self._state(name).spec

    def _state(self, name: str) -> _ObjectState:
        try:
            return self._objects[name]
        except KeyError:
            raise KeyError(f"{name!r} is not in the world (objects: {', '.join(self._objects)})") from None

    def object_pose(self, name: str) -> np.ndarray:
        """World-from-object 4x4 (object origin: bottom centre)."""
        if name == BIN_NAME:
            return self.bin.pose.to_transformation_matrix()
        return self._state(name).entity.pose.to_transformation_matrix()

    def object_poses(self) -> dict[str, list[float]]:
        """name -> [x, y, z, qw, qx, qy, qz] in the world frame, the bin included."""
        out = {name: _pose7(st.entity.pose) for name, st in self._objects.items()}
        out[BIN_NAME] = _pose7(self.bin.pose)
        return out

    def _center_world(self, st: _ObjectState) -> np.ndarray:
        T = st.entity.pose.to_transformation_matrix()
        return T[:3, :3] @ st.local_center + T[:3, 3]

    def object_center(self, name: str) -> np.ndarray:
        return self._center_world(self._state(name))

    def object_displacement(self, name: str) -> float:
        """How far an object's centre has moved since the scene settled, metres."""
        st = self._state(name)
        return float(np.linalg.norm(self._center_world(st) - st.start_xyz))

    def object_lowest_z(self, name: str) -> float:
        """World height of the object's lowest point."""
        st = self._state(name)
        T = st.entity.pose.to_transformation_matrix()
        return float((st.hull_points @ T[:3, :3].T + T[:3, 3])[:, 2].min())

    def in_bin(self, name: str) -> bool:
        """Object centre inside the bin's inner box (x, y) and either below its rim + BIN_RIM_MARGIN or, for a
        tall object standing in it, with its lowest point inside the bin (below the rim by BIN_RIM_MARGIN):
        an object lying across the walls has neither."""
        c = self.object_center(name)
        bx, by = layout.BIN_CENTER
        sx, sy, sz = BIN_SIZE
        w = BIN_WALL
        if not (abs(c[0] - bx) <= sx / 2 - w and abs(c[1] - by) <= sy / 2 - w and c[2] > 0.0):
            return False
        return bool(c[2] <= sz + BIN_RIM_MARGIN or self.object_lowest_z(name) <= sz - BIN_RIM_MARGIN)

    def objects_in_bin(self) -> list[str]:
        return [n for n in self._objects if self.in_bin(n)]

    def evaluate(self, scenario: Scenario | None = None, *, abstained: bool = False) -> Evaluation:
        """Success: the target ends in the bin and no other object does. For a scenario without a target
        ("absent"): the policy abstained and nothing went into the bin."""
        scenario = scenario or self.scenario
        if scenario is None:
            raise RuntimeError("evaluate() before reset()")
        inside = tuple(self.objects_in_bin())
        if scenario.target is None:
            if inside:
                return Evaluation(False, inside, f"no target, but {', '.join(inside)} went into the bin")
            if not abstained:
                return Evaluation(False, inside, "no target, and the policy did not abstain")
            return Evaluation(True, inside, "abstained")
        others = [n for n in inside if n != scenario.target]
        if scenario.target not in inside:
            return Evaluation(False, inside, f"{scenario.target} is not in the bin")
        if others:
            return Evaluation(False, inside, f"{', '.join(others)} also went into the bin")
        return Evaluation(True, inside, "target in the bin")

    def segmentation_info(self) -> dict[int, SegInfo]:
        """The stable id -> SegInfo map (the same for every frame and reset)."""
        return dict(self._seg_ids)

    # ------------------------------------------------------------------------------------------- cameras
    def camera_pose(self, view: str) -> np.ndarray:
        """World-from-camera 4x4, OpenCV convention."""
        cam = self._cameras[view]
        return cam.get_global_pose().to_transformation_matrix().astype(float) @ _SAPIEN_FROM_CV

    def render(self) -> dict[str, CameraFrame]:
        """Render both cameras: RGB uint8, metric depth (0 = no hit), stable segmentation ids."""
        self.start_pictures()
        return {view: self.convert_pictures(view, *self.read_pictures(view)) for view in self._cameras}

    # The three stages of `render`, public so `obeyed bench sim` can time each one.
    def start_pictures(self) -> None:
        """Queue both cameras' pictures (the rasteriser runs while the caller goes on)."""
        self.scene.update_render()
        for cam in self._cameras.values():
            cam.take_picture()

    def read_pictures(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """Wait for `view`'s picture and read back colour (H x W x 4 uint8) and the geometry picture."""
        cam = self._cameras[view]
        color = cam.get_picture("Color")
        geometry = cam.get_picture("PositionSegmentation" if self.config.shader == "minimal" else "Position")
        if self.config.shader != "minimal":
            geometry = (geometry, cam.get_picture("Segmentation"))
        return color, geometry

    def convert_pictures(self, view: str, color: np.ndarray, geometry: Any) -> CameraFrame:
        """Pictures -> CameraFrame: RGB, metric depth and stable ids (numpy work only)."""
        if self.config.shader == "minimal":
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
        rgb = np.ascontiguousarray(color[..., :3]) if color.dtype == np.uint8 else \
            (np.clip(color[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        if self.config.shader == "minimal":
            rgb[~hit] = SKY_RGB
        lut = self._lut
        seg = np.take(lut, raw, mode="clip").astype(np.int32, copy=False)
        seg[raw >= len(lut)] = ID_BACKGROUND
        return CameraFrame(rgb=rgb, K=self.K.copy(), T_world_cam=self.camera_pose(view), depth=depth, seg=seg,
                           seg_ids=dict(self._seg_ids), stamp=self.time)

    def observe(self, instruction: str = "") -> Observation:
        """Render both views and read the proprioception."""
        frames = self.render()
        return Observation(base=frames["base"], wrist=frames["wrist"], q=self.q, instruction=instruction,
                           stamp=self.time)

