"""The UR10e arm with a Robotiq-2F-85-like gripper: DH kinematics, a generated URDF, and robot capsules.

SAPIEN ships no robot assets (REFERENCE §8), so the model is generated here from the UR10e DH table
(REFERENCE §7) and simple primitives of realistic size. One geometry table drives everything: the URDF
(visual meshes, collisions, inertias), the analytic link poses and the capsules that the tabletop segmenter
projects to label the robot in images, so they cannot drift apart.

Frames: the robot base frame is the world frame (origin on the table top, +x forward, +y left, z up) and
the DH base frame. URDF link i sits at DH frame i-1 followed by Rz(q_i) Tz(d_i), so joint i has origin
Tx(a_{i-1}) Rx(alpha_{i-1}) Tz(d_i) and axis z; because Rz and Tz commute, the chain reproduces
T = prod Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) exactly and wrist_3_link is the flange (tool0) frame.

Gripper coupling: right_finger_joint carries a URDF <mimic> of left_finger_joint. SAPIEN 3.0.3's loader
turns a mimic between two sibling joints into a fixed tendon (stiffness 1e5); other loaders may ignore
mimic, in which case drive both finger joints to the same target (REFERENCE §8: uncoupled fingers let a
grasped object drift ~1 cm).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh

from obeyed_core import atomic

# ----------------------------------------------------------------------------------------------------------
# Joints and DH parameters
# ----------------------------------------------------------------------------------------------------------

JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
FINGER_JOINTS: tuple[str, str] = ("left_finger_joint", "right_finger_joint")
#: Travel of each finger, metres: 0 = open (85 mm between the pads) .. FINGER_STROKE = closed (REFERENCE §7).
FINGER_STROKE = 0.0425

# UR10e standard DH (REFERENCE §7).
DH_D = np.array([0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655])
DH_A = np.array([0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])
# Lateral offsets of the upper-arm and forearm tubes from the DH plane (REFERENCE §7, ROS description).
SHOULDER_OFFSET = 0.1762
ELBOW_OFFSET = 0.0393

# Joint limits: +-360 deg, elbow +-180 deg for planning (REFERENCE §7).
JOINT_LIMITS = np.array(
    [[-2 * math.pi, 2 * math.pi]] * 2 + [[-math.pi, math.pi]] + [[-2 * math.pi, 2 * math.pi]] * 3
)
# 120 deg/s for joints 1-2, 180 deg/s for joints 3-6 (REFERENCE §7).
MAX_VELOCITY = np.radians([120.0, 120.0, 180.0, 180.0, 180.0, 180.0])
EFFORT = np.array([330.0, 330.0, 150.0, 56.0, 56.0, 56.0])  # N m (REFERENCE §7)

# Finger drive limits written to the URDF. The world helper sets its own force-mode drive (REFERENCE §8:
# 50 N force limit, target ramped at ~0.15 m/s); 235 N is the 2F-85 datasheet maximum grip force.
FINGER_EFFORT = 235.0
FINGER_VELOCITY = 0.15

#: Link masses, kg. Shoulder .. wrist 2 from REFERENCE §7; base (4.0) and wrist 3 (0.615) are the ROS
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

URDF_NAME = "ur10e_2f85.urdf"

# ----------------------------------------------------------------------------------------------------------
# Small transform helpers
# ----------------------------------------------------------------------------------------------------------


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _tf(R: np.ndarray | None = None, p: Iterable[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = np.asarray(tuple(p), dtype=float)
    return T


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _check_q(q6: np.ndarray) -> np.ndarray:
    q = np.asarray(q6, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"expected 6 joint angles, got shape {q.shape}")
    return q


def fk_dh_frames(q6: np.ndarray) -> np.ndarray:
    """DH frames 0..6 in the base frame, shape (7, 4, 4); frame 6 is the flange (tool0)."""
    q = _check_q(q6)
    frames = np.empty((7, 4, 4))
    frames[0] = np.eye(4)
    for i in range(6):
        frames[i + 1] = frames[i] @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
    return frames


def fk_dh(q6: np.ndarray) -> np.ndarray:
    """Base-from-flange (tool0) pose, 4x4, by the standard UR10e DH chain."""
    q = _check_q(q6)
    T = dh_transform(q[0], DH_D[0], DH_A[0], DH_ALPHA[0])
    for i in range(1, 6):
        T = T @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
    return T


# ----------------------------------------------------------------------------------------------------------
# Gripper and wrist camera frames
# ----------------------------------------------------------------------------------------------------------

#: Flange to TCP along the approach axis: ~14 mm coupling + 2F-85 body, TCP between the pad centres.
TCP_OFFSET = 0.15
T_FLANGE_TCP = _tf(p=(0.0, 0.0, TCP_OFFSET))
T_TCP_FLANGE = np.linalg.inv(T_FLANGE_TCP)

PAD_SIZE = (0.02, 0.006, 0.04)  # x (width), y (thickness), z (length along the approach): 2 x 4 cm face
PALM_Z = 0.105  # flange-frame z of the palm face, where the fingers leave the gripper body
FINGER_TIP_Z = TCP_OFFSET + PAD_SIZE[2] / 2  # the pads end at the finger tips

#: Wrist camera: beside the coupling, 8.5 cm off the flange axis on the flange -x side, tilted 12 deg
#: inward so the finger tips sit near the image bottom and the table under the gripper is in view.
WRISTCAM_OFFSET = 0.085
WRISTCAM_HEIGHT = 0.01  # along the flange z (approach) axis
WRISTCAM_TILT_DEG = 12.0


def _wristcam_pose() -> np.ndarray:
    t = math.radians(WRISTCAM_TILT_DEG)
    z_cam = np.array([math.sin(t), 0.0, math.cos(t)])  # forward: approach axis tilted towards the axis
    y_cam = np.array([math.cos(t), 0.0, -math.sin(t)])  # image down: towards the fingers
    x_cam = np.cross(y_cam, z_cam)  # image right = flange -y
    return _tf(np.column_stack([x_cam, y_cam, z_cam]), (-WRISTCAM_OFFSET, 0.0, WRISTCAM_HEIGHT))


#: Flange-from-wrist-camera in the OpenCV convention (x right, y down, z forward).
T_FLANGE_WRISTCAM = _wristcam_pose()
#: OpenCV camera from SAPIEN camera axes (SAPIEN: +x forward, +y left, +z up; REFERENCE §8):
#: x_sapien = z_cv, y_sapien = -x_cv, z_sapien = -y_cv. wrist_camera_link = T_FLANGE_WRISTCAM @ this.
T_CV_SAPIENCAM = _tf(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))
T_FLANGE_WRISTCAM_SAPIEN = T_FLANGE_WRISTCAM @ T_CV_SAPIENCAM


def fk_tcp(q6: np.ndarray) -> np.ndarray:
    """Base-from-TCP pose, 4x4 (TCP between the finger pads, z along the approach)."""
    return fk_dh(q6) @ T_FLANGE_TCP


def fk_wristcam(q6: np.ndarray) -> np.ndarray:
    """Base-from-wrist-camera pose, 4x4, OpenCV convention (what CameraFrame.T_world_cam holds)."""
    return fk_dh(q6) @ T_FLANGE_WRISTCAM


#: Home: TCP at (0.55, -0.05, 0.40) pointing straight down, fingers closing along world y, flange x pointing
#: back at the robot so the wrist camera (flange -x side) sits in front of the gripper and its image has
#: world forward up and world right right; elbow up, wrist 2 at -90 deg as in the usual UR home. From
#: obeyed_core.sim.ik.solve_ik(tcp_pose((0.55, -0.05, 0.40), pi / 2), q_init ~ this branch); at this pose
#: the wrist camera sees the table from x ~ 0.28 (image bottom) to x ~ 0.72 (top), y ~ -0.34 .. 0.24.
Q_HOME = np.array([2.7301220652, -1.8304964214, 2.0175789159, -1.7578788213, -1.5707963268, 1.1593257384])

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
    return Primitive("cylinder", _tf(R, (a + b) / 2), (r, length), material, collide)


def _box(center: Iterable[float], size: tuple[float, float, float], material: Material,
         R: np.ndarray | None = None, collide: bool = True) -> Primitive:
    return Primitive("box", _tf(R, center), size, material, collide)


def _link_geometry() -> dict[str, list[Primitive]]:
    """Realistic UR10e proportions: base r 0.095, shoulder/elbow housings r 0.075, upper arm r 0.06 tube,
    forearm r 0.045 tube, wrist drums r 0.045 (each link in its own URDF frame, see the module docstring)."""
    d1, _, _, d4, d5, d6 = DH_D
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
        origin = _tf(p=(a_prev, 0, 0)) @ _tf(_rot_x(alpha_prev)) @ _tf(p=(0, 0, DH_D[i]))
        joints.append(JointSpec(JOINT_NAMES[i], "revolute", links[i], links[i + 1], origin,
                                lower=float(JOINT_LIMITS[i, 0]), upper=float(JOINT_LIMITS[i, 1]),
                                effort=float(EFFORT[i]), velocity=float(MAX_VELOCITY[i])))
    joints.append(JointSpec("gripper_mount_joint", "fixed", "wrist_3_link", "gripper_base_link", np.eye(4)))
    for name, link, side in (("left_finger_joint", "left_finger_link", 1.0),
                             ("right_finger_joint", "right_finger_link", -1.0)):
        joints.append(JointSpec(name, "prismatic", "gripper_base_link", link,
                                _tf(p=(0, side * FINGER_STROKE, TCP_OFFSET)), axis=(0.0, -side, 0.0),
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
    q = _check_q(q6)
    poses: dict[str, np.ndarray] = {"base_link": np.eye(4)}
    for j in JOINTS:
        T = poses[j.parent] @ j.origin
        if j.kind == "revolute":
            T = T @ _tf(_rot_z(q[JOINT_NAMES.index(j.name)]))
        elif j.kind == "prismatic":
            T = T @ _tf(p=np.asarray(j.axis) * finger)
        poses[j.child] = T
    return poses


# ----------------------------------------------------------------------------------------------------------
# Capsules (for the tabletop segmenter)
# ----------------------------------------------------------------------------------------------------------

CAPSULE_MARGIN = 0.005  # metres added to every radius, on top of 5 %: labels err towards "robot"


@dataclass(frozen=True, eq=False)
class RobotCapsule:
    """A world-frame capsule covering one collision primitive of a robot link."""

    link: str
    kind: Literal["robot_arm", "gripper"]
    p0: np.ndarray  # (3,)
    p1: np.ndarray  # (3,)
    radius: float


def _primitive_segment(p: Primitive) -> tuple[np.ndarray, np.ndarray, float]:
    """Segment (primitive frame endpoints) and radius of a capsule enclosing the primitive."""
    if p.kind == "cylinder":
        r, length = p.size
        return np.array([0, 0, -length / 2]), np.array([0, 0, length / 2]), r
    sizes = np.asarray(p.size)
    k = int(np.argmax(sizes))
    others = np.delete(sizes, k)
    e = np.zeros(3)
    e[k] = sizes[k] / 2
    return -e, e, float(np.linalg.norm(others)) / 2


def _local_capsules() -> dict[str, list[tuple[np.ndarray, np.ndarray, float]]]:
    out: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] = {}
    for link, prims in LINK_GEOMETRY.items():
        caps = []
        for p in prims:
            if not p.collide:
                continue
            a, b, r = _primitive_segment(p)
            caps.append((p.T[:3, :3] @ a + p.T[:3, 3], p.T[:3, :3] @ b + p.T[:3, 3], r * 1.05 + CAPSULE_MARGIN))
        out[link] = caps
    return out


_LOCAL_CAPSULES = _local_capsules()


def robot_capsules(q6: np.ndarray, gripper_opening: float = 0.0) -> list[RobotCapsule]:
    """Capsules covering arm and gripper in the world, each tagged with its link and ground-truth kind.

    `gripper_opening` is the finger joint position in metres, as in FINGER_JOINTS: 0 = fully open (the
    default, the widest and so the conservative choice) .. FINGER_STROKE = closed.
    """
    poses = link_poses(q6, float(np.clip(gripper_opening, 0.0, FINGER_STROKE)))
    out: list[RobotCapsule] = []
    for link in ARM_LINK_NAMES + GRIPPER_LINK_NAMES:
        T = poses[link]
        kind: Literal["robot_arm", "gripper"] = "robot_arm" if link in ARM_LINK_NAMES else "gripper"
        for a, b, r in _LOCAL_CAPSULES[link]:
            out.append(RobotCapsule(link, kind, T[:3, :3] @ a + T[:3, 3], T[:3, :3] @ b + T[:3, 3], r))
    return out


def link_capsules(q6: np.ndarray, gripper_opening: float = 0.0) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(p0, p1, radius) world capsules covering arm and gripper, for projecting the robot into images.

    `gripper_opening` is the finger joint position (m): 0 = open .. FINGER_STROKE = closed. robot_capsules
    gives the same capsules tagged with link name and kind (robot_arm / gripper).
    """
    return [(c.p0, c.p1, c.radius) for c in robot_capsules(q6, gripper_opening)]


