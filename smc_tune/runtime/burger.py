"""The TurtleBot3 Burger's numbers that defaults and limits are made of, written once.

The robot's specification (ROBOTIS e-Manual, the paper's Table 1) and its LiDAR's mount; the records of the
controller, the robot model, the LiDAR model, the plant, the path reference and the safety wrapper take their
defaults and bounds from here.
"""

from __future__ import annotations

__all__ = ["U_MAX", "W_MAX", "LIDAR_OFFSET_X", "LDS01_RANGE_MIN", "PATH_U_LIMIT", "PATH_W_LIMIT"]

U_MAX = 0.22
"""The Burger's specified linear speed [m/s]."""
W_MAX = 2.84
"""The Burger's specified turn rate [rad/s]."""
LIDAR_OFFSET_X = -0.032
"""Where ``base_scan`` is, ahead of the axle centre [m] (negative: behind; the Burger's URDF)."""
LDS01_RANGE_MIN = 0.12
"""The LDS-01's physical minimum range [m]: returns at or below it are invalid."""
PATH_U_LIMIT = 0.19
"""The speed a path reference's timing keeps within by default [m/s]: the specification less about 15 %, the
headroom the law's corrections need."""
PATH_W_LIMIT = 2.37
"""The turn rate a path reference's timing keeps within by default [rad/s] (the same headroom)."""
