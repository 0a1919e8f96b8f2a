"""The deployment's decisions, without ROS: what a controller node commands, and when it stops.

:class:`SafeController` wraps :class:`~smc_tune.runtime.controller.SMCController` with the
rules a node on the robot must follow (``ros/smc_tune_ros/smc_tune_ros/node.py`` is a
thin rclpy shell around it, and the tests drive it directly).  It cannot be
talked into moving unsafely:

* **stale inputs stop the robot**: odometry older than ``max_odom_age`` or a scan
  older than ``max_scan_age`` (its header stamp, or its receipt when unstamped, against now), or "ahead" of
  the clock by more than ``max_ahead``, gives a zero command and a reason, which the
  node logs (throttled);
* **a clock that jumps back** (a simulation reset, ``ros2 bag play --loop``) drops
  every input received before the jump and restarts the law and the reference:
  the robot waits for fresh odometry and a fresh scan; a clock that has not moved
  on since the last command (a paused simulation) stops it too;
* **no scan, no motion**: until the first scan arrives the robot does not move,
  unless ``drive_blind`` is set (avoidance is then off until scans arrive);
* **a blind or malformed scan stops it**: a scan whose layout or limits make no
  sense (:func:`~smc_tune.runtime.scan.check_scan`: any beam count is fine),
  or with fewer than ``min_returns`` valid returns in the avoidance sector (a dead
  or misconfigured LiDAR: all 0.0, NaN or -1), gives a zero command, or with
  ``blind: crawl`` the tracking command slowed to ``crawl_speed``; returns at or
  below ``range_floor`` (the sensor's physical minimum) are invalid whatever the
  message's ``range_min`` says (the LDS-02 publishes 0.0), and never below the
  minimum of the LiDAR the rule was tuned with (``lidar.range_min``);
* **a scan from another frame is placed where the rule was tuned**: with the scan
  frame's pose in the base frame (``mount``, from tf), every return is moved into the
  tuned sensor frame (``lidar.offset_x``) before the sector and the nearest return
  are decided (:func:`~smc_tune.runtime.scan.scan_frame`);
* **the reference is anchored at the robot's pose when it starts**: the exported
  reference assumes the robot starts at ``reference.start`` (the scenario's start
  pose); with ``anchor_reference`` the reference is moved rigidly so that this
  pose is where the first odometry puts the robot, whatever the odometry frame;
* **a non-finite or implausible pose** (beyond ``MAX_POSE``) stops it; **every command is finite and
  within the controller's limits, or zero with a reason** (a non-finite one restarts the law), and :meth:`SafeController.command` never raises: any failure is a stop
  with its reason;
* **settings are bounded**: the controller's ``u_max``/``w_max`` by the robot's
  specified limits (``u_limit``, ``w_limit``: the TurtleBot3's 0.22 m/s and 2.84
  rad/s), the stale limits by 2 s; beyond them the constructor refuses, naming
  the field.

Every decision returns ``(u, w, reason)``; ``reason`` is ``None`` while driving normally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .burger import LDS01_RANGE_MIN, LIDAR_OFFSET_X, U_MAX, W_MAX
from .controller import SMCController
from .scan import check_scan, scan_frame, sector_returns

__all__ = ["SafetyConfig", "SafeController", "anchored", "MAX_STALE"]

#: The longest stale limit a deployment may set [s]: beyond it the check would not protect the robot.
MAX_STALE = 2.0
#: A clock that goes back by more than this between two calls has jumped [s].
JUMP = 1e-3
#: The largest pose coordinate a robot's odometry gives [m, rad]: beyond it the pose is nonsense (its squares
#: would overflow the law's integrals).
MAX_POSE = 1e4


@dataclass(frozen=True)
class SafetyConfig:
    max_odom_age: float = 0.25  #: odometry older than this stops the robot [s] (5 periods at 20 Hz)
    max_scan_age: float = 0.5  #: a scan older than this stops the robot [s] (2.5 periods at 5 Hz)
    max_ahead: float = 0.05  #: an input received this far "after" now stops the robot [s]
    drive_blind: bool = False  #: move before the first scan (avoidance off until one arrives)
    anchor_reference: bool = True  #: move the reference to the robot's pose at start
    min_returns: int = 1  #: valid returns the avoidance sector must hold, else the scan is blind
    blind: str = "stop"  #: on a blind scan: 'stop', or 'crawl' (the tracking command slowed to crawl_speed)
    crawl_speed: float = 0.03  #: [m/s]
    range_floor: float = LDS01_RANGE_MIN  #: returns at or below are invalid whatever range_min says [m] (LDS-01: 0.12)
    u_limit: float = U_MAX  #: the robot's specified linear speed [m/s]: controller.u_max may not exceed it
    w_limit: float = W_MAX  #: the robot's specified turn rate [rad/s]: controller.w_max may not exceed it

    def __post_init__(self):
        def number(n, lo, hi, lo_open=True):
            v = getattr(self, n)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or not ((v > lo if lo_open else v >= lo) and v <= hi):
                raise ValueError(f"safety.{n} must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}], "
                                 f"got {v!r}")

        number("max_odom_age", 0.0, MAX_STALE)
        number("max_scan_age", 0.0, MAX_STALE)
        number("max_ahead", 0.0, 1.0, lo_open=False)
        number("crawl_speed", 0.0, 0.1)
        number("range_floor", 0.0, 1.0, lo_open=False)
        number("u_limit", 0.0, 10.0)
        number("w_limit", 0.0, 50.0)
        for n in ("drive_blind", "anchor_reference"):
            if not isinstance(getattr(self, n), bool):
                raise ValueError(f"safety.{n} must be true or false, got {getattr(self, n)!r}")
        if not (isinstance(self.min_returns, int) and not isinstance(self.min_returns, bool)
                and 0 <= self.min_returns <= 100_000):
            raise ValueError(f"safety.min_returns must be a whole number >= 0, got {self.min_returns!r}")
        if self.blind not in ("stop", "crawl"):
            raise ValueError(f"safety.blind must be 'stop' or 'crawl', got {self.blind!r}")


def anchored(reference, start, pose):
    """``reference`` moved rigidly so that the pose ``start`` it assumes becomes ``pose``."""
    dpsi = pose[2] - start[2]
    c, s = math.cos(dpsi), math.sin(dpsi)

    def ref(t):
        (hx, hy), (vx, vy) = reference(t)
        rx, ry = hx - start[0], hy - start[1]
        return ((pose[0] + c * rx - s * ry, pose[1] + s * rx + c * ry), (c * vx - s * vy, s * vx + c * vy))

    return ref


def _finite_pose(pose) -> tuple | None:
    try:
        p = tuple(float(v) for v in pose)
    except (TypeError, ValueError, OverflowError):
        return None
    return p if len(p) == 3 else None


def _stamp_or(stamp, t_received: float) -> float:
    """The time a message's age counts from: its header stamp when it has a finite, non-zero one, else its
    receipt."""
    if stamp is None or isinstance(stamp, bool):
        return t_received
    st = float(stamp)
    return st if math.isfinite(st) and st != 0.0 else t_received


class SafeController:
    """A controller that stops on stale, missing, blind or poisoned inputs (see the module docstring)."""

    def __init__(self, ctrl: SMCController, start=(0.0, 0.0, 0.0), safety: SafetyConfig | None = None,
                 lidar: dict | None = None):
        self.ctrl = ctrl
        lid = {"offset_x": LIDAR_OFFSET_X, "range_min": LDS01_RANGE_MIN, **(lidar or {})}
        for k in ("offset_x", "range_min"):
            v = lid[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"lidar.{k} must be a finite number, got {v!r}")
        if not -1.0 <= lid["offset_x"] <= 1.0 or not 0.0 <= lid["range_min"] <= 1.0:
            raise ValueError(f"lidar.offset_x {lid['offset_x']!r} must be in [-1, 1] m and lidar.range_min "
                             f"{lid['range_min']!r} in [0, 1] m")
        #: The LiDAR the rule was tuned with (``lidar.offset_x``, ``lidar.range_min`` of the parameter file).
        self.lidar = {k: float(lid[k]) for k in ("offset_x", "range_min")}
        st = _finite_pose(start)
        if st is None or not all(math.isfinite(v) for v in st):
            raise ValueError(f"reference.start must be three finite numbers (x, y, psi), got {start!r}")
        self.start = st
        self.safety = sf = safety or SafetyConfig()
        for n, lim, unit in (("u_max", sf.u_limit, "m/s"), ("w_max", sf.w_limit, "rad/s")):
            v = getattr(ctrl.settings, n)
            if v > lim:
                raise ValueError(f"controller.{n} {v:g} {unit} is beyond the robot's {lim:g} {unit} "
                                 f"(safety.{n[0]}_limit)")
        self._base_ref = ctrl.reference
        self.pose = self.t_odom = None
        self.scan = self.t_scan = None
        self.scan_fields = {}
        self.mount = None
        self.t0 = None
        self.t_last = None  # the latest clock reading seen (inputs and commands)
        self.t_step = None  # when the law last stepped
        self.jumped = None  # why the inputs were dropped, until fresh ones arrive

    def replace_reference(self, reference) -> None:
        """Follow ``reference(t) -> (h_d, h_d_dot)`` from the next command on (its clock starting there), as
        given: in the fixed frame, not anchored (a path received on a topic is already where it is meant)."""
        self._base_ref = None
        self.ctrl.reference = reference
        self.ctrl.reset()
        self.t0 = self.t_step = None

    # -- inputs (never raise: what they carry is checked when a command is asked for) -------------
    def _clock(self, t) -> float:
        t = float(t)
        if self.t_last is not None and t < self.t_last - JUMP:
            # The clock went back: everything received before is from another time line.
            self.jumped = f"the clock jumped back {self.t_last - t:.3g} s: waiting for fresh odometry and scan"
            self.pose = self.t_odom = self.scan = self.t_scan = None
            self.t0 = self.t_step = None
            self.ctrl.reset()
            self.t_last = t
        elif self.t_last is None or t > self.t_last:
            self.t_last = t
        return t

    def on_odom(self, t_now: float, pose, stamp: float | None = None) -> None:
        """An odometry pose ``(x, y, psi)`` received at ``t_now`` [s] (the node's clock).

        ``stamp``: the message's header stamp [s] on the same clock, when it has one; its age is then judged
        from the stamp (a message stamped ``max_ahead`` in the future or older than ``max_odom_age`` stops the
        robot), never taken as the clock.  ``None`` or 0 (an unstamped message): from its receipt."""
        try:
            t = self._clock(t_now)
            self.t_odom = _stamp_or(stamp, t)
            self.pose = pose
        except (TypeError, ValueError, OverflowError):
            self.pose, self.t_odom = None, None

    def on_scan(self, t_now: float, ranges, mount=None, stamp: float | None = None, **fields) -> None:
        """A scan's ranges (and its ``angle_min``/``angle_increment``/... fields) received at ``t_now`` [s].

        ``mount``: the pose ``(x, y, yaw)`` of the scan's frame in the robot's base frame (from tf), when
        known; ``None`` takes it to be where the rule was tuned (``lidar.offset_x`` behind or ahead of the
        axle, no yaw), the Burger's ``base_scan``.  ``stamp``: its header stamp, as :meth:`on_odom`'s."""
        try:
            self.t_scan = _stamp_or(stamp, self._clock(t_now))
            self.scan, self.scan_fields, self.mount = ranges, dict(fields), mount
        except (TypeError, ValueError, OverflowError):
            self.scan, self.t_scan = None, None

    # -- the decision -------------------------------------------------------------------------------
    def command(self, t_now: float):
        """``(u, w, reason)`` at ``t_now`` (the node's clock); never raises."""
        try:
            return self._command(t_now)
        except Exception as exc:  # noqa: BLE001 (a node's timer must not die: every failure is a stop)
            return 0.0, 0.0, f"internal error ({type(exc).__name__}: {exc}): stopped"

    def _command(self, t_now):
        sf = self.safety
        try:
            t_now = float(t_now)
        except (TypeError, ValueError, OverflowError):
            return 0.0, 0.0, f"clock reading {t_now!r} is not a number: stopped"
        if not math.isfinite(t_now):
            return 0.0, 0.0, f"clock reading {t_now!r} is not finite: stopped"
        self._clock(t_now)
        if self.pose is None:
            return 0.0, 0.0, self.jumped or "no odometry yet"
        pose = _finite_pose(self.pose)
        if pose is None or not all(math.isfinite(v) for v in pose):
            return 0.0, 0.0, f"non-finite odometry pose {self.pose!r}: stopped"
        if max(abs(v) for v in pose) > MAX_POSE:
            return 0.0, 0.0, f"implausible odometry pose {pose!r} (beyond {MAX_POSE:g} m or rad): stopped"
        age = t_now - self.t_odom
        if age < -sf.max_ahead:
            return 0.0, 0.0, f"odometry received {-age:.2f} s ahead of the clock: stopped"
        if age > sf.max_odom_age:
            return 0.0, 0.0, f"odometry {age:.2f} s old (limit {sf.max_odom_age} s): stopped"
        scan, fields, blind = None, {}, None
        if self.scan is None:
            if not sf.drive_blind:
                return 0.0, 0.0, self.jumped or "no scan yet: not moving (drive_blind to move without one)"
        else:
            age = t_now - self.t_scan
            if age < -sf.max_ahead:
                return 0.0, 0.0, f"scan received {-age:.2f} s ahead of the clock: stopped"
            if age > sf.max_scan_age:
                return 0.0, 0.0, f"scan {age:.2f} s old (limit {sf.max_scan_age} s): stopped"
            try:
                scan = [float(v) for v in self.scan]
                fields = {k: float(v) for k, v in self.scan_fields.items()}
                check_scan(len(scan), **fields)  # (the message's own limits must make sense)
                floor = max(sf.range_floor, self.lidar["range_min"])
                fields["range_min"] = max(fields.get("range_min", LDS01_RANGE_MIN), floor + 1e-9)
                if self.mount is not None:
                    fields["frame"] = scan_frame(self.mount, self.lidar["offset_x"])
            except (TypeError, ValueError, OverflowError) as exc:
                return 0.0, 0.0, f"refused scan: {exc}: stopped"
            n_ok = sector_returns(scan, self.ctrl.settings.avoidance, **fields)
            if n_ok < sf.min_returns:
                blind = (f"blind scan: {n_ok} valid return(s) in the avoidance sector (at least "
                         f"{sf.min_returns} needed)")
                if sf.blind == "stop":
                    return 0.0, 0.0, f"{blind}: stopped"
                scan, fields = None, {}  # crawl: track slowly without avoidance
        if self.t_step is not None and t_now <= self.t_step:
            return 0.0, 0.0, f"the clock has not moved on since the last command (t = {t_now:.3f} s): stopped"
        self.jumped = None
        if self.t0 is None:
            self.t0 = t_now
            if sf.anchor_reference and self._base_ref is not None:
                self.ctrl.reference = anchored(self._base_ref, self.start, pose)
        self.t_step = t_now
        try:
            u, w = self.ctrl.step(t_now - self.t0, pose, scan, **fields)
        except ValueError as exc:
            return 0.0, 0.0, f"refused input: {exc}: stopped"
        st = self.ctrl.settings
        if not (math.isfinite(u) and math.isfinite(w)):
            self.ctrl.reset()  # (its memory may hold the non-finite value: start the law afresh)
            return 0.0, 0.0, f"non-finite command ({u}, {w}): stopped, the law restarted"
        if abs(u) > st.u_max * (1 + 1e-9) or abs(w) > st.w_max * (1 + 1e-9):
            return 0.0, 0.0, f"command ({u:.3g}, {w:.3g}) beyond the limits ({st.u_max}, {st.w_max}): stopped"
        if blind is not None:
            return max(-sf.crawl_speed, min(sf.crawl_speed, u)), w, f"{blind}: crawling at {sf.crawl_speed} m/s"
        return u, w, None
