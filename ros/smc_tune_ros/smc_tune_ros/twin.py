"""A TurtleBot3 Burger without Gazebo: a ROS 2 node that drives like the robot and sees a scenario's obstacles.

    ros2 run smc_tune_ros turtlebot3_twin --ros-args -p scenario:=paper_circle -p scan_layout:=gazebo
    python -m smc_tune_ros.twin --ros-args -p scenario:=studies/scenarios/l_path.yaml -p profile:=burger_lds02

It integrates the commands it receives on ``cmd_vel`` (``geometry_msgs/Twist``, or ``TwistStamped`` with
``enable_stamped_cmd_vel``) as the Burger's unicycle within its firmware limits (0.22 m/s, 2.84 rad/s) at
``physics_rate``, from the scenario's start pose, and publishes ``odom`` (``nav_msgs/Odometry``, header
stamped, ``odom`` -> ``base_footprint``) at ``odom_rate`` and ``scan`` (``sensor_msgs/LaserScan`` in
``base_scan``, sensor-data QoS) at ``scan_rate``: the profile's LiDAR (``burger``: LDS-01, ``burger_lds02``:
LDS-02) cast exactly against the scenario's boxes and cylinders (:func:`smc_tune.model.lidar.raycast`) with
Gaussian range noise ``noise_sigma``, in the driver's layout (``scan_layout: lds``: invalid returns 0.0) or
Gazebo's (``gazebo``: nothing within range is ``+inf``, REP 117).  With ``log``, it writes one CSV row per
physics step (``t, x, y, psi, u, w``: the pose and the command it applied) for a user's or a test's own checks;
``odom_stops_at`` and ``scan_stops_at`` silence a topic that many seconds after start (0: never), to see what the
controller does when its inputs stop.

What it leaves out, so far, of the project's plants (:mod:`smc_tune.model.plant`): command latency, wheel lag,
slip, odometry noise and the rolling scan; tf is not published (the controller reads ``odom``).
"""

from __future__ import annotations

import math
import os
import signal

import numpy as np
import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

from smc_tune.model.lidar import raycast, sensor_pose
from smc_tune.model.plant import load_lidar
from smc_tune.model.scenario import load_scenario

U_MAX, W_MAX = 0.22, 2.84  #: the Burger's firmware limits [m/s, rad/s]


def stamped_default(distro: str | None) -> bool:
    """TwistStamped on every distribution but Humble (and older), as turtlebot3_bringup."""
    return (distro or "").lower() not in ("", "foxy", "galactic", "humble")


