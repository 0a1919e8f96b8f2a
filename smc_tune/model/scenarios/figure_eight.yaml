# yaml-language-server: $schema=../../schemas/scenario.json
# A lemniscate of Gerono through the paper's circle centre, 1.2 x 0.6 m, one lap in ~126 s.
name: figure_eight
description: "Figure-eight (x = 0.6 sin(0.05 t), y = 0.3 sin(0.1 t)) about (0.5, 0.5) from (0, 0, 0), 126 s, free"
duration: 126.0
start: {x: 0.0, y: 0.0, psi: 0.0}   # off the reference (0.5, 0.5), like the other scenarios
reference: {kind: figure_eight, center: [0.5, 0.5], ax: 0.6, ay: 0.3, omega: 0.05}
settle_time: 15.0
