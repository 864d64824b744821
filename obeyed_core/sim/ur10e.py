"""The UR10e + gripper in SAPIEN: load the generated URDF and set the drives that make grasps hold.

The robot model itself (kinematics, geometry, the URDF) is `obeyed_core.robot`; this module is only what
SAPIEN needs on top. The drive settings are the ones that gave 160/160 friction lifts: finger drives in
force mode (stiffness 1e4, damping 300, 50 N) coupled by the URDF mimic (SAPIEN turns it into a fixed
tendon) and pad friction 1.0; the arm is PD-driven in force mode with the UR10e torque limits, gravity and
Coriolis compensated by the world through `set_qf`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sapien

from obeyed_core.robot.geometry import ARM_LINK_NAMES, FRAME_LINK_NAMES, GRIPPER_LINK_NAMES
from obeyed_core.robot.gripper import FINGER_JOINTS
from obeyed_core.robot.ur10e import EFFORT, JOINT_NAMES
from obeyed_core.robot.urdf import write_robot_assets

#: Finger drive: force mode, stiffness 1e4, damping 300, force limit 50 N (well under the 2F-85's 235 N,
#: enough to lift every object by friction without crushing its collision hull).
FINGER_STIFFNESS, FINGER_DAMPING, FINGER_FORCE_LIMIT = 1e4, 300.0, 50.0
#: Arm PD gains per joint (force mode, limits = UR10e efforts). Stiff enough that the TCP tracks a 10 Hz
#: joint-target stream within a few millimetres under gravity compensation.
ARM_STIFFNESS = np.array([2.0e5, 2.0e5, 1.0e5, 3.0e4, 3.0e4, 3.0e4])
ARM_DAMPING = np.array([2.0e4, 2.0e4, 1.0e4, 3.0e3, 3.0e3, 3.0e3])
#: Pad friction, static and dynamic (the objects' friction is 1.0 too).
PAD_FRICTION = 1.0
# Collision groups: shapes sharing a g2 bit and the same g3 id never collide, so no robot self-collision.
_ROBOT_GROUPS = [1, 1, 1, 7]


@dataclass(frozen=True, eq=False)
class SimRobot:
    """The loaded articulation and the handles the world drives and reads it through."""

    articulation: Any  # sapien.physx.PhysxArticulation
    links: dict[str, Any]  # link name -> PhysxArticulationLinkComponent
    arm_idx: np.ndarray  # indices of JOINT_NAMES in the articulation's qpos
    finger_idx: np.ndarray  # indices of FINGER_JOINTS in the articulation's qpos
    arm_joints: list[Any]
    finger_joints: list[Any]

    @property
    def tcp_link(self) -> Any:
        return self.links["tcp_link"]


def load_robot(scene: sapien.Scene, assets_dir: Path) -> SimRobot:
    """Write (if needed) and load the URDF into `scene`, root fixed at the world origin, drives set."""
    urdf = write_robot_assets(Path(assets_dir))
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    robot = loader.load(str(urdf))
    if robot is None:
        raise RuntimeError(f"SAPIEN could not load the robot URDF {urdf}")
    robot.set_name("ur10e")
    robot.set_root_pose(sapien.Pose())
    links = {link.name: link for link in robot.get_links()}
    missing = [n for n in (*ARM_LINK_NAMES, *GRIPPER_LINK_NAMES, *FRAME_LINK_NAMES) if n not in links]
    if missing:
        raise RuntimeError(f"robot URDF {urdf} lacks links {missing}")
    joints = {j.name: j for j in robot.get_active_joints()}
    names = [j.name for j in robot.get_active_joints()]
    rig = SimRobot(robot, links, np.array([names.index(n) for n in JOINT_NAMES]),
                   np.array([names.index(n) for n in FINGER_JOINTS]),
                   [joints[n] for n in JOINT_NAMES], [joints[n] for n in FINGER_JOINTS])
    _set_drives(rig)
    return rig


def _set_drives(rig: SimRobot) -> None:
    for j, kp, kd, f in zip(rig.arm_joints, ARM_STIFFNESS, ARM_DAMPING, EFFORT, strict=True):
        j.set_drive_properties(float(kp), float(kd), float(f), "force")
        j.set_friction(0.0)
    for j in rig.finger_joints:
        j.set_drive_properties(FINGER_STIFFNESS, FINGER_DAMPING, FINGER_FORCE_LIMIT, "force")
        j.set_friction(0.0)
    pad = sapien.physx.PhysxMaterial(PAD_FRICTION, PAD_FRICTION, 0.0)
    for link in rig.articulation.get_links():
        for shape in link.get_collision_shapes():
            shape.set_collision_groups(_ROBOT_GROUPS)
            shape.set_physical_material(pad)
