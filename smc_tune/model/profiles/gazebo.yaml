# yaml-language-server: $schema=../../schemas/profile.json
# The TurtleBot3 Burger in Gazebo, as turtlebot3_gazebo simulates it (ROS 2 Jazzy, gz-sim: the model
# turtlebot3_gazebo/models/turtlebot3_burger/model.sdf of ROBOTIS-GIT/turtlebot3_simulations): the DiffDrive
# system applies cmd_vel with no velocity clamp, no truncation, no latency and no wheel lag, its odometry is
# exact at 30 Hz, and the LiDAR renders a whole scan at once at 5 Hz with Gaussian range noise.  A user's
# first set-up is usually this one; tuning that holds here and on the robot must not chatter without lag.
name: gazebo
description: "TurtleBot3 Burger in Gazebo (turtlebot3_gazebo): no limit, no latency, no lag, exact 30 Hz odometry, 5 Hz snapshot scans, sigma 0.01 m"
plant:
  physics_rate: 150.0       # a whole multiple of the control, odometry and scan rates
  limits: none
  wheel_max: null
  quantize: false
  cmd_latency: 0.0
  cmd_latency_jitter: 0.0
  lag_tau: 0.0
  odom_rate: 30.0
  odom_latency: 0.0
  scan_rate: 5.0
  scan_rolling: false
  scan_latency: 0.0
  scan_latency_jitter: 0.0
  scan_phase: 0.0
  scan_drop: 0.0
  control_jitter: 0.0
  noise_sigma: 0.01
  slip_left: 0.0
  slip_right: 0.0
  slip_sigma: 0.0
  wheel_scale_left: 1.0
  wheel_scale_right: 1.0
  track_scale: 1.0
lidar:
  n_beams: 360
  angle_increment_deg: 1.0
  range_min: 0.12
  range_max: 3.5
  offset_x: -0.032
  model: Gazebo
sources:
  physics_rate: "simulation setting: the smallest grid that holds the 10 Hz control, 30 Hz odometry and 5 Hz scans (gz-sim itself steps at 1 kHz)"
  limits: "model.sdf DiffDrive: no max_velocity or max_angular_velocity set, so cmd_vel is applied as sent (max_linear_acceleration 1.0 m/s^2 is not modelled: the law's steps stay near it)"
  wheel_max: "model.sdf DiffDrive: no wheel velocity limit"
  quantize: "no firmware in the loop: cmd_vel reaches the DiffDrive system as doubles"
  cmd_latency: "estimate: ros_gz_bridge and gz-transport in one machine, well under one 10 ms physics step"
  cmd_latency_jitter: "estimate: simulated time, no Wi-Fi"
  lag_tau: "model.sdf DiffDrive: wheel velocities are set kinematically each step (friction mu 1e5: no lag worth modelling)"
  odom_rate: "model.sdf DiffDrive: odom_publisher_frequency 30"
  odom_latency: "estimate: the bridge's hop, in simulated time"
  scan_rate: "model.sdf hls_lfcd_lds: update_rate 5"
  scan_rolling: "model.sdf hls_lfcd_lds: a gpu_lidar renders the whole scan at one instant"
  scan_latency: "estimate: the bridge's hop, in simulated time"
  scan_latency_jitter: "estimate: simulated time, no Wi-Fi"
  scan_phase: "a setting: the sensor's first update at t = 0"
  scan_drop: "estimate: a simulated sensor drops nothing"
  control_jitter: "estimate: an rclpy timer on simulated time runs on its instant"
  noise_sigma: "model.sdf hls_lfcd_lds: noise gaussian, mean 0.0, stddev 0.01"
  slip_left: "model.sdf wheel friction mu = mu2 = 100000: no slip"
  slip_right: "model.sdf wheel friction mu = mu2 = 100000: no slip"
  slip_sigma: "model.sdf wheel friction mu = mu2 = 100000: no slip"
  wheel_scale_left: "model.sdf: wheel_radius 0.033, the same as the odometry's"
  wheel_scale_right: "model.sdf: wheel_radius 0.033, the same as the odometry's"
  track_scale: "model.sdf: wheel_separation 0.160, the same as the odometry's"
  lidar.n_beams: "model.sdf hls_lfcd_lds: 360 samples"
  lidar.angle_increment_deg: "model.sdf hls_lfcd_lds: min_angle 0, max_angle 6.28 over 360 samples (1 degree to 0.2 %)"
  lidar.range_min: "model.sdf hls_lfcd_lds: range min 0.120"
  lidar.range_max: "model.sdf hls_lfcd_lds: range max 3.5"
  lidar.offset_x: "model.sdf lidar_joint: base_scan at x = -0.032"
  lidar.model: "gz-sim gpu_lidar through ros_gz_bridge: the sensor's limits in the message, +inf for no hit"
