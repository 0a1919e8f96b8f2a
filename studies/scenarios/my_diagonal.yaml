# yaml-language-server: $schema=../../smc_tune/schemas/scenario.json
# A user's own free path, as the README writes it out: a straight run at 45 degrees, 0.07 m/s.
name: my_diagonal
description: "Straight line at 45 degrees from (0.2, 0.2) at 0.07 m/s (0.05 m/s along x and y), 60 s; no obstacles"
duration: 60.0
start: {x: 0.0, y: 0.0, psi: 0.0}
reference: {kind: line, start: [0.2, 0.2], velocity: [0.05, 0.05]}
settle_time: 15.0
