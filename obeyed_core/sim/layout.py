"""Where things stand in the world: one place for the numbers every sim module shares.

World frame: origin at the UR10e base on the table top, +x forward (towards the objects), +y left, +z up.
"""

from __future__ import annotations

import numpy as np

# Table: its top surface is the plane z = 0.
TABLE_X = (-0.40, 1.25)
TABLE_Y = (-0.85, 0.85)
TABLE_THICKNESS = 0.05

# Where objects are placed (object centres, world x / y).
WORKSPACE_X = (0.50, 0.92)
WORKSPACE_Y = (-0.40, 0.22)
MIN_GAP = 0.02  # free space between two objects' footprints, metres

# Where the grey bin (receptacle) stands: the centre of its floor. Its size is robot.cell's.
BIN_CENTER = (0.70, 0.52)

# Cameras: 720 x 540 after the paper's resize + centre crop of a 1280 x 720 RealSense
# stream, which leaves about 42.5 degrees of vertical field of view.
IMAGE_SIZE = (720, 540)  # width, height
FOVY_DEG = 42.5
# Over-the-shoulder base camera: behind, beside and above the robot base, looking at the workspace, so the
# whole arm (base, upper arm, forearm, wrist, gripper) and every object are in view.
BASE_CAMERA_EYE = np.array([-0.40, -0.60, 1.05])
BASE_CAMERA_TARGET = np.array([0.72, 0.08, 0.0])
CAMERA_NEAR, CAMERA_FAR = 0.02, 4.0

CONTROL_HZ = 10.0  # the paper's control rate
