# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A user's own path: down a corridor, a left turn, and on up the next one (waypoints in metres, in the frame of
# the robot's odometry at the start).  A spline through the points, driven at 0.06 m/s and slowed where the turn
# would ask the robot for more than 0.19 m/s or 2.37 rad/s.  The corridor study places boxes along it.
name: corridor
description: "A corridor with a left turn: 8 waypoints, 2.9 m at 0.06 m/s, the robot starting on the path; no obstacles"
duration: 55.0
start: {x: -0.1, y: 0.0, psi: 0.0}
reference:
  kind: path
  waypoints: [[0.0, 0.0], [0.6, 0.0], [1.2, 0.0], [1.5, 0.1], [1.65, 0.35], [1.7, 0.7], [1.7, 1.3], [1.7, 1.8]]
  speed: 0.06
  closed: false
settle_time: 10.0
