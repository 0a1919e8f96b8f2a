"""smc_tune: automatic gain calibration of a sliding-mode trajectory-tracking
controller for the TurtleBot3 Burger.

The package is built in floors, each importing only those below it
(``tests/test_layers.py`` checks it):

* :mod:`smc_tune.model`: robot, plant, LiDAR, controller and avoidance rule, scenarios, families,
  the deployment parameter file;
* :mod:`smc_tune.sim`: the batch simulator;
* :mod:`smc_tune.tuning`: search coordinates, objective, optimizers, bound and sensitivity;
* :mod:`smc_tune.study`: the study file, its phases, and its typed result (:func:`load_result`);
* :mod:`smc_tune.results`: report, gated export, re-check on a fresh family;
* :mod:`smc_tune.recordings`: rosbag2 in and out, calibration, comparison;
* :mod:`smc_tune.workflow` and :mod:`smc_tune.cli`: a whole study from one call or one command.
"""

from ._version import __version__
from .model.controller import AvoidanceSettings, ControllerSettings, Gains, SMCController, load_gains

__all__ = ["Gains", "ControllerSettings", "AvoidanceSettings", "SMCController", "load_gains", "__version__"]
