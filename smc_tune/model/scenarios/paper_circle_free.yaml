# yaml-language-server: $schema=../../schemas/scenario.json
# The paper's experiment (section 4) without the two boxes.
name: paper_circle_free
description: "Circle of radius 0.5 m about (0.5, 0.5) at 0.1 rad/s, 90 s, from (0, 0, 0); no obstacles"
duration: 90.0
start: {x: 0.0, y: 0.0, psi: 0.0}
reference: {kind: circle, center: [0.5, 0.5], radius: 0.5, omega: 0.1, phase: 0.0}
settle_time: 15.0
