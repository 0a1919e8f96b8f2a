# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A path with two corners, for training only: what the search learns of turning a corner (the user's L,
# the rounded lap and the corridor path are held out in the test set; this one turns right, then left, at
# another speed and with other legs, so none of them is seen).
name: zigzag_free
description: "A right corner then a left one: (0, 0) -> (0.8, 0) -> (0.8, -0.6) -> (1.5, -0.6), 0.05 m/s, 50 s, the robot starting 0.1 m beside the path; no obstacles"
duration: 50.0
start: {x: -0.05, y: 0.1, psi: 0.0}
reference: {kind: path, waypoints: [[0.0, 0.0], [0.8, 0.0], [0.8, -0.6], [1.5, -0.6]], speed: 0.05}
settle_time: 10.0
