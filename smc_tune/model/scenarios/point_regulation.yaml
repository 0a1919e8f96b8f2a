# yaml-language-server: $schema=../../schemas/scenario.json
# Position control (the paper claims the law extends to it): drive the tracked point to (1, 0.5).
name: point_regulation
description: "Regulate the tracked point to (1.0, 0.5) from (0, 0, 0), 30 s, free"
duration: 30.0
start: {x: 0.0, y: 0.0, psi: 0.0}
reference: {kind: point, position: [1.0, 0.5]}
settle_time: 15.0
