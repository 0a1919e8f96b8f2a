# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A free path a user brings: one lap of a 1.2 m x 0.8 m rectangle with 0.2 m rounded corners (12 waypoints,
# a closed spline), counter-clockwise at 0.06 m/s, slowed in the corners where the timing law must.
name: rounded_rect_lap
description: "One counter-clockwise lap of a 1.2 x 0.8 m rectangle with 0.2 m corners at 0.06 m/s, 70 s; no obstacles"
duration: 70.0
start: {x: 0.3, y: -0.45, psi: 0.0}
reference:
  kind: path
  closed: true
  speed: 0.06
  waypoints: [[0.4, -0.4], [0.5414, -0.3414], [0.6, -0.2], [0.6, 0.2], [0.5414, 0.3414], [0.4, 0.4],
              [-0.4, 0.4], [-0.5414, 0.3414], [-0.6, 0.2], [-0.6, -0.2], [-0.5414, -0.3414], [-0.4, -0.4]]
settle_time: 15.0
