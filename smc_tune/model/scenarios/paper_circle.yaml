# yaml-language-server: $schema=../../schemas/scenario.json
# The paper's experiment (section 4): the circle of Figure 4 with two 10 x 10 cm
# wooden boxes on it.  The paper does not give the boxes' positions; they sit on
# the reference circle at polar angles 2.05 rad and 5.90 rad about its centre,
# which makes the robot meet them at about 19-31 s and 57-66 s as in Figures 5-8
# (checked in tests/test_scenarios.py).
name: paper_circle
description: "Circle of radius 0.5 m about (0.5, 0.5) at 0.1 rad/s, 90 s, two 10 x 10 cm boxes on it"
duration: 90.0
start: {x: 0.0, y: 0.0, psi: 0.0}
reference: {kind: circle, center: [0.5, 0.5], radius: 0.5, omega: 0.1, phase: 0.0}
obstacles:
  - {kind: box, center: [0.26980, 0.94373], size: [0.10, 0.10], yaw: 0.0}
  - {kind: box, center: [0.96374, 0.31306], size: [0.10, 0.10], yaw: 0.0}
settle_time: 15.0
