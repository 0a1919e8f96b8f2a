"""ROS 2 node running smc_tune's tuned sliding-mode controller on a TurtleBot3.

    ros2 run smc_tune_ros smc_controller --ros-args --params-file results/paper_circle/gains.yaml
    ros2 launch smc_tune_ros smc_controller.launch.py params_file:=$PWD/results/paper_circle/gains.yaml

It reads the pose from tf2 (``fixed_frame`` -> ``base_frame``: ``odom`` -> ``base_footprint`` by default, ``map``
under AMCL), falling back to ``odom`` (nav_msgs/Odometry) while no transform is available, and ``scan``
(sensor_msgs/LaserScan, sensor-data QoS, any beam layout: LDS-01, LDS-02, Gazebo), and publishes ``cmd_vel``:
``geometry_msgs/Twist``, or ``TwistStamped`` with ``enable_stamped_cmd_vel`` (a bool, as ``turtlebot3_bringup``'s;
default: stamped on every distribution but Humble).  Message ages count from their header stamps.  It also publishes ``~/reference``
(nav_msgs/Path of the reference it follows, transient local, once anchored) and ``~/mode`` (std_msgs/String:
``tracking``, ``avoiding``, or ``stopped: <reason>``, on every change).

It declares exactly the parameters smc_tune exports (names, types and descriptions from
``smc_tune.runtime.PARAMETERS``): the gains and the rule's settings (:data:`RUNTIME`) changeable with ``ros2 param
set`` (checked as the file's are, the root condition included, and taken at the next control instant), the rest
read-only; plus ``safety.*`` (see :class:`smc_tune.runtime.SafetyConfig`),
which a parameter callback applies at run time when they are valid and refuses with the reason otherwise
(the robot limits ``safety.u_limit`` and ``safety.w_limit`` are read-only).

Its decisions are :class:`smc_tune.runtime.SafeController`'s (plain Python, tested without ROS).  A zero command is
sent when it stops, whatever stops it: Ctrl-C, SIGTERM (``ros2 launch`` shutting down), an external shutdown of
the context, or an error.
"""

from __future__ import annotations

import os
import re
import signal
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

from smc_tune.runtime import (LIDAR_OFFSET_X, OPTIONAL, PARAMETERS, SafeController, SafetyConfig, SMCController,
                              gains_from_parameters, reference_of, settings_from_parameters, yaw_of)

#: Between the zero commands sent on stopping [s].
STOP_SPACING = 0.05
# ROS 2 needs a typed default for every declared parameter.
_DEFAULTS = {float: 0.0, bool: False, str: "", list: [0.0] * 5}
_SAFE = SafetyConfig()  # (the defaults of the safety parameters: SafetyConfig's own)
#: ``(name, default, description, range or None, changeable at run time)`` of the safety parameters.
SAFETY = (
    ("safety.max_odom_age", _SAFE.max_odom_age, "odometry older than this stops the robot [s]", (1e-3, 2.0), True),
    ("safety.max_scan_age", _SAFE.max_scan_age, "a scan older than this stops the robot [s]", (1e-3, 2.0), True),
    ("safety.max_ahead", _SAFE.max_ahead,
     "an input received this far ahead of the clock stops the robot [s]", (0.0, 1.0), True),
    ("safety.drive_blind", _SAFE.drive_blind,
     "move before the first scan (avoidance off until one arrives)", None, True),
    ("safety.anchor_reference", _SAFE.anchor_reference, "move the reference to the robot's pose at start", None, False),
    ("safety.min_returns", _SAFE.min_returns,
     "valid returns the avoidance sector must hold, else the scan is blind", None, True),
    ("safety.blind", _SAFE.blind, "on a blind scan: stop, or crawl", None, True),
    ("safety.crawl_speed", _SAFE.crawl_speed, "speed on a blind scan with blind: crawl [m/s]", (1e-3, 0.1), True),
    ("safety.range_floor", _SAFE.range_floor,
     "returns at or below are invalid whatever range_min says [m]", (0.0, 1.0), True),
    ("safety.u_limit", _SAFE.u_limit, "the robot's linear speed limit [m/s]", (1e-3, 10.0), False),
    ("safety.w_limit", _SAFE.w_limit, "the robot's turn-rate limit [rad/s]", (1e-3, 50.0), False),
)
NODE_PARAMS = (
    ("autostart", True, "configure and activate at start (false: wait for the lifecycle transitions)"),
    ("enable_stamped_cmd_vel", None, "TwistStamped on cmd_vel (true) or Twist (false); default: as turtlebot3_bringup "
                                     "on this distribution (ROS_DISTRO: stamped on every one but Humble)"),
    ("fixed_frame", "odom", "the frame the pose is read in through tf2 (odom; map under AMCL)"),
    ("base_frame", "base_footprint", "the robot's frame"),
    ("pose_source", "tf", "tf (falling back to the odom topic while no transform is available), or odom"),
    ("path_topic", "", "a nav_msgs/Path topic to follow instead of the exported reference, re-timed as the toolkit "
                       "does (speed and limits from the file's reference.path, else path_speed); empty: off"),
    ("path_speed", 0.05, "the speed along a received path when the file has no path reference [m/s]"),
    ("scan_mount", [LIDAR_OFFSET_X, 0.0, 0.0], "the scan frame's pose (x, y, yaw) in base_frame when tf does not give it "
                                        "[m, m, rad] (the Burger's base_scan: -0.032, 0, 0)"),
)


