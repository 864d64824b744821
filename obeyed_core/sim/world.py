"""The SAPIEN UR10e tabletop world: one scene per process, reset per scenario, two cameras with ground truth.

Physics uses the settings that gave 160/160 friction lifts: TGS, 20 position / 1 velocity solver
iterations, dt 1/250 s, pad and object friction 1.0, restitution 0, the finger drives of `sim.ur10e`
(force mode, coupled by the URDF mimic) both driven to one target ramped at 0.15 m/s. The arm is PD-driven
with gravity / Coriolis compensation through `set_qf`.

`SimWorld` is the one entry point; the work is split by concern: `sim.scene` assembles the scene (table,
bin, objects, backgrounds, stable segmentation ids), `sim.ur10e` loads the robot, `sim.cameras` renders
and converts pictures, `sim.judge` decides what is in the bin and whether the episode succeeded. This
module holds the control loop and the state reads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import sapien
import trimesh

from obeyed_core.robot.geometry import ARM_LINK_NAMES, GRIPPER_LINK_NAMES
from obeyed_core.robot.gripper import FINGER_STROKE
from obeyed_core.robot.ur10e import Q_HOME
from obeyed_core.sim import cameras, judge, layout, scene
from obeyed_core.sim.judge import Evaluation
from obeyed_core.sim.objects import BIN_NAME, ObjectSpec, background_meshes, get_object
from obeyed_core.sim.scenarios import Scenario
from obeyed_core.sim.scene import ARM_ID0, GRIPPER_ID0, ObjectState, object_id
from obeyed_core.sim.ur10e import load_robot
from obeyed_core.types import CameraFrame, Observation, SegInfo

Shader = Literal["minimal", "default"]

CONTROL_PERIOD = 1.0 / layout.CONTROL_HZ
#: Finger target ramp speed, m/s: closing is ramped so the pads meet the object gently.
FINGER_RAMP_SPEED = 0.15
SETTLE_SECONDS = 0.3


def default_assets_dir() -> Path:
    """Where generated robot assets are cached: $OBEYED_CACHE or ~/.cache/obeyed, then /robot."""
    root = os.environ.get("OBEYED_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "obeyed")
    return Path(root) / "robot"


@dataclass(frozen=True)
class WorldConfig:
    """How to build the world. `shader` "minimal" renders about twice as fast as "default"."""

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
        self.scene = scene.new_scene()
        self.scene.set_timestep(cfg.timestep)
        self._substeps = round(CONTROL_PERIOD / cfg.timestep)
        self._surface = sapien.physx.PhysxMaterial(scene.SURFACE_FRICTION, scene.SURFACE_FRICTION, 0.0)
        self._seg_ids = scene.stable_segmentation_ids()
        self._static_ids: dict[int, int] = {}  # SAPIEN per_scene_id -> stable id (fixed entities)
        self._objects: dict[str, ObjectState] = {}
        self._decorations: list[sapien.Entity] = []
        self._dynamic_ids: dict[int, int] = {}
        self._lut = np.zeros(1, np.int32)
        self.scenario: Scenario | None = None
        self.time = 0.0
        scene.build_lights(self.scene, shadows=cfg.shadows)
        self.bin, static_ids = scene.build_static(self.scene, self._surface)
        self._static_ids.update(static_ids)
        self._build_robot()
        self._cameras: dict[str, Any] = {}
        self.base_camera: Any = None  # sapien.render.RenderCameraComponent, made by set_camera_size
        self.wrist_camera: Any = None
        self.set_camera_size(cfg.width, cfg.height)
        self._rebuild_lut()

    @property
    def render_device(self) -> str:
        """The name of the device that renders the cameras, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"."""
        return str(self.scene.render_system.device.name)

    @property
    def renders_in_software(self) -> bool:
        """Whether the cameras are rasterised on the CPU: this machine has no GPU that SAPIEN can use."""
        return scene.is_software_renderer(self.render_device)

    # ------------------------------------------------------------------------------------------- building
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
        self._home_robot()

    def set_camera_size(self, width: int, height: int) -> None:
        """(Re)create both cameras at width x height (same field of view); K follows."""
        if width <= 0 or height <= 0:
            raise ValueError(f"bad camera size {width} x {height}")
        if self._cameras:
            # scene.remove_camera() removes the camera's entity: for the wrist that is the robot link itself
            self.scene.remove_entity(self.base_camera.entity)
            self.wrist_camera.entity.remove_component(self.wrist_camera)
        self.config = replace(self.config, width=int(width), height=int(height))
        cams = cameras.make_cameras(self.scene, self.links["wrist_camera_link"].entity, width, height,
                                    self.config.fovy_deg, self.config.shader)
        self.base_camera, self.wrist_camera, self.K = cams.base, cams.wrist, cams.K
        self._cameras = cams.by_view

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
            st.start_xyz = st.center_world()
        self.time = 0.0

    def _add_object(self, spec: ObjectSpec, x: float, y: float, yaw: float) -> None:
        if spec.name in self._objects:
            raise ValueError(f"scenario places {spec.name!r} twice")
        st = scene.add_object(self.scene, spec, x, y, yaw)
        self._objects[spec.name] = st
        self._dynamic_ids[st.entity.per_scene_id] = object_id(spec.name)

    def _add_decoration(self, mesh: trimesh.Trimesh, pose: np.ndarray) -> None:
        entity, stable_id = scene.add_decoration(self.scene, mesh, pose)
        self._decorations.append(entity)
        self._dynamic_ids[entity.per_scene_id] = stable_id

    def _rebuild_lut(self) -> None:
        self._lut = scene.segmentation_lut({**self._static_ids, **self._dynamic_ids})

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

    def _state(self, name: str) -> ObjectState:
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
        out = {name: scene.pose7(st.entity.pose) for name, st in self._objects.items()}
        out[BIN_NAME] = scene.pose7(self.bin.pose)
        return out

    def object_center(self, name: str) -> np.ndarray:
        return self._state(name).center_world()

    def object_displacement(self, name: str) -> float:
        """How far an object's centre has moved since the scene settled, metres."""
        st = self._state(name)
        return float(np.linalg.norm(st.center_world() - st.start_xyz))

    def object_lowest_z(self, name: str) -> float:
        """World height of the object's lowest point."""
        return self._state(name).lowest_z()

    # ------------------------------------------------------------------------------------------- judging
    def in_bin(self, name: str) -> bool:
        """Whether the object counts as in the bin (`sim.judge.in_bin`)."""
        return judge.in_bin(self.object_center(name), self.object_lowest_z(name))

    def objects_in_bin(self) -> list[str]:
        return [n for n in self._objects if self.in_bin(n)]

    def evaluate(self, scenario: Scenario | None = None, *, abstained: bool = False) -> Evaluation:
        """Judge the episode now (`sim.judge.evaluate`): the target in the bin and nothing else, or, for a
        scenario without a target, an abstention with an empty bin."""
        scenario = scenario or self.scenario
        if scenario is None:
            raise RuntimeError("evaluate() before reset()")
        return judge.evaluate(scenario, tuple(self.objects_in_bin()), abstained=abstained)

    def segmentation_info(self) -> dict[int, SegInfo]:
        """The stable id -> SegInfo map (the same for every frame and reset)."""
        return dict(self._seg_ids)

    # ------------------------------------------------------------------------------------------- cameras
    def camera_pose(self, view: str) -> np.ndarray:
        """World-from-camera 4x4, OpenCV convention."""
        return cameras.camera_pose(self._cameras[view])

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

    def read_pictures(self, view: str) -> tuple[np.ndarray, Any]:
        """Wait for `view`'s picture and read back colour (H x W x 4 uint8) and the geometry picture."""
        return cameras.read_pictures(self._cameras[view], self.config.shader)

    def convert_pictures(self, view: str, color: np.ndarray, geometry: Any) -> CameraFrame:
        """Pictures -> CameraFrame: RGB, metric depth and stable ids (numpy work only)."""
        return cameras.convert_pictures(color, geometry, shader=self.config.shader, lut=self._lut, K=self.K,
                                        T_world_cam=self.camera_pose(view), seg_ids=self._seg_ids,
                                        stamp=self.time)

    def observe(self, instruction: str = "") -> Observation:
        """Render both views and read the proprioception."""
        frames = self.render()
        return Observation(base=frames["base"], wrist=frames["wrist"], q=self.q, instruction=instruction,
                           stamp=self.time)