# ----------------------------------------------------------------------------------------------------------
# URDF + meshes
# ----------------------------------------------------------------------------------------------------------


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-9:  # gimbal lock: put everything into roll
        return math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _num(x: float) -> str:
    v = float(x)
    return "0" if abs(v) < 1e-15 else f"{v:.12g}"


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(v) for v in _rpy(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _mass_properties(link: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia (about the COM, link axes) from the link's solid primitives."""
    mass = LINK_MASSES[link]
    prims = [p for p in LINK_GEOMETRY[link] if p.collide]
    if not prims:  # frame-only links: a token mass so the articulation stays well posed
        return mass, np.zeros(3), np.eye(3) * 1e-7
    vols = np.array([p.volume for p in prims])
    masses = mass * vols / vols.sum()
    com = sum(m * p.T[:3, 3] for m, p in zip(masses, prims, strict=True)) / mass
    inertia = np.zeros((3, 3))
    for m, p in zip(masses, prims, strict=True):
        R, c = p.T[:3, :3], p.T[:3, 3] - com
        inertia += R @ p.local_inertia(m) @ R.T + m * (c @ c * np.eye(3) - np.outer(c, c))
    return mass, com, inertia


def _mesh_bytes(prims: list[Primitive]) -> bytes:
    mesh = trimesh.util.concatenate([p.mesh() for p in prims])
    return trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False).encode()


def _shape_xml(p: Primitive) -> str:
    if p.kind == "cylinder":
        geom = f'<cylinder radius="{_num(p.size[0])}" length="{_num(p.size[1])}"/>'
    else:
        geom = f'<box size="{" ".join(_num(s) for s in p.size)}"/>'
    return f"{_origin(p.T)}<geometry>{geom}</geometry>"


def _build_files() -> tuple[str, dict[str, bytes]]:
    """URDF text and mesh files (relative path -> bytes), deterministic for the same code."""
    meshes: dict[str, bytes] = {}
    lines = ['<?xml version="1.0"?>', '<robot name="ur10e_2f85">']
    for name, rgba in MATERIAL_RGBA.items():
        lines.append(f'  <material name="{name}"><color rgba="{" ".join(_num(c) for c in rgba)}"/></material>')
    for link, prims in LINK_GEOMETRY.items():
        lines.append(f'  <link name="{link}">')
        mass, com, inertia = _mass_properties(link)
        lines.append(f'    <inertial><origin xyz="{" ".join(_num(v) for v in com)}" rpy="0 0 0"/>'
                     f'<mass value="{_num(mass)}"/>'
                     f'<inertia ixx="{_num(inertia[0, 0])}" ixy="{_num(inertia[0, 1])}" ixz="{_num(inertia[0, 2])}"'
                     f' iyy="{_num(inertia[1, 1])}" iyz="{_num(inertia[1, 2])}" izz="{_num(inertia[2, 2])}"/>'
                     "</inertial>")
        for material in MATERIAL_RGBA:
            group = [p for p in prims if p.material == material]
            if not group:
                continue
            rel = f"meshes/{link}_{material}.obj"
            meshes[rel] = _mesh_bytes(group)
            lines.append(f'    <visual name="{link}_{material}"><origin xyz="0 0 0" rpy="0 0 0"/>'
                         f'<geometry><mesh filename="{rel}"/></geometry><material name="{material}"/></visual>')
        for p in prims:
            if p.collide:
                lines.append(f"    <collision>{_shape_xml(p)}</collision>")
        lines.append("  </link>")
    for j in JOINTS:
        lines.append(f'  <joint name="{j.name}" type="{j.kind}">')
        lines.append(f'    <parent link="{j.parent}"/><child link="{j.child}"/>{_origin(j.origin)}')
        if j.kind != "fixed":
            lines.append(f'    <axis xyz="{" ".join(_num(v) for v in j.axis)}"/>')
            lines.append(f'    <limit lower="{_num(j.lower)}" upper="{_num(j.upper)}" effort="{_num(j.effort)}"'
                         f' velocity="{_num(j.velocity)}"/>')
        if j.mimic:
            lines.append(f'    <mimic joint="{j.mimic}" multiplier="1" offset="0"/>')
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n", meshes


def _write_if_changed(path: Path, data: bytes) -> bool:
    """Atomic write (temp file + rename) unless the file already holds exactly `data`."""
    if path.is_file() and path.read_bytes() == data:
        return False
    atomic.write_bytes(path, data)
    return True


def write_robot_assets(out_dir: Path) -> Path:
    """Write the URDF (out_dir/ur10e_2f85.urdf) and its meshes (out_dir/meshes); return the URDF path.

    Idempotent: files that already hold the same content are left alone, so concurrent processes and
    repeated runs do not rewrite them; changed files are replaced atomically.
    """
    out_dir = Path(out_dir)
    urdf, meshes = _build_files()
    for rel, data in meshes.items():  # meshes first: a URDF on disk never names a missing mesh
        _write_if_changed(out_dir / rel, data)
    path = out_dir / URDF_NAME
    _write_if_changed(path, urdf.encode())
    return path
