"""smc_tune: automatic gain calibration of a sliding-mode trajectory-tracking
controller for the TurtleBot3 Burger."""

__version__ = "0.1.0"

from .controller import AvoidanceSettings, ControllerSettings, Gains, SMCController  # noqa: E402


def load_gains(path, with_settings: bool = False):
    """Read tuned gains from an exported ROS 2 parameter file or JSON (see :mod:`smc_tune.export`)."""
    from .export import load_gains as _load

    return _load(path, with_settings=with_settings)


__all__ = ["Gains", "ControllerSettings", "AvoidanceSettings", "SMCController", "load_gains", "__version__"]
