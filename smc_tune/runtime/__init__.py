"""What a controller node on the robot imports: the law, the avoidance rule, the safety wrapper, the parameter file.

The law, the avoidance rule's scan reduction, the deployable controller, the parameter file and the path reference
live in this folder (``tests/test_layers.py`` lets it import nothing of the toolkit but :data:`BELOW`).
Everything here runs on Python 3.10 (Ubuntu 22.04's, ROS 2 Humble's) with numpy and PyYAML alone: no CasADi,
cvxpy, SciPy, matplotlib, pydantic or rosbags is imported (``tests/test_runtime.py`` imports it with those
blocked, and checks the minimum Python version of its sources with vermin).  A ROS 2 node needs nothing
else of the toolkit::

    from smc_tune.runtime import SafeController, SafetyConfig, SMCController, read_parameters

(``ros/smc_tune_ros/smc_tune_ros/node.py`` is such a node.)
"""

from __future__ import annotations

import math
from pathlib import Path

from .burger import LIDAR_OFFSET_X
from .controller import SMCController
from .deploy import SafeController, SafetyConfig, anchored
from .params import (OPTIONAL, PARAMETERS, gains_from_parameters, load_gains, read_parameters, reference_of,
                     settings_from_parameters)
from .pathref import PathSpline
from .records import AvoidanceSettings, ControllerSettings, Gains
from .scan import check_frame, check_scan, scan_features, scan_frame, sector_returns

__all__ = ["SMCController", "SafeController", "SafetyConfig", "Gains", "ControllerSettings", "AvoidanceSettings",
           "PARAMETERS", "OPTIONAL", "read_parameters", "reference_of", "gains_from_parameters",
           "settings_from_parameters", "load_gains", "check_scan", "check_frame", "scan_features", "scan_frame",
           "sector_returns", "anchored", "yaw_of", "PathSpline", "LIDAR_OFFSET_X", "MODULES", "BELOW"]

#: The toolkit's modules outside this folder that a node loads through it (the layering test holds the folder to
#: these and to numpy and PyYAML).
BELOW = ("smc_tune", "smc_tune._version", "smc_tune.errors", "smc_tune.files")
#: Every module a node loads (what a robot-side install must carry): this folder's modules and :data:`BELOW`.
MODULES = BELOW + tuple(f"{__name__}.{p.stem}" if p.stem != "__init__" else __name__
                        for p in sorted(Path(__file__).parent.glob("*.py")))


def yaw_of(q) -> float:
    """The heading [rad] of a quaternion with ``x, y, z, w`` attributes (geometry_msgs/Quaternion), unit or not."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z)
