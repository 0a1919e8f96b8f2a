# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A free straight line for the shipped study's training set (the paths it tunes tracking on: circle,
# figure-eight, point, line).
name: line_free
description: "Straight line along x at 0.05 m/s from (0.1, 0) (the robot starts 0.3 m beside it), 40 s; no obstacles"
duration: 40.0
start: {x: 0.0, y: -0.3, psi: 0.0}
reference: {kind: line, start: [0.1, 0.0], velocity: [0.05, 0.0]}
settle_time: 10.0
