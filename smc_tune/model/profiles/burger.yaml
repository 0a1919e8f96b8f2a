# yaml-language-server: $schema=../../schemas/profile.json
# A TurtleBot3 Burger on ROS 2 (turtlebot3_node, OpenCR firmware, hls_lfcd_lds_driver), as best it can be
# known without the user's own robot, with the controller on the robot's own computer (for the e-manual's
# standard set-up, the controller on a remote PC over Wi-Fi, see burger_remote.yaml).  Every number names its source; those marked "estimate" are not
# published by ROBOTIS: a recording of the user's robot is the way to know them.
name: burger
description: "TurtleBot3 Burger on ROS 2: firmware limits, 0.01 truncation, 20 Hz odometry, rolling 5 Hz scans, latencies, lag, LDS-01 noise"
plant:
  physics_rate: 100.0
  limits: firmware
  wheel_max: 0.267
  quantize: true
  cmd_latency: 0.03
  cmd_latency_jitter: 0.0
  lag_tau: 0.05
  odom_rate: 20.0
  odom_latency: 0.01
  scan_rate: 5.0
  scan_rolling: true
  scan_latency: 0.02
  scan_latency_jitter: 0.0
  scan_phase: 0.0
  scan_drop: 0.0167
  control_jitter: 0.002
  noise_sigma: 0.01
  slip_left: 0.0
  slip_right: 0.0
  slip_sigma: 0.01
  wheel_scale_left: 1.0
  wheel_scale_right: 1.0
  track_scale: 1.0
lidar:
  n_beams: 360
  angle_increment_deg: 1.0
  range_min: 0.12
  range_max: 3.5
  offset_x: -0.032
  model: LDS-01
sources:
  physics_rate: "simulation setting: 10 ms grid, finer than the 50 Hz motor loop of the OpenCR firmware"
  limits: "OpenCR firmware clamp of cmd_vel: max_lin = r 2 pi 61/60 = 0.2108 m/s, max_ang = max_lin / 0.080 = 2.635 rad/s (derived)"
  wheel_max: "OpenCR firmware LIMIT_X_MAX_VELOCITY = 337 units of 0.229 rpm, each wheel clamped on its own (derived, 0.267 m/s)"
  quantize: "turtlebot3_node sends int32(v * 100) to the board: u and w truncated to 0.01 steps"
  cmd_latency: "estimate: DDS, the OpenCR serial link and the 50 Hz motor loop; tens of ms are typical (shared/facts)"
  cmd_latency_jitter: "estimate: no Wi-Fi hop on the robot's own computer; the family draws cmd_latency over a range instead"
  lag_tau: "estimate: Dynamixel profile acceleration 0 (unlimited), the motors still lag a little"
  odom_rate: "turtlebot3_node publishes odometry and joint states on a 50 ms timer (20 Hz)"
  odom_latency: "estimate: the serial link and the DDS hop to the controller, about 10 ms"
  scan_rate: "LDS-01 datasheet: 5 Hz (300 rpm), 360 beams, 1.8 kHz sampling"
  scan_rolling: "hls_lfcd_lds_driver assembles a scan over one full rotation and publishes it when the rotation is complete"
  scan_latency: "estimate: USB serial, the driver and the DDS hop after the last ray, about 20 ms"
  scan_latency_jitter: "estimate: no Wi-Fi hop on the robot's own computer; the family draws scan_latency over a range instead"
  scan_phase: "a setting: the rotation is not synchronised with the control timer (families draw it)"
  scan_drop: "users report the LDS-01 period occasionally doubling, one scan in roughly 60 missing (ROBOTIS-GIT/turtlebot3 issues 690, 634)"
  control_jitter: "estimate: an rclpy timer callback on the robot's computer runs a few ms late"
  noise_sigma: "LDS-01 accuracy +-15 mm over 0.12-0.5 m; Gazebo's TurtleBot3 model uses Gaussian sigma 0.01 m"
  slip_left: "nominal: no systematic slip (calibrate from a recording)"
  slip_right: "nominal: no systematic slip (calibrate from a recording)"
  slip_sigma: "estimate: 1 % random slip per control period on a hard floor"
  wheel_scale_left: "nominal: the 0.033 m radius of turtlebot3_node param/burger.yaml"
  wheel_scale_right: "nominal: the 0.033 m radius of turtlebot3_node param/burger.yaml"
  track_scale: "nominal: the 0.160 m separation of turtlebot3_node param/burger.yaml"
  lidar.n_beams: "LDS-01 datasheet: 360 samples per rotation (hls_lfcd_lds_driver publishes 360 ranges)"
  lidar.angle_increment_deg: "LDS-01 datasheet: 1 degree angular resolution"
  lidar.range_min: "LDS-01 datasheet: 120 mm minimum distance (the driver publishes range_min 0.12)"
  lidar.range_max: "LDS-01 datasheet: 3,500 mm maximum distance (the driver publishes range_max 3.5)"
  lidar.offset_x: "turtlebot3_description: base_scan is 0.032 m behind the axle centre (x = -0.032)"
  lidar.model: "hls_lfcd_lds_driver: invalid returns published as 0.0, range_min 0.12, range_max 3.5"
