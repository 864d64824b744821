"""The work cell around the robot that every layer agrees on: the receptacle the task drops objects into.

The grey bin is part of the task, like the gripper: the simulator builds it from these numbers and a
planner that perceives only the bin's position (the grounded-geometric policy) still needs its height to
clear the rim and its floor to drop onto. Positions are in the robot base frame, whose origin is on the
table top (z = 0).
"""

from __future__ import annotations

BIN_SIZE = (0.34, 0.26, 0.12)  # outer x, y, height (m): its rim is BIN_SIZE[2] above the table
BIN_WALL = 0.012  # wall and floor thickness (m): the floor's top is BIN_WALL above the table
