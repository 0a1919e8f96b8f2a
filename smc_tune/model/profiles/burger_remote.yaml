# yaml-language-server: $schema=../../schemas/profile.json
# The TurtleBot3 e-manual's standard set-up: the bringup (turtlebot3_node, hls_lfcd_lds_driver) on the robot's
# Raspberry Pi, the controller on a remote PC over Wi-Fi, so that every command and every scan crosses the
# wireless link.  The burger profile's plant otherwise; the latencies are estimates from reports of such links
# (shared/facts/turtlebot3.md: 50-300 ms with jitter), not measurements: a recording of the user's own link
# (smc-tune calibrate) is the way to know them.  Every number names its source; those marked "estimate" are not
# published by ROBOTIS: a recording of the user's robot is the way to know them.
name: burger_remote
description: "TurtleBot3 Burger, the controller on a remote PC over Wi-Fi: burger's plant with 50-300 ms command and scan latencies, jittered"
plant:
  physics_rate: 100.0
  limits: firmware
  wheel_max: 0.267
  quantize: true
  cmd_latency: 0.08
  cmd_latency_jitter: 0.12
  lag_tau: 0.05
  odom_rate: 20.0
  odom_latency: 0.06
  scan_rate: 5.0
  scan_rolling: true
  scan_latency: 0.08
  scan_latency_jitter: 0.12
  scan_phase: 0.0
  scan_drop: 0.0167
  control_jitter: 0.005
  noise_sigma: 0.01
  slip_left: 0.0
  slip_right: 0.0
  slip_sigma: 0.01
  wheel_scale_left: 1.0
  wheel_scale_right: 1.0
  track_scale: 1.0
sources:
  physics_rate: "simulation setting: 10 ms grid, finer than the 50 Hz motor loop of the OpenCR firmware"
  limits: "OpenCR firmware clamp of cmd_vel: max_lin = r 2 pi 61/60 = 0.2108 m/s, max_ang = max_lin / 0.080 = 2.635 rad/s (derived)"
  wheel_max: "OpenCR firmware LIMIT_X_MAX_VELOCITY = 337 units of 0.229 rpm, each wheel clamped on its own (derived, 0.267 m/s)"
  quantize: "turtlebot3_node sends int32(v * 100) to the board: u and w truncated to 0.01 steps"
  cmd_latency: "estimate: the Wi-Fi hop to the Pi, then DDS, the OpenCR serial link and the 50 Hz motor loop; 80 ms at least (reports: about 200 ms from command to odometry on a TurtleBot2 base, yujinrobot/kobuki issue 389)"
  cmd_latency_jitter: "estimate: Wi-Fi latency varies from message to message and bunches messages; up to 120 ms more per message, in order (the 50-300 ms span of hadabot/hadabot_main issue 15, ros2/ros2 issue 877)"
  lag_tau: "estimate: Dynamixel profile acceleration 0 (unlimited), the motors still lag a little"
  odom_rate: "turtlebot3_node publishes odometry and joint states on a 50 ms timer (20 Hz)"
  odom_latency: "estimate: the serial link, DDS and the Wi-Fi hop to the remote PC, about 60 ms"
  scan_rate: "LDS-01 datasheet: 5 Hz (300 rpm), 360 beams, 1.8 kHz sampling"
  scan_rolling: "hls_lfcd_lds_driver assembles a scan over one full rotation and publishes it when the rotation is complete"
  scan_latency: "estimate: USB serial, the driver and the Wi-Fi hop of a 360-beam message to the remote PC, 80 ms at least (large messages between two PCs: 80-140 ms, ros2/ros2 issue 877)"
  scan_latency_jitter: "estimate: as for commands, up to 120 ms more per scan, in order (200-300 ms from sensor data to command, hadabot/hadabot_main issue 15)"
  scan_phase: "a setting: the rotation is not synchronised with the control timer (families draw it)"
  scan_drop: "users report the LDS-01 period occasionally doubling, one scan in roughly 60 missing (ROBOTIS-GIT/turtlebot3 issues 690, 634)"
  control_jitter: "estimate: an rclpy timer callback on a busy remote PC runs a few ms late"
  noise_sigma: "LDS-01 accuracy +-15 mm over 0.12-0.5 m; Gazebo's TurtleBot3 model uses Gaussian sigma 0.01 m"
  slip_left: "nominal: no systematic slip (calibrate from a recording)"
  slip_right: "nominal: no systematic slip (calibrate from a recording)"
  slip_sigma: "estimate: 1 % random slip per control period on a hard floor"
  wheel_scale_left: "nominal: the 0.033 m radius of turtlebot3_node param/burger.yaml"
  wheel_scale_right: "nominal: the 0.033 m radius of turtlebot3_node param/burger.yaml"
  track_scale: "nominal: the 0.160 m separation of turtlebot3_node param/burger.yaml"
