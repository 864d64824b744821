"""UR10e kinematics: joints, limits, the standard DH chain, the TCP and wrist camera frames, the home pose.

Frames: the robot base frame is the world frame (origin on the table top, +x forward, +y left, z up) and
the DH base frame; DH frame 6 is the flange (tool0). The numbers are the UR10e datasheet's standard DH
table, joint limits, speeds and torques; the upper-arm and forearm tube offsets are those of the ROS
ur_description package.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from obeyed_core.robot.gripper import TCP_OFFSET

JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)

# UR10e standard DH.
DH_D = np.array([0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655])
DH_A = np.array([0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])
# Lateral offsets of the upper-arm and forearm tubes from the DH plane (ROS ur_description).
SHOULDER_OFFSET = 0.1762
ELBOW_OFFSET = 0.0393

# Joint limits: +-360 deg, the elbow +-180 deg for planning (beyond that the arm folds into itself).
JOINT_LIMITS = np.array(
    [[-2 * math.pi, 2 * math.pi]] * 2 + [[-math.pi, math.pi]] + [[-2 * math.pi, 2 * math.pi]] * 3
)
# 120 deg/s for joints 1-2, 180 deg/s for joints 3-6 (UR10e datasheet).
MAX_VELOCITY = np.radians([120.0, 120.0, 180.0, 180.0, 180.0, 180.0])
EFFORT = np.array([330.0, 330.0, 150.0, 56.0, 56.0, 56.0])  # N m, UR10e joint torque limits

# ----------------------------------------------------------------------------------------------------------
# Small transform helpers
# ----------------------------------------------------------------------------------------------------------


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(R: np.ndarray | None = None, p: Iterable[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 rigid transform from a rotation (default identity) and a translation."""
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


def check_q(q6: np.ndarray) -> np.ndarray:
    q = np.asarray(q6, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"expected 6 joint angles, got shape {q.shape}")
    return q


def fk_dh_frames(q6: np.ndarray) -> np.ndarray:
    """DH frames 0..6 in the base frame, shape (7, 4, 4); frame 6 is the flange (tool0)."""
    q = check_q(q6)
    frames = np.empty((7, 4, 4))
    frames[0] = np.eye(4)
    for i in range(6):
        frames[i + 1] = frames[i] @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
    return frames


def fk_dh(q6: np.ndarray) -> np.ndarray:
    """Base-from-flange (tool0) pose, 4x4, by the standard UR10e DH chain."""
    q = check_q(q6)
    T = dh_transform(q[0], DH_D[0], DH_A[0], DH_ALPHA[0])
    for i in range(1, 6):
        T = T @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
    return T


# ----------------------------------------------------------------------------------------------------------
# TCP and wrist camera frames
# ----------------------------------------------------------------------------------------------------------

T_FLANGE_TCP = transform(p=(0.0, 0.0, TCP_OFFSET))
T_TCP_FLANGE = np.linalg.inv(T_FLANGE_TCP)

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
    return transform(np.column_stack([x_cam, y_cam, z_cam]), (-WRISTCAM_OFFSET, 0.0, WRISTCAM_HEIGHT))


#: Flange-from-wrist-camera in the OpenCV convention (x right, y down, z forward).
T_FLANGE_WRISTCAM = _wristcam_pose()
#: OpenCV camera from SAPIEN camera axes (SAPIEN cameras look along +x, +y left, +z up):
#: x_sapien = z_cv, y_sapien = -x_cv, z_sapien = -y_cv. The URDF's wrist_camera_link is
#: T_FLANGE_WRISTCAM @ this, so the simulator can mount its camera on that link as it is.
T_CV_SAPIENCAM = transform(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))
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
#: obeyed_core.robot.ik.solve_ik(tcp_pose((0.55, -0.05, 0.40), pi / 2), q_init ~ this branch); at this pose
#: the wrist camera sees the table from x ~ 0.28 (image bottom) to x ~ 0.72 (top), y ~ -0.34 .. 0.24.
Q_HOME = np.array([2.7301220652, -1.8304964214, 2.0175789159, -1.7578788213, -1.5707963268, 1.1593257384])
