"""smc_tune: automatic gain calibration of a sliding-mode trajectory-tracking
controller for the TurtleBot3 Burger.

The package is built in floors, each importing only those below it
(``tests/test_layers.py`` checks it):

* :mod:`smc_tune.runtime`: what runs on the robot: the law and avoidance rule, the scan reduction, the deployable
  controller, the parameter file, the path reference (numpy and PyYAML only);
* :mod:`smc_tune.model`: robot, plant, LiDAR, scenarios, families;
* :mod:`smc_tune.sim`: the batch simulator;
* :mod:`smc_tune.tuning`: search coordinates, objective, optimizers, bound and sensitivity;
* :mod:`smc_tune.study`: the study file, its phases, and its typed result (:func:`load_result`);
* :mod:`smc_tune.results`: report, gated export, re-check on a fresh family;
* :mod:`smc_tune.recordings`: rosbag2 in and out, calibration, comparison;
* :mod:`smc_tune.workflow` and :mod:`smc_tune.cli`: a whole study from one call or one command.
"""

from ._version import __version__
from .runtime.controller import SMCController
from .runtime.params import load_gains
from .runtime.records import AvoidanceSettings, ControllerSettings, Gains

__all__ = ["Gains", "ControllerSettings", "AvoidanceSettings", "SMCController", "load_gains", "__version__"]
