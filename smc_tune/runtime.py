"""What a controller node on the robot imports: the law, the avoidance rule, the safety wrapper, the parameter file.

Everything here runs on Python 3.10 (Ubuntu 22.04's, ROS 2 Humble's) with numpy and PyYAML alone: no CasADi,
cvxpy, SciPy, matplotlib, pydantic or rosbags is imported (``tests/test_runtime.py`` imports it with those
blocked, and checks the minimum Python version of its sources with vermin).  A ROS 2 node needs nothing
else of the toolkit::

    from smc_tune.runtime import SafeController, SafetyConfig, SMCController, read_parameters

(``ros/smc_tune_ros/smc_tune_ros/node.py`` is such a node.)
"""

from __future__ import annotations

import math

from .model.controller import (
    AvoidanceSettings,
    ControllerSettings,
    Gains,
    SMCController,
    check_frame,
    check_scan,
    gains_from_parameters,
    load_gains,
    scan_features,
    scan_frame,
    sector_returns,
    settings_from_parameters,
)
from .model.deploy import SafeController, SafetyConfig, anchored
from .model.params import OPTIONAL, PARAMETERS, read_parameters, reference_of
from .model.pathref import PathSpline

__all__ = ["SMCController", "SafeController", "SafetyConfig", "Gains", "ControllerSettings", "AvoidanceSettings",
           "PARAMETERS", "OPTIONAL", "read_parameters", "reference_of", "gains_from_parameters",
           "settings_from_parameters", "load_gains", "check_scan", "check_frame", "scan_features", "scan_frame",
           "sector_returns", "anchored", "yaw_of", "PathSpline", "MODULES"]

#: The toolkit's modules a node loads through this one (what a robot-side install must carry).
MODULES = ("smc_tune", "smc_tune._version", "smc_tune.errors", "smc_tune.model", "smc_tune.model.ops",
           "smc_tune.model.pathref",
           "smc_tune.model.params", "smc_tune.model.controller", "smc_tune.model.deploy", "smc_tune.runtime")


def yaw_of(q) -> float:
    """The heading [rad] of a quaternion with ``x, y, z, w`` attributes (geometry_msgs/Quaternion), unit or not."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z)
