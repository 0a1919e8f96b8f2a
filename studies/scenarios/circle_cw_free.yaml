# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A held-out free path of the shipped study's validation set: a clockwise circle of 0.4 m, not the paper's.
name: circle_cw_free
description: "Clockwise circle of radius 0.4 m about (0.4, -0.4) at 0.1 rad/s, 90 s, from (0, 0, 0); no obstacles"
duration: 90.0
start: {x: 0.0, y: 0.0, psi: 0.0}
reference: {kind: circle, center: [0.4, -0.4], radius: 0.4, omega: -0.1, phase: 0.0}
settle_time: 15.0