def stamped_default(distro: str | None) -> bool:
    """TwistStamped on ``cmd_vel`` on this distribution: every one but Humble (and older), as turtlebot3_bringup."""
    return (distro or "").lower() not in ("", "foxy", "galactic", "humble")




class SMCControllerNode(LifecycleNode):
    """The controller as a lifecycle node: ``configure`` loads the parameters and builds the controller,
    ``activate`` starts commanding (the reference from its start), ``deactivate`` sends a zero command and stops;
    with ``autostart`` (the default) it configures and activates itself at start."""

    def __init__(self):
        super().__init__("smc_controller", automatically_declare_parameters_from_overrides=False)
        self.active = False
        for name, typ, description in PARAMETERS:
            default = OPTIONAL.get(name, _DEFAULTS[typ])  # (what an older export lacks takes its documented value)
            d = ParameterDescriptor(description=description, read_only=name not in RUNTIME)
            if name in RANGES:
                d.floating_point_range = [FloatingPointRange(from_value=RANGES[name][0], to_value=RANGES[name][1])]
            self.declare_parameter(name, default, d)
        for name, default, description, rng, _ in SAFETY:
            d = ParameterDescriptor(description=description, read_only=not SAFETY_CHANGEABLE[name])
            if rng is not None:
                d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]), to_value=float(rng[1]))]
            self.declare_parameter(name, default, d)
        for name, default, description in NODE_PARAMS:
            if default is None:  # (enable_stamped_cmd_vel: the distribution's default)
                default = stamped_default(os.environ.get("ROS_DISTRO"))
            self.declare_parameter(name, default, ParameterDescriptor(description=description, read_only=True))
        if self.get_parameter("autostart").value:
            self.trigger_configure()
            self.trigger_activate()

    # -- the lifecycle ------------------------------------------------------------------------------
    def on_configure(self, state):
        self._configure()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        self.safe.ctrl.reset()  # (the reference starts again from its start, anchored at the pose then)
        self.safe.t0 = self.safe.t_step = None
        self.active = True
        self.get_logger().info("active: commanding cmd_vel")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        self.active = False
        self.stop()
        self.get_logger().info("inactive: zero command sent")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        if self.active:
            self.stop()
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def _configure(self):
        p = {name: self.get_parameter(name).value for name, _, _ in PARAMETERS}
        if p["control_rate"] <= 0.0:
            raise SystemExit("smc_controller: no parameters loaded: start it with --ros-args --params-file "
                             "gains.yaml (the file smc-tune export wrote)")
        settings = settings_from_parameters(p)
        ctrl = SMCController(gains_from_parameters(p), settings, reference=reference_of(p))
        self.ctrl_params = p  # (the controller's parameters as they are now: ros2 param set changes RUNTIME ones)
        self.pending = None  # new (gains, settings), taken at the next control instant
        if ctrl.rate_warning:
            self.get_logger().warning(ctrl.rate_warning)
        self.safe = SafeController(ctrl, start=p["reference.start"], safety=self._safety({}),
                                   lidar={"offset_x": p["lidar.offset_x"], "range_min": p["lidar.range_min"]})
        mount = self.get_parameter("scan_mount").value
        if len(mount) != 3:
            raise SystemExit(f"smc_controller: scan_mount must be (x, y, yaw), got {list(mount)!r}")
        self.scan_mount = tuple(float(v) for v in mount)
        self.mounts = {}  # scan frame id -> its pose in base_frame, from tf (a LiDAR does not move on the robot)
        self.stamped = bool(self.get_parameter("enable_stamped_cmd_vel").value)
        self.fixed_frame = self.get_parameter("fixed_frame").value
        self.base_frame = self.get_parameter("base_frame").value
        self.pose_source = self.get_parameter("pose_source").value
        if self.pose_source not in ("tf", "odom"):
            raise SystemExit(f"smc_controller: pose_source must be tf or odom, got {self.pose_source!r}")
        self.add_on_set_parameters_callback(self.on_parameters)
        self.pub = self.create_publisher(TwistStamped if self.stamped else Twist, "cmd_vel", 10)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_ref = self.create_publisher(Path, "~/reference", latched)
        self.pub_mode = self.create_publisher(String, "~/mode", latched)
        self.create_subscription(Odometry, "odom", self.on_odom, 10)
        self.create_subscription(LaserScan, "scan", self.on_scan, qos_profile_sensor_data)
        self.path_topic = self.get_parameter("path_topic").value
        self.path_params = p
        if self.path_topic:
            self.create_subscription(Path, self.path_topic, self.on_path, 10)
        self.tf = None
        if self.pose_source == "tf":
            try:
                import tf2_ros

                self.tf_buffer = tf2_ros.Buffer()
                self.tf = tf2_ros.TransformListener(self.tf_buffer, self)
            except ImportError:
                self.get_logger().warning("tf2_ros is not available: the pose comes from the odom topic")
        self.mode = None
        self.reference_sent = False
        self.reasons = {}  # a stop's cause (its numbers masked) -> when it was last logged [s]
        self.create_timer(1.0 / settings.control_rate, self.on_timer)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f"running {ctrl!r}; cmd_vel as {'TwistStamped' if self.stamped else 'Twist'}; "
                               f"pose from {'tf2 ' + self.fixed_frame if self.tf else 'odom'}")

    # -- parameters -------------------------------------------------------------------------------
    def _safety(self, changes: dict) -> SafetyConfig:
        values = {n.split(".", 1)[1]: self.get_parameter(n).value for n, *_ in SAFETY}
        values.update(changes)
        return SafetyConfig(**values)

    def on_parameters(self, params):
        changes, ctrl = {}, {}
        for prm in params:
            if prm.name in RUNTIME:
                ctrl[prm.name] = prm.value
                continue
            if prm.name not in SAFETY_CHANGEABLE or not SAFETY_CHANGEABLE[prm.name]:
                return SetParametersResult(successful=False, reason=(
                    f"{prm.name} cannot change while the node runs: restart it with the new value"))
            changes[prm.name.split(".", 1)[1]] = prm.value
        try:
            new = self._safety(changes)
            if ctrl:
                p = {**self.ctrl_params, **ctrl}
                gains, settings = gains_from_parameters(p), settings_from_parameters(p)
                SafeController(SMCController(gains, settings), safety=new)  # (the robot's limits, checked)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.safe.safety = new
        if ctrl:
            self.ctrl_params, self.pending = p, (gains, settings)
            self.get_logger().info(f"{', '.join(f'{k} = {v}' for k, v in ctrl.items())}: from the next control "
                                   f"instant")
        if changes:
            self.get_logger().info(f"safety settings now {new}")
        return SetParametersResult(successful=True)

    # -- inputs -----------------------------------------------------------------------------------
    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_odom(self, msg: Odometry):
        if self.tf is None or not self._pose_from_tf():
            p = msg.pose.pose
            self.safe.on_odom(self.now(), (p.position.x, p.position.y, yaw_of(p.orientation)),
                              stamp=_seconds(msg.header.stamp))

    def _pose_from_tf(self) -> bool:
        """The latest ``fixed_frame -> base_frame`` transform as the pose, read now; its age is judged from its
        stamp (``safety.max_odom_age``), the stamp never taken as the clock."""
        try:
            import rclpy.time

            tr = self.tf_buffer.lookup_transform(self.fixed_frame, self.base_frame, rclpy.time.Time())
        except Exception:  # noqa: BLE001 (no transform yet, a lookup error: odometry is the fallback)
            return False
        t = tr.transform.translation
        self.safe.on_odom(self.now(), (t.x, t.y, yaw_of(tr.transform.rotation)), stamp=_seconds(tr.header.stamp))
        return True

    def on_scan(self, msg: LaserScan):
        self.safe.on_scan(self.now(), msg.ranges, mount=self._mount(msg.header.frame_id),
                          stamp=_seconds(msg.header.stamp), angle_min=msg.angle_min,
                          angle_increment=msg.angle_increment, range_min=msg.range_min, range_max=msg.range_max)

    def on_path(self, msg: Path):
        """A path to follow from now on: a spline through its poses, driven as the toolkit drives it (numpy
        only); a path of fewer than two distinct points is refused with a warning."""
        from smc_tune.runtime import PathSpline

        p = self.path_params
        has = len(p.get("reference.path.knots") or []) >= 2
        pts = [(q.pose.position.x, q.pose.position.y) for q in msg.poses]
        try:
            sp = PathSpline.through(pts, speed=p["reference.path.speed"] if has else
                                    float(self.get_parameter("path_speed").value),
                                    u_limit=p["reference.path.u_limit"], w_limit=p["reference.path.w_limit"],
                                    closed=False, numpy_only=True)
        except (ValueError, IndexError, TypeError) as exc:
            self.get_logger().warning(f"path on {self.path_topic} refused: {exc}")
            return

        def follow(t, sp=sp):
            h, v = sp.at_time(float(t))
            return (float(h[0, 0]), float(h[1, 0])), (float(v[0, 0]), float(v[1, 0]))

        self.safe.replace_reference(follow)
        self.reference_sent = False  # (the new reference is published on ~/reference)
        self.get_logger().info(f"following a path of {len(pts)} poses from {self.path_topic}")

    def _mount(self, frame_id: str):
        """The scan frame's pose in ``base_frame``: from tf once it gives it (kept), else ``scan_mount``."""
        if frame_id in self.mounts:
            return self.mounts[frame_id]
        if self.tf is not None and frame_id:
            try:
                import rclpy.time

                tr = self.tf_buffer.lookup_transform(self.base_frame, frame_id, rclpy.time.Time())
            except Exception:  # noqa: BLE001 (not yet on tf: the parameter's mount meanwhile)
                return self.scan_mount
            t = tr.transform.translation
            self.mounts[frame_id] = (t.x, t.y, yaw_of(tr.transform.rotation))
            self.get_logger().info(f"scan frame {frame_id} at {self.mounts[frame_id]} in {self.base_frame} (tf)")
            return self.mounts[frame_id]
        return self.scan_mount

    # -- the command ------------------------------------------------------------------------------
    def on_timer(self):
        if not self.active:
            return
        if self.pending is not None:
            self.safe.ctrl.configure(*self.pending)
            self.pending = None
        if self.tf is not None:
            self._pose_from_tf()
        u, w, reason = self.safe.command(self.now())
        if reason is not None:
            key = re.sub(r"[-+]?\d[\d.e+-]*", "#", reason)  # (a cause: "odometry # s old ...", throttled)
            now = self.now()
            if key not in self.reasons or now - self.reasons[key] >= LOG_EVERY or now < self.reasons[key]:
                self.reasons[key] = now
                self.get_logger().warning(reason)
        self.publish_command(u, w)
        mode = "stopped: " + reason if reason else ("avoiding" if self.safe.ctrl.avoiding else "tracking")
        if mode != self.mode:
            self.mode = mode
            self.pub_mode.publish(String(data=mode))
        if not self.reference_sent and self.safe.t0 is not None:
            self.publish_reference()

    def publish_diagnostics(self) -> None:
        """One ``diagnostic_msgs/DiagnosticStatus`` a second on ``/diagnostics`` (rqt_robot_monitor, the
        diagnostic aggregator): OK while tracking or avoiding, WARN while inactive, ERROR while stopped, with the
        reason, the inputs' ages and the gains as key values."""
        st = DiagnosticStatus()
        st.name = f"{self.get_name()}: sliding-mode controller"
        st.hardware_id = self.base_frame
        mode = self.mode or "starting"
        if not self.active:
            st.level, st.message = DiagnosticStatus.WARN, "inactive (lifecycle): not commanding"
        elif mode.startswith("stopped"):
            st.level, st.message = DiagnosticStatus.ERROR, mode
        else:
            st.level, st.message = DiagnosticStatus.OK, mode
        now, sf = self.now(), self.safe
        g = sf.ctrl.gains
        values = {"mode": mode,
                  "odometry age [s]": "none" if sf.t_odom is None else f"{now - sf.t_odom:.3f}",
                  "scan age [s]": "none" if sf.t_scan is None else f"{now - sf.t_scan:.3f}",
                  "gains (lambda_p, lambda_i, lambda_d, k)": f"{g.lambda_p:.6g}, {g.lambda_i:.6g}, {g.lambda_d:.6g}, "
                                                             f"{g.k:.6g}",
                  "avoidance": sf.ctrl.settings.avoidance.style}
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.pub_diag.publish(arr)

    def publish_command(self, u: float, w: float) -> None:
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = self.base_frame
            twist = msg.twist
        else:
            msg = twist = Twist()
        twist.linear.x = float(u)
        twist.angular.z = float(w)
        self.pub.publish(msg)

    def publish_reference(self, seconds: float = 120.0, step: float = 0.5) -> None:
        """The reference the controller follows, anchored, over ``seconds``, in the fixed frame."""
        path = Path()
        path.header.frame_id = self.fixed_frame
        path.header.stamp = self.get_clock().now().to_msg()
        ref = self.safe.ctrl.reference
        for k in range(int(seconds / step) + 1):
            (hx, hy), _ = ref(k * step)
            ps = PoseStamped()
            ps.header.frame_id = self.fixed_frame
            ps.pose.position.x, ps.pose.position.y = float(hx), float(hy)
            ps.pose.orientation.w = 1.0
            path.poses.append(ps)
        self.pub_ref.publish(path)
        self.reference_sent = True

    def stop(self, spacing: float = STOP_SPACING) -> None:
        """Send a zero command a few times, ``spacing`` s apart (a lost message must not leave the robot moving,
        and DDS needs a moment to deliver them before the node and its context go: measured, without it a loaded
        machine lost all three on SIGINT)."""
        for i in range(3):
            self.publish_command(0.0, 0.0)
            if spacing and i < 2:
                time.sleep(spacing)
        if spacing:
            time.sleep(spacing)


