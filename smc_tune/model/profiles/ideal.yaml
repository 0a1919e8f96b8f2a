# yaml-language-server: $schema=../../schemas/profile.json
# The plant as the paper reads it: the controller sees the true pose and an instantaneous scan at its
# own instants, and its command acts at once.  Kept to reproduce and compare the paper's results.
name: ideal
description: "Paper reading: true pose, snapshot scans at 5 Hz, instant commands, spec limits, no noise"
plant:
  physics_rate: null        # one physics step per control period
  limits: spec
  wheel_max: 0.267
  quantize: false
  cmd_latency: 0.0
  lag_tau: 0.0
  odom_rate: null           # the controller reads the true pose at its own instant
  odom_latency: 0.0
  scan_rate: 5.0
  scan_rolling: false
  scan_latency: 0.0
  scan_phase: 0.0
  scan_drop: 0.0
  control_jitter: 0.0
  noise_sigma: 0.0
sources:
  limits: "the paper's Table 1 (TurtleBot3 specification 0.22 m/s, 2.84 rad/s)"
  wheel_max: "OpenCR firmware LIMIT_X_MAX_VELOCITY = 337 units of 0.229 rpm (derived, 0.267 m/s)"
  scan_rate: "LDS-01 datasheet: 5 Hz (300 rpm)"
