#!/usr/bin/env python3
"""ROS 2 (rclpy) node running smc_tune's tuned sliding-mode controller on a TurtleBot3.

    ros2 run <your_pkg> smc_controller_node --ros-args --params-file results/paper_circle/gains.yaml

It subscribes to ``odom`` (nav_msgs/Odometry) and ``scan`` (sensor_msgs/LaserScan, with the
sensor-data QoS profile the LDS-01 driver publishes with) and publishes ``cmd_vel``
(geometry_msgs/Twist) at the exported control rate.  It declares exactly the parameters
smc_tune exports (names and types from ``smc_tune.model.params.PARAMETERS``; the exporter writes them
for ``/**``, any node name), plus its safety parameters:

``safety.max_odom_age`` (0.25 s), ``safety.max_scan_age`` (0.5 s), ``safety.max_ahead`` (0.05 s)
    older inputs, or inputs received ahead of the clock, stop the robot, with a throttled warning (a
    clock that jumps back drops every input received before the jump);
``safety.min_returns`` (1), ``safety.blind`` ("stop"), ``safety.crawl_speed`` (0.03 m/s), ``safety.range_floor`` (0.12 m)
    a scan with fewer valid returns in the avoidance sector is blind: stop, or crawl; returns at or below
    the floor are invalid whatever the scan's range_min says;
``safety.u_limit``, ``safety.w_limit`` (0.22 m/s, 2.84 rad/s)
    the robot's limits: a parameter file whose u_max or w_max exceeds them is refused;
``safety.drive_blind`` (false)
    move before the first scan arrives (otherwise the robot waits for one);
``safety.anchor_reference`` (true)
    the exported reference assumes the robot starts at ``reference.start``; it is moved
    rigidly to the robot's pose at the first command, whatever the odometry frame.

The decisions are :class:`smc_tune.model.deploy.SafeController`'s (plain Python, tested without ROS);
this file is only the ROS shell.  On shutdown a zero command is sent, whatever happens.
"""

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

from smc_tune.runtime import (PARAMETERS, SafeController, SafetyConfig, SMCController, gains_from_parameters,
                              reference_of, settings_from_parameters, yaw_of)

# ROS 2 needs a typed default for every declared parameter.
_DEFAULTS = {float: 0.0, bool: False, str: "", list: [0.0] * 5}
SAFETY = (("safety.max_odom_age", 0.25), ("safety.max_scan_age", 0.5), ("safety.max_ahead", 0.05),
          ("safety.drive_blind", False), ("safety.anchor_reference", True), ("safety.min_returns", 1),
          ("safety.blind", "stop"), ("safety.crawl_speed", 0.03), ("safety.range_floor", 0.12),
          ("safety.u_limit", 0.22), ("safety.w_limit", 2.84))


class SMCControllerNode(Node):
    def __init__(self):
        super().__init__("smc_controller", automatically_declare_parameters_from_overrides=False)
        for name, typ, description in PARAMETERS:
            self.declare_parameter(name, [0.0, 0.0, 0.0] if name == "reference.start" else _DEFAULTS[typ])
        for name, default in SAFETY:
            self.declare_parameter(name, default)
        p = {name: self.get_parameter(name).value for name, _, _ in PARAMETERS}
        if p["control_rate"] <= 0.0:
            raise SystemExit("smc_controller: no parameters loaded: start it with --ros-args --params-file "
                             "gains.yaml (the file smc-tune export wrote)")
        settings = settings_from_parameters(p)
        gains = gains_from_parameters(p)
        safety = SafetyConfig(**{n.split(".")[1]: self.get_parameter(n).value for n, _ in SAFETY})
        self.safe = SafeController(SMCController(gains, settings, reference=reference_of(p)),
                                   start=p["reference.start"], safety=safety)
        self.pub = self.create_publisher(Twist, "cmd_vel", 10)
        self.create_subscription(Odometry, "odom", self.on_odom, 10)
        self.create_subscription(LaserScan, "scan", self.on_scan, qos_profile_sensor_data)
        self.create_timer(1.0 / settings.control_rate, self.on_timer)
        self.get_logger().info(f"running {self.safe.ctrl!r}")

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_odom(self, msg: Odometry):
        p = msg.pose.pose
        self.safe.on_odom(self.now(), (p.position.x, p.position.y, yaw_of(p.orientation)))

    def on_scan(self, msg: LaserScan):
        self.safe.on_scan(self.now(), msg.ranges, angle_min=msg.angle_min, angle_increment=msg.angle_increment,
                          range_min=msg.range_min, range_max=msg.range_max)

    def on_timer(self):
        u, w, reason = self.safe.command(self.now())
        if reason is not None:
            self.get_logger().warning(reason, throttle_duration_sec=2.0)
        cmd = Twist()
        cmd.linear.x = float(u)
        cmd.angular.z = float(w)
        self.pub.publish(cmd)


def main():
    rclpy.init()
    node = None
    try:
        node = SMCControllerNode()
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            try:
                node.pub.publish(Twist())  # stop the robot
            except Exception:  # the context may be gone already: nothing more can be sent
                pass
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    main()
