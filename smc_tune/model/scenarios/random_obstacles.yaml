# yaml-language-server: $schema=../../schemas/scenario.json
# The paper's circle with three 10 x 10 cm boxes dropped near the path at seeded random times.
name: random_obstacles
description: "Paper circle, three boxes near the path from seed 7"
duration: 90.0
start: {x: 0.0, y: 0.0, psi: 0.0}
reference: {kind: circle, center: [0.5, 0.5], radius: 0.5, omega: 0.1, phase: 0.0}
random_obstacles: {count: 3, seed: 7, kind: box, size: 0.10, window: [0.2, 0.9], lateral_sigma: 0.03, min_spacing: 0.4}
settle_time: 15.0
