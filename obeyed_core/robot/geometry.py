"""The UR10e + gripper as solid primitives per link, and the URDF joint chain that poses them.

One geometry table drives everything: the URDF (visual meshes, collisions, inertias), the analytic link
poses and the capsules that label the robot in images, so they cannot drift apart.

URDF link i sits at DH frame i-1 followed by Rz(q_i) Tz(d_i), so joint i has origin
Tx(a_{i-1}) Rx(alpha_{i-1}) Tz(d_i) and axis z; because Rz and Tz commute, the chain reproduces
T = prod Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) exactly and wrist_3_link is the flange (tool0) frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh

from obeyed_core.robot.gripper import (
    FINGER_EFFORT,
    FINGER_STROKE,
    FINGER_TIP_Z,
    FINGER_VELOCITY,
    PAD_SIZE,
    PALM_Z,
    TCP_OFFSET,
)
from obeyed_core.robot.ur10e import (
    DH_A,
    DH_ALPHA,
    DH_D,
    EFFORT,
    ELBOW_OFFSET,
    JOINT_LIMITS,
    JOINT_NAMES,
    MAX_VELOCITY,
    SHOULDER_OFFSET,
    T_FLANGE_TCP,
    T_FLANGE_WRISTCAM,
    T_FLANGE_WRISTCAM_SAPIEN,
    WRISTCAM_OFFSET,
    check_q,
    rot_x,
    rot_z,
    transform,
)

#: Link masses, kg. Shoulder .. wrist 2 are the UR10e published link masses; base (4.0) and wrist 3 (0.615) are the ROS
#: ur_description values for the UR10e; the gripper totals ~0.93 kg like a 2F-85, plus ~0.07 kg of camera.
LINK_MASSES: dict[str, float] = {
    "base_link": 4.0,
    "shoulder_link": 7.369,
    "upper_arm_link": 13.051,
    "forearm_link": 3.989,
    "wrist_1_link": 2.1,
    "wrist_2_link": 1.98,
    "wrist_3_link": 0.615,
    "gripper_base_link": 0.855,
    "left_finger_link": 0.07,
    "right_finger_link": 0.07,
    "tcp_link": 0.001,
    "wrist_camera_link": 0.001,
}

ARM_LINK_NAMES: tuple[str, ...] = (
    "base_link",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
GRIPPER_LINK_NAMES: tuple[str, ...] = ("gripper_base_link", "left_finger_link", "right_finger_link")
#: Frame-only links (no geometry): the TCP and the wrist camera mount.
FRAME_LINK_NAMES: tuple[str, ...] = ("tcp_link", "wrist_camera_link")

# ----------------------------------------------------------------------------------------------------------
# Geometry table: primitives per link (link frame), shared by URDF, meshes, inertias and capsules
# ----------------------------------------------------------------------------------------------------------

Material = Literal["ur_grey", "ur_blue", "metal", "gripper", "pad", "camera"]
MATERIAL_RGBA: dict[str, tuple[float, float, float, float]] = {
    "ur_grey": (0.78, 0.79, 0.80, 1.0),
    "ur_blue": (0.42, 0.60, 0.78, 1.0),
    "metal": (0.58, 0.59, 0.61, 1.0),
    "gripper": (0.20, 0.20, 0.22, 1.0),
    "pad": (0.06, 0.06, 0.06, 1.0),
    "camera": (0.13, 0.13, 0.14, 1.0),
}


@dataclass(frozen=True, eq=False)
class Primitive:
    """A cylinder (along its local z, centred) or a box in a link frame.

    `collide` primitives become URDF collisions, carry the link's mass and are covered by capsules;
    the others (joint caps, the flange ring) are visual only.
    """

    kind: Literal["cylinder", "box"]
    T: np.ndarray  # link-from-primitive 4x4
    size: tuple[float, ...]  # cylinder: (radius, length); box: (sx, sy, sz)
    material: Material
    collide: bool = True

    @property
    def volume(self) -> float:
        if self.kind == "cylinder":
            r, length = self.size
            return math.pi * r * r * length
        return float(np.prod(self.size))

    def local_inertia(self, mass: float) -> np.ndarray:
        """Solid-body inertia about the primitive's centre, in its own axes."""
        if self.kind == "cylinder":
            r, length = self.size
            ixx = mass * (3 * r * r + length * length) / 12
            return np.diag([ixx, ixx, mass * r * r / 2])
        sx, sy, sz = self.size
        return np.diag([sy * sy + sz * sz, sx * sx + sz * sz, sx * sx + sy * sy]) * mass / 12

    def mesh(self) -> trimesh.Trimesh:
        if self.kind == "cylinder":
            m = trimesh.creation.cylinder(radius=self.size[0], height=self.size[1], sections=48)
        else:
            m = trimesh.creation.box(extents=self.size)
        m.apply_transform(self.T)
        return m


