# yaml-language-server: $schema=../../schemas/scenario.json
# A straight line at 0.05 m/s (the paper's tracking speed) with one 10 x 10 cm box on it at x = 1.0 m.
name: line_obstacle
description: "Straight line along x at 0.05 m/s from (0.1, 0) (the robot starts 0.3 m beside it), one 10 x 10 cm box on it at x = 1 m, 40 s"
duration: 40.0
start: {x: 0.0, y: -0.3, psi: 0.0}   # 0.3 m off the line, like the other scenarios start off theirs
reference: {kind: line, start: [0.1, 0.0], velocity: [0.05, 0.0]}
obstacles:
  - {kind: box, center: [1.0, 0.0], size: [0.10, 0.10], yaw: 0.0}
settle_time: 10.0
