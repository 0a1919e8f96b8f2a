#!/usr/bin/env python3
"""ROS 2 (rclpy) node running smc_tune's tuned sliding-mode controller on a TurtleBot3.

    ros2 run <your_pkg> smc_controller_node --ros-args --params-file results/paper_circle/gains.yaml

It subscribes to ``odom`` (nav_msgs/Odometry) and ``scan`` (sensor_msgs/LaserScan)
and publishes ``cmd_vel`` (geometry_msgs/Twist) at the exported control rate.  It
declares exactly the parameters smc_tune exports: the names and types come from
``smc_tune.export.PARAMETERS``, the same list the exporter writes from.

The law is :class:`smc_tune.SMCController` (numpy only).  The reference is the
exported one, ``h_d(t) = c0 + c1 t + c2 cos(c3 t + c4)`` per axis, with t from the
first odometry message.
"""

import math

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import LaserScan

from smc_tune import AvoidanceSettings, ControllerSettings, Gains, SMCController
from smc_tune.export import PARAMETERS, reference_of

# ROS 2 needs a typed default for every declared parameter.
_DEFAULTS = {float: 0.0, bool: False, str: "", list: [0.0] * 5}


class SMCControllerNode(Node):
    def __init__(self):
        super().__init__("smc_controller")
        for name, typ, description in PARAMETERS:
            self.declare_parameter(name, _DEFAULTS[typ])
        p = {name: self.get_parameter(name).value for name, _, _ in PARAMETERS}
        av = AvoidanceSettings(
            enabled=p["avoidance.enabled"], r_o=p["avoidance.r_o"], u_avoid=p["avoidance.u_avoid"],
            w_avoid=p["avoidance.w_avoid"], sector_deg=p["avoidance.sector_deg"],
            invalid=p["avoidance.invalid"], release=p["avoidance.release"],
            hold_time=p["avoidance.hold_time"], turn=p["avoidance.turn"])
        settings = ControllerSettings(
            a=p["a"], sig=p["sig"], phi=p["phi"], control_rate=p["control_rate"], u_max=p["u_max"],
            w_max=p["w_max"], derivative_filter_tau=p["derivative_filter_tau"],
            anti_windup=p["anti_windup"], avoidance=av)
        gains = Gains(p["lambda_p"], p["lambda_i"], p["lambda_d"], p["k"])
        self.ctrl = SMCController(gains, settings, reference=reference_of(p))
        self.pose = None
        self.scan = None
        self.t0 = None
        self.pub = self.create_publisher(Twist, "cmd_vel", 10)
        self.create_subscription(Odometry, "odom", self.on_odom, 10)
        self.create_subscription(LaserScan, "scan", self.on_scan, 10)
        self.create_timer(1.0 / settings.control_rate, self.on_timer)
        self.get_logger().info(f"running {self.ctrl!r}")

    def on_odom(self, msg: Odometry):
        q = msg.pose.pose.orientation
        psi = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        self.pose = (msg.pose.pose.position.x, msg.pose.pose.position.y, psi)

    def on_scan(self, msg: LaserScan):
        self.scan = msg

    def on_timer(self):
        if self.pose is None:
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        if self.t0 is None:
            self.t0 = now
        kw = {}
        ranges = None
        if self.scan is not None:
            s = self.scan
            ranges = list(s.ranges)
            kw = {"angle_min": s.angle_min, "angle_increment": s.angle_increment,
                  "range_min": s.range_min, "range_max": s.range_max}
        u, w = self.ctrl.step(now - self.t0, self.pose, ranges, **kw)
        cmd = Twist()
        cmd.linear.x = float(u)
        cmd.angular.z = float(w)
        self.pub.publish(cmd)


def main():
    rclpy.init()
    node = SMCControllerNode()
    try:
        rclpy.spin(node)
    finally:
        node.pub.publish(Twist())  # stop the robot
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
