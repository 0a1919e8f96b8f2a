# yaml-language-server: $schema=../../smc_tune/schemas/family.json
# A family of obstacle-free straight lines for judging free tracking off the training paths: the training
# set's line (studies/scenarios/line_free.yaml) with the start moved by up to 15 cm and turned by up to 0.8 rad,
# on the plant of the profile given to `smc-tune simulate`.  Used in the README:
#   smc-tune simulate --gains-file results/paper_circle/gains.yaml --family studies/families/free_lines.yaml --n 50
base: ../scenarios/line_free.yaml
description: "line_free with the start moved by up to 15 cm and turned by up to 0.8 rad; no obstacles"
start: {x: [-0.15, 0.15], y: [-0.15, 0.15], psi: [-0.8, 0.8]}