class TurtleBot3Twin(Node):
    def __init__(self):
        super().__init__("turtlebot3_twin")
        p = {
            "scenario": "paper_circle_free", "profile": "burger", "scan_layout": "lds", "noise_sigma": 0.01,
            "physics_rate": 100.0, "odom_rate": 20.0, "scan_rate": 5.0, "seed": 0, "log": "",
            "odom_stops_at": 0.0, "scan_stops_at": 0.0,
            "enable_stamped_cmd_vel": stamped_default(os.environ.get("ROS_DISTRO")),
        }
        for name, default in p.items():
            self.declare_parameter(name, default)
        g = {name: self.get_parameter(name).value for name in p}
        if g["scan_layout"] not in ("lds", "gazebo"):
            raise SystemExit(f"turtlebot3_twin: scan_layout must be lds or gazebo, got {g['scan_layout']!r}")
        for k in ("physics_rate", "odom_rate", "scan_rate"):
            if not 0.0 < float(g[k]) <= 1000.0:
                raise SystemExit(f"turtlebot3_twin: {k} must be in (0, 1000] Hz, got {g[k]!r}")
        self.sc = load_scenario(g["scenario"])
        self.lidar = load_lidar(g["profile"])
        self.layout, self.sigma = g["scan_layout"], float(g["noise_sigma"])
        self.rng = np.random.default_rng(int(g["seed"]))
        self.x, self.y, self.psi = float(self.sc.start.x), float(self.sc.start.y), float(self.sc.start.psi)
        self.u = self.w = 0.0
        self.dt = 1.0 / float(g["physics_rate"])
        # (fault injection: the topic goes silent this many seconds after start; 0: never)
        self.odom_stops_at, self.scan_stops_at = float(g["odom_stops_at"]), float(g["scan_stops_at"])
        self.t = 0.0
        msg_type = TwistStamped if g["enable_stamped_cmd_vel"] else Twist
        self.create_subscription(msg_type, "cmd_vel", self.on_cmd, 10)
        self.pub_odom = self.create_publisher(Odometry, "odom", 10)
        self.pub_scan = self.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
        self.log = open(g["log"], "w") if g["log"] else None
        if self.log:
            self.log.write("t,x,y,psi,u,w\n")
        self.create_timer(self.dt, self.on_physics)
        self.create_timer(1.0 / float(g["odom_rate"]), self.on_odom)
        self.create_timer(1.0 / float(g["scan_rate"]), self.on_scan)
        self.get_logger().info(f"{self.sc.name} on {g['profile']}'s LiDAR ({self.layout} layout), cmd_vel as "
                               f"{msg_type.__name__}")

    def on_cmd(self, msg):
        tw = msg.twist if isinstance(msg, TwistStamped) else msg
        u, w = float(tw.linear.x), float(tw.angular.z)
        if math.isfinite(u) and math.isfinite(w):
            self.u, self.w = max(-U_MAX, min(U_MAX, u)), max(-W_MAX, min(W_MAX, w))

    def on_physics(self):
        # (exact unicycle over one step at constant u, w)
        u, w, dt = self.u, self.w, self.dt
        if abs(w) < 1e-9:
            self.x += u * dt * math.cos(self.psi)
            self.y += u * dt * math.sin(self.psi)
        else:
            self.x += u / w * (math.sin(self.psi + w * dt) - math.sin(self.psi))
            self.y -= u / w * (math.cos(self.psi + w * dt) - math.cos(self.psi))
        self.psi = math.atan2(math.sin(self.psi + w * dt), math.cos(self.psi + w * dt))
        self.t += dt
        if self.log:
            self.log.write(f"{self.t:.3f},{self.x:.6f},{self.y:.6f},{self.psi:.6f},{u:.6f},{w:.6f}\n")

    def on_odom(self):
        if 0.0 < self.odom_stops_at <= self.t:
            return
        m = Odometry()
        m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id, m.child_frame_id = "odom", "base_footprint"
        m.pose.pose.position.x, m.pose.pose.position.y = self.x, self.y
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(self.psi / 2), math.cos(self.psi / 2)
        m.twist.twist.linear.x, m.twist.twist.angular.z = self.u, self.w
        self.pub_odom.publish(m)

    def on_scan(self):
        if 0.0 < self.scan_stops_at <= self.t:
            return
        L = self.lidar
        sx, sy = sensor_pose(self.x, self.y, math.cos(self.psi), math.sin(self.psi), L.offset_x)
        noise = self.rng.normal(0.0, self.sigma, L.n_beams) if self.sigma > 0 else None
        r = raycast(sx, sy, self.psi, self.sc.obstacle_list(), L, noise=noise)[0]
        if self.layout == "gazebo":
            r = np.where(r == 0.0, np.inf, r)  # (Gazebo: no return within range_max is +inf)
        m = LaserScan()
        m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = "base_scan"
        m.angle_min, m.angle_increment = 0.0, math.radians(L.angle_increment_deg)
        m.angle_max = m.angle_min + m.angle_increment * (L.n_beams - 1)
        m.scan_time = 1.0 / 5.0
        m.range_min, m.range_max = float(L.range_min), float(L.range_max)
        m.ranges = [float(v) for v in r]
        self.pub_scan.publish(m)

    def close(self):
        if self.log:
            self.log.close()
            self.log = None


def main(args=None):
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stopping = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stopping.append(signum))
    node = TurtleBot3Twin()
    try:
        while rclpy.ok() and not stopping:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
