# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A free path a user brings: an L of three waypoints (1.2 m along x, then 0.8 m along y), fitted by the
# toolkit's spline and driven at 0.06 m/s, slowed where the corner's curvature asks more of the robot.
name: l_path
description: "An L of three waypoints: (0, 0) -> (1.2, 0) -> (1.2, 0.8), 0.06 m/s along the path, 45 s; no obstacles"
duration: 45.0
start: {x: -0.1, y: 0.0, psi: 0.0}
reference: {kind: path, waypoints: [[0.0, 0.0], [1.2, 0.0], [1.2, 0.8]], speed: 0.06}
settle_time: 10.0
