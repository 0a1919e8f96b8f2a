"""smc_tune: automatic gain calibration of a sliding-mode trajectory-tracking
controller for the TurtleBot3 Burger."""

__version__ = "0.1.0"

from .controller import AvoidanceSettings, ControllerSettings, Gains, SMCController  # noqa: E402

__all__ = ["Gains", "ControllerSettings", "AvoidanceSettings", "SMCController", "__version__"]