def _cyl(p0: Iterable[float], p1: Iterable[float], r: float, material: Material, collide: bool = True) -> Primitive:
    """A cylinder between two end-cap centres (axis-aligned or not)."""
    a, b = np.asarray(tuple(p0), float), np.asarray(tuple(p1), float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return Primitive("cylinder", transform(R, (a + b) / 2), (r, length), material, collide)


def _box(center: Iterable[float], size: tuple[float, float, float], material: Material,
         R: np.ndarray | None = None, collide: bool = True) -> Primitive:
    return Primitive("box", transform(R, center), size, material, collide)


def _link_geometry() -> dict[str, list[Primitive]]:
    """Realistic UR10e proportions: base r 0.095, shoulder/elbow housings r 0.075, upper arm r 0.06 tube,
    forearm r 0.045 tube, wrist drums r 0.045 (each link in its own URDF frame, see the module docstring)."""
    return {**_arm_geometry(), **_wrist_geometry(), **_gripper_geometry()}


def _arm_geometry() -> dict[str, list[Primitive]]:
    """Base, shoulder, upper arm and forearm: the housings at each joint and the tubes between them."""
    d1 = DH_D[0]
    a2, a3 = DH_A[1], DH_A[2]
    so, eo = SHOULDER_OFFSET, ELBOW_OFFSET
    base_top = 0.086
    g: dict[str, list[Primitive]] = {}
    g["base_link"] = [
        _cyl((0, 0, 0), (0, 0, base_top), 0.095, "ur_grey"),
        _cyl((0, 0, base_top), (0, 0, base_top + 0.006), 0.085, "ur_blue", collide=False),
    ]
    # Origin at the shoulder centre (height d1), z = joint 1 axis; the lift axis points along -y.
    g["shoulder_link"] = [
        _cyl((0, 0, base_top + 0.006 - d1), (0, 0, 0), 0.075, "ur_grey"),
        _cyl((0, 0.075, 0), (0, -(so - 0.065), 0), 0.075, "ur_grey"),
        _cyl((0, 0.075, 0), (0, 0.081, 0), 0.068, "ur_blue", collide=False),
    ]
    # Origin at the shoulder centre, z = lift axis, the elbow at x = a2 (< 0); the tube sits at z = so.
    g["upper_arm_link"] = [
        _cyl((0, 0, so - 0.065), (0, 0, so + 0.065), 0.075, "ur_grey"),
        _cyl((0, 0, so), (a2, 0, so), 0.06, "ur_grey"),
        _cyl((a2, 0, so - 0.065), (a2, 0, so + 0.065), 0.075, "ur_grey"),
        _cyl((0, 0, so + 0.065), (0, 0, so + 0.071), 0.068, "ur_blue", collide=False),
        _cyl((a2, 0, so + 0.065), (a2, 0, so + 0.071), 0.068, "ur_blue", collide=False),
    ]
    # Origin at the elbow on the DH plane, z = elbow axis, wrist 1 at x = a3; the tube sits at z = eo.
    g["forearm_link"] = [
        _cyl((0, 0, eo - 0.05), (0, 0, so - 0.065), 0.06, "ur_grey"),
        _cyl((0, 0, eo), (a3, 0, eo), 0.045, "ur_grey"),
        _cyl((0, 0, eo - 0.056), (0, 0, eo - 0.05), 0.054, "ur_blue", collide=False),
    ]
    return g


def _wrist_geometry() -> dict[str, list[Primitive]]:
    """The three wrist drums, each ending in a blue cap as on the real arm."""
    eo = ELBOW_OFFSET
    d4, d5, d6 = DH_D[3], DH_D[4], DH_D[5]
    g: dict[str, list[Primitive]] = {}
    # Origin on the wrist 1 axis where the wrist 2 axis (-y) crosses it, d4 from the DH plane.
    w1_end = eo - d4 - 0.05
    g["wrist_1_link"] = [
        _cyl((0, 0, w1_end), (0, 0, -0.03), 0.045, "ur_grey"),
        _cyl((0, 0, w1_end - 0.006), (0, 0, w1_end), 0.04, "ur_blue", collide=False),
    ]
    # Origin where the wrist 3 axis (+y) crosses the wrist 2 axis (z); wrist 1 axis at z = -d5.
    g["wrist_2_link"] = [
        _cyl((0, 0, -d5 - 0.045), (0, 0, -0.03), 0.045, "ur_grey"),
        _cyl((0, 0, -d5 - 0.051), (0, 0, -d5 - 0.045), 0.04, "ur_blue", collide=False),
    ]
    # The flange frame; the wrist 2 axis crosses at z = -d6.
    g["wrist_3_link"] = [
        _cyl((0, 0, -d6 - 0.045), (0, 0, -0.008), 0.045, "ur_grey"),
        _cyl((0, 0, -d6 - 0.051), (0, 0, -d6 - 0.045), 0.04, "ur_blue", collide=False),
        _cyl((0, 0, -0.008), (0, 0, 0), 0.0315, "metal", collide=False),
    ]
    return g


def _gripper_geometry() -> dict[str, list[Primitive]]:
    """The gripper in the flange frame (coupling, body, palm, the wrist camera), its two fingers, and the
    TCP and camera frames, which carry no geometry."""
    g: dict[str, list[Primitive]] = {}
    # Gripper base in the flange frame: coupling, body, palm housing the finger rails, the wrist camera.
    cam = T_FLANGE_WRISTCAM
    cam_body_center = cam[:3, 3] - 0.0125 * cam[:3, 2]  # a D435-like 90 x 25 x 25 mm body behind the lens
    g["gripper_base_link"] = [
        _cyl((0, 0, 0), (0, 0, 0.014), 0.0375, "gripper"),
        _cyl((0, 0, 0.014), (0, 0, 0.05), 0.042, "gripper"),
        _box((0, 0, (0.05 + PALM_Z) / 2), (0.055, 0.13, PALM_Z - 0.05), "gripper"),
        _box((-(0.0375 + WRISTCAM_OFFSET - 0.0125) / 2, 0, 0.006), (WRISTCAM_OFFSET - 0.0125 - 0.0375, 0.03, 0.012),
             "gripper"),
        _box(cam_body_center, (0.09, 0.025, 0.025), "camera", R=cam[:3, :3]),
    ]
    # Finger frames sit at the pad face centre (inner face at local y = 0); the left finger is on +y.
    finger_len = FINGER_TIP_Z - PALM_Z
    for name, side in (("left_finger_link", 1.0), ("right_finger_link", -1.0)):
        g[name] = [
            _box((0, side * PAD_SIZE[1] / 2, 0), PAD_SIZE, "pad"),
            _box((0, side * (PAD_SIZE[1] + 0.006), (FINGER_TIP_Z + PALM_Z) / 2 - TCP_OFFSET),
                 (0.022, 0.012, finger_len), "gripper"),
        ]
    g["tcp_link"] = []
    g["wrist_camera_link"] = []
    return g


LINK_GEOMETRY: dict[str, list[Primitive]] = _link_geometry()


@dataclass(frozen=True, eq=False)
class JointSpec:
    """One URDF joint: parent-from-joint origin, axis in the joint frame, limits."""

    name: str
    kind: Literal["revolute", "prismatic", "fixed"]
    parent: str
    child: str
    origin: np.ndarray  # 4x4
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0
    mimic: str | None = None


def _joint_specs() -> list[JointSpec]:
    links = ARM_LINK_NAMES
    joints: list[JointSpec] = []
    for i in range(6):
        a_prev = DH_A[i - 1] if i > 0 else 0.0
        alpha_prev = DH_ALPHA[i - 1] if i > 0 else 0.0
        origin = transform(p=(a_prev, 0, 0)) @ transform(rot_x(alpha_prev)) @ transform(p=(0, 0, DH_D[i]))
        joints.append(JointSpec(JOINT_NAMES[i], "revolute", links[i], links[i + 1], origin,
                                lower=float(JOINT_LIMITS[i, 0]), upper=float(JOINT_LIMITS[i, 1]),
                                effort=float(EFFORT[i]), velocity=float(MAX_VELOCITY[i])))
    joints.append(JointSpec("gripper_mount_joint", "fixed", "wrist_3_link", "gripper_base_link", np.eye(4)))
    for name, link, side in (("left_finger_joint", "left_finger_link", 1.0),
                             ("right_finger_joint", "right_finger_link", -1.0)):
        joints.append(JointSpec(name, "prismatic", "gripper_base_link", link,
                                transform(p=(0, side * FINGER_STROKE, TCP_OFFSET)), axis=(0.0, -side, 0.0),
                                lower=0.0, upper=FINGER_STROKE, effort=FINGER_EFFORT, velocity=FINGER_VELOCITY,
                                mimic="left_finger_joint" if side < 0 else None))
    joints.append(JointSpec("tcp_joint", "fixed", "gripper_base_link", "tcp_link", T_FLANGE_TCP))
    joints.append(JointSpec("wrist_camera_joint", "fixed", "gripper_base_link", "wrist_camera_link",
                            T_FLANGE_WRISTCAM_SAPIEN))
    return joints


JOINTS: list[JointSpec] = _joint_specs()


def link_poses(q6: np.ndarray, finger: float = 0.0) -> dict[str, np.ndarray]:
    """World pose (4x4) of every URDF link for arm angles q6 and finger joint position `finger` (both fingers).

    Mirrors the URDF chain joint by joint (not the DH product), so tests can hold the two against each other.
    """
    q = check_q(q6)
    poses: dict[str, np.ndarray] = {"base_link": np.eye(4)}
    for j in JOINTS:
        T = poses[j.parent] @ j.origin
        if j.kind == "revolute":
            T = T @ transform(rot_z(q[JOINT_NAMES.index(j.name)]))
        elif j.kind == "prismatic":
            T = T @ transform(p=np.asarray(j.axis) * finger)
        poses[j.child] = T
    return poses

