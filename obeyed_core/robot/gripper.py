"""The Robotiq-2F-85-like parallel gripper: stroke, pads, where the TCP sits, how deep a top-down grasp goes.

These numbers describe the hardware (the 2F-85 datasheet: 85 mm stroke, 235 N maximum grip force, pads
about 4 cm long and 2 cm wide) and the grasp convention every planner shares, so the simulator's objects,
the scenario sampler and the policies read them from here.
"""

from __future__ import annotations

FINGER_JOINTS: tuple[str, str] = ("left_finger_joint", "right_finger_joint")
#: Travel of each finger, metres: 0 = open (85 mm between the pads) .. FINGER_STROKE = closed.
FINGER_STROKE = 0.0425
#: Opening between the pads when fully open (both fingers' travel).
GRIPPER_STROKE = 2 * FINGER_STROKE
#: Finger drive limits written to the URDF: the 2F-85 datasheet maximum grip force and finger speed. A
#: simulator may drive the fingers with its own, gentler force limit.
FINGER_EFFORT = 235.0
FINGER_VELOCITY = 0.15

#: Flange to TCP along the approach axis: ~14 mm coupling + 2F-85 body, TCP between the pad centres.
TCP_OFFSET = 0.15
PAD_SIZE = (0.02, 0.006, 0.04)  # x (width), y (thickness), z (length along the approach): 2 x 4 cm face
PAD_WIDTH = PAD_SIZE[0]
#: Pad length along the finger: the band of an object the pads squeeze is this tall, centred on the TCP.
PAD_HEIGHT = PAD_SIZE[2]
#: The pads end this far below the TCP (the finger tips are the lowest point of the gripper).
FINGER_TIP_BELOW_TCP = PAD_HEIGHT / 2
PALM_Z = 0.105  # flange-frame z of the palm face, where the fingers leave the gripper body
FINGER_TIP_Z = TCP_OFFSET + FINGER_TIP_BELOW_TCP  # flange-frame z of the finger tips

#: Pad centre this far below an object's top in a top-down grasp, so the gripper palm stays above the top
#: (the palm is TCP_OFFSET - PALM_Z = 4.5 cm above the TCP).
GRASP_DEPTH = 0.04
