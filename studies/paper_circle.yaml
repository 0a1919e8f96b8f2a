# The paper's experiment (section 4 of Riera et al. 2024), tuned automatically on the realistic
# plant: the `burger` profile (smc_tune/profiles/burger.yaml: firmware limits, 0.01 truncation,
# 20 Hz odometry, rolling 5 Hz LiDAR scans, latencies, wheel lag, LDS-01 noise).  The report also
# shows the paper's gains on the `ideal` plant, the paper's own reading.
#
# Baseline: the paper's hand-tuned gains (1, 0.5, 1e-6) with k = 0.01 (see
# smc_tune/data/paper_baseline.yaml) and the literal avoidance rule.
# Start: the paper's starting point (1, 1, 0.1), k = 0.01.
#
# Three rows answer the question of the avoidance issue:
#   baseline               the paper's gains, literal rule      (collides at ~20 s)
#   cma-es-literal         tuned gains, literal rule            (said plainly whether it still collides)
#   nelder-mead / cma-es / casadi   tuned gains + tuned rule    (collision-free, with clearance)
name: paper_circle
description: "The paper's circle with two boxes: gains (and the avoidance rule) tuned against the ISE"
seed: 0
n_jobs: 2
config:
  profile: burger
scenarios:
  train: [paper_circle]
  test: [paper_circle_free, random_obstacles, line_obstacle, figure_eight, point_regulation]
objective:
  cost: ise
  aggregate: mean
  min_clearance: 0.02       # [m] hard constraint besides "no collision"
search:
  bounds:
    lambda_p: [0.05, 20.0]
    lambda_i: [0.005, 10.0]
    lambda_d: [1.0e-7, 1.0]
    k: [1.0e-4, 0.5]
  root_margin: 0.05
  rule:
    r_o: [0.12, 0.5]        # trigger distance [m]
    release: [0.12, 0.6]    # hysteresis: leave avoidance beyond this [m] (never below r_o)
    u_avoid: [0.0, 0.1]     # [m/s]
    w_avoid: [0.2, 2.84]    # [rad/s]
baseline: paper
start: paper_start
optimizers:
  - {name: cma-es-literal, method: cma-es, budget: 480, options: {popsize: 12, sigma0: 0.5}}
  - {method: nelder-mead, budget: 400, tune_rule: true}
  - {method: cma-es, budget: 2000, tune_rule: true, options: {popsize: 16, sigma0: 0.5}}
  - {method: casadi, budget: 4, tune_rule: true, options: {starts: 4, max_iter: 60}}
sweeps:
  - {name: lambda_p-lambda_i, kind: grid, params: {lambda_p: [0.1, 10.0], lambda_i: [0.01, 5.0]}, n: 24}
