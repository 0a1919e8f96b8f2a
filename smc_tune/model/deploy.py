"""The deployment's decisions, without ROS: what a controller node commands, and when it stops.

:class:`SafeController` wraps :class:`~smc_tune.model.controller.SMCController` with the
rules a node on the robot must follow (``examples/smc_controller_node.py`` is a
thin rclpy shell around it, and the tests drive it directly):

* **stale inputs stop the robot**: odometry older than ``max_odom_age`` or a scan
  older than ``max_scan_age`` (receive time against now) gives a zero command and
  a reason, which the node logs (throttled);
* **no scan, no motion**: until the first scan arrives the robot does not move,
  unless ``drive_blind`` is set (avoidance is then off until scans arrive);
* **the reference is anchored at the robot's pose when it starts**: the exported
  reference assumes the robot starts at ``reference.start`` (the scenario's start
  pose); with ``anchor_reference`` the reference is moved rigidly so that this
  pose is where the first odometry puts the robot, whatever the odometry frame;
* **poison is refused**: a non-finite pose or a scan of the wrong length stops the
  robot with the reason (the controller raises, the wrapper stops).

Every decision returns ``(u, w, reason)``; ``reason`` is ``None`` while driving.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .controller import SMCController

__all__ = ["SafetyConfig", "SafeController", "anchored"]


@dataclass(frozen=True)
class SafetyConfig:
    max_odom_age: float = 0.25  #: odometry older than this stops the robot [s] (5 periods at 20 Hz)
    max_scan_age: float = 0.5  #: a scan older than this stops the robot [s] (2.5 periods at 5 Hz)
    drive_blind: bool = False  #: move before the first scan (avoidance off until one arrives)
    anchor_reference: bool = True  #: move the reference to the robot's pose at start

    def __post_init__(self):
        for n in ("max_odom_age", "max_scan_age"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{n} must be a positive number of seconds, got {v!r}")


def anchored(reference, start, pose):
    """``reference`` moved rigidly so that the pose ``start`` it assumes becomes ``pose``."""
    dpsi = pose[2] - start[2]
    c, s = math.cos(dpsi), math.sin(dpsi)

    def ref(t):
        (hx, hy), (vx, vy) = reference(t)
        rx, ry = hx - start[0], hy - start[1]
        return ((pose[0] + c * rx - s * ry, pose[1] + s * rx + c * ry), (c * vx - s * vy, s * vx + c * vy))

    return ref


class SafeController:
    """A controller that stops on stale, missing or poisoned inputs (see the module docstring)."""

    def __init__(self, ctrl: SMCController, start=(0.0, 0.0, 0.0), safety: SafetyConfig | None = None):
        self.ctrl = ctrl
        self.start = tuple(float(v) for v in start)
        self.safety = safety or SafetyConfig()
        self._base_ref = ctrl.reference
        self.pose = self.t_odom = None
        self.scan = self.t_scan = None
        self.scan_fields = {}
        self.t0 = None

    def on_odom(self, t_now: float, pose) -> None:
        """An odometry pose ``(x, y, psi)`` received at ``t_now`` [s] (the node's clock)."""
        self.pose, self.t_odom = tuple(float(v) for v in pose), float(t_now)

    def on_scan(self, t_now: float, ranges, **fields) -> None:
        """A scan's ranges (and its ``angle_min``/``angle_increment``/... fields) received at ``t_now`` [s]."""
        self.scan, self.t_scan, self.scan_fields = list(ranges), float(t_now), dict(fields)

    def command(self, t_now: float):
        """``(u, w, reason)`` at ``t_now`` (the node's clock)."""
        sf = self.safety
        if self.pose is None:
            return 0.0, 0.0, "no odometry yet"
        if t_now - self.t_odom > sf.max_odom_age:
            return 0.0, 0.0, f"odometry {t_now - self.t_odom:.2f} s old (limit {sf.max_odom_age} s): stopped"
        if self.scan is None and not sf.drive_blind:
            return 0.0, 0.0, "no scan yet: not moving (drive_blind to move without one)"
        if self.scan is not None and t_now - self.t_scan > sf.max_scan_age:
            return 0.0, 0.0, f"scan {t_now - self.t_scan:.2f} s old (limit {sf.max_scan_age} s): stopped"
        if not all(math.isfinite(v) for v in self.pose):
            return 0.0, 0.0, f"non-finite odometry pose {self.pose}: stopped"
        if self.t0 is None:
            self.t0 = t_now
            if sf.anchor_reference and self._base_ref is not None:
                self.ctrl.reference = anchored(self._base_ref, self.start, self.pose)
        try:
            u, w = self.ctrl.step(t_now - self.t0, self.pose, self.scan, **self.scan_fields)
        except ValueError as exc:
            return 0.0, 0.0, f"refused input: {exc}: stopped"
        return u, w, None
