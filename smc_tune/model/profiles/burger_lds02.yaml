# yaml-language-server: $schema=../../schemas/profile.json
# A TurtleBot3 Burger with the LDS-02 (LD08), which replaced the LDS-01 in 2022: the burger profile's plant
# (the controller on the robot's own computer) with the LDS-02's range, rate and resolution.  Sources: the
# ROBOTIS e-manual's LDS-02 page (emanual.robotis.com/docs/en/platform/turtlebot3/appendix_lds_02/) and the
# driver ROBOTIS-GIT/ld08_driver (src/lipkg.cpp, src/transform.cpp).  Every number names its source; those
# marked "estimate" are not published by ROBOTIS: a recording of the user's robot is the way to know them.
name: burger_lds02
description: "TurtleBot3 Burger with the LDS-02: burger's plant, 0.16-8 m, 6.25 Hz rolling scans of 368 beams, NaN for no return"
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
  scan_rate: 6.25
  scan_rolling: true
  scan_latency: 0.02
  scan_latency_jitter: 0.0
  scan_phase: 0.0
  scan_drop: 0.0
  control_jitter: 0.002
  noise_sigma: 0.01
  slip_left: 0.0
  slip_right: 0.0
  slip_sigma: 0.01
  wheel_scale_left: 1.0
  wheel_scale_right: 1.0
  track_scale: 1.0
lidar:
  n_beams: 368
  angle_increment_deg: 0.9782608695652174
  range_min: 0.16
  range_max: 8.0
  offset_x: -0.032
  model: LDS-02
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
  scan_rate: "LDS-02 e-manual: scan frequency 5 Hz or above, varying by unit, sampling fixed at 2.3 kHz, angular resolution 1 deg (so about 6.4 Hz); 6.25 Hz is the nearest rate on the 100 Hz physics grid (derived)"
  scan_rolling: "ld08_driver (LiPkg::AssemblePacket): points are gathered over one rotation and the scan is published, stamped now(), when the angle wraps"
  scan_latency: "estimate: USB serial, the driver and the DDS hop after the last ray, about 20 ms"
  scan_latency_jitter: "estimate: no Wi-Fi hop on the robot's own computer; the family draws scan_latency over a range instead"
  scan_phase: "a setting: the rotation is not synchronised with the control timer (families draw it)"
  scan_drop: "estimate: no report of dropped LDS-02 scans (the LDS-01 reports do not apply)"
  control_jitter: "estimate: an rclpy timer callback on the robot's computer runs a few ms late"
  noise_sigma: "LDS-02 e-manual: accuracy +-10 mm over 160-300 mm, +-3.0 % over 300-6,000 mm (+-9 to 15 mm where avoidance acts)"
  slip_left: "nominal: no systematic slip (calibrate from a recording)"
  slip_right: "nominal: no systematic slip (calibrate from a recording)"
  slip_sigma: "estimate: 1 % random slip per control period on a hard floor"
  wheel_scale_left: "nominal: the 0.033 m radius of turtlebot3_node param/burger.yaml"
  wheel_scale_right: "nominal: the 0.033 m radius of turtlebot3_node param/burger.yaml"
  track_scale: "nominal: the 0.160 m separation of turtlebot3_node param/burger.yaml"
  lidar.n_beams: "ld08_driver: ceil(span / increment) beams with increment = speed / 2300 deg; 2300 / 6.25 = 368 (derived)"
  lidar.angle_increment_deg: "ld08_driver: ANGLE_TO_RADIAN(speed / 2300), speed in deg/s: 6.25 x 360 / 2300 deg (derived)"
  lidar.range_min: "LDS-02 e-manual: distance range 160-8,000 mm (the driver itself publishes range_min 0.0)"
  lidar.range_max: "LDS-02 e-manual: distance range 160-8,000 mm (the driver itself publishes range_max 100.0)"
  lidar.offset_x: "turtlebot3_description: base_scan is 0.032 m behind the axle centre (x = -0.032) whichever LDS"
  lidar.model: "ld08_driver LiPkg::ToLaserscan: range_min 0.0, range_max 100.0, NaN where a beam has no point"