def _seconds(stamp) -> float:
    """A ``builtin_interfaces/Time`` in seconds (0.0 when unset)."""
    return stamp.sec + 1e-9 * stamp.nanosec


#: A stop's cause is logged again after this long if it lasts or returns [s] (once per cause in between).
LOG_EVERY = 10.0

#: The controller's parameters ``ros2 param set`` may change while the node runs (checked as the file's are:
#: the root condition, the rule's ranges; taken at the next control instant, the law's memory kept).
RUNTIME = ("lambda_p", "lambda_i", "lambda_d", "k", "phi", "avoidance.r_o", "avoidance.release",
           "avoidance.hold_time", "avoidance.u_avoid", "avoidance.w_avoid", "avoidance.turn", "avoidance.wait_rate",
           "avoidance.settle_time", "avoidance.gamma", "avoidance.offset", "avoidance.offset_time")
#: Ranges of the run-time parameters that have one of their own (the rest are checked by the records).
RANGES = {"lambda_p": (0.0, 1e3), "lambda_i": (0.0, 1e3), "lambda_d": (0.0, 1e3), "k": (0.0, 10.0),
          "avoidance.r_o": (0.0, 10.0), "avoidance.release": (0.0, 10.0), "avoidance.w_avoid": (0.0, 2.84),
          "avoidance.u_avoid": (0.0, 0.22), "avoidance.offset": (0.0, 2.0), "avoidance.offset_time": (0.0, 60.0),
          "avoidance.gamma": (0.0, 100.0)}
#: (0 where a parameter file gives none: the node then stops with "no parameters loaded", not a range error)

SAFETY_CHANGEABLE = {name: changeable for name, _, _, _, changeable in SAFETY}


def main(args=None):
    """Run the node; on Ctrl-C, SIGTERM or an external shutdown, send a zero command before the context goes."""
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    # Our own signal handling: rclpy's would shut the context down before a zero command could be sent.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stopping = []

    def on_signal(signum, frame):
        stopping.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        node = SMCControllerNode()
        while rclpy.ok() and not stopping:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.stop()
            except Exception:  # noqa: BLE001 (the context may be gone already: nothing more can be sent)
                pass
            node.destroy_node()
        for s, h in old.items():
            signal.signal(s, h)
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
