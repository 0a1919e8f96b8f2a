# The paper's experiment (section 4 of Riera et al. 2024), tuned so that it holds on the robot:
# over a family of layouts around the paper's circle and boxes, on the realistic `burger` plant
# (smc_tune/model/profiles/burger.yaml: 100 Hz physics, firmware limits, 0.01 truncation, 20 Hz odometry,
# rolling 5 Hz LiDAR scans, latencies, wheel lag, LDS-01 noise), with every case's plant drawn
# around that profile.
#
# Three disjoint sets of the family, each from its own seed:
#   train       12 layouts and the obstacle-free circle: what the optimizers see (every candidate
#                meets the same draws)
#   validation  40 layouts: chooses the best result and gates what is exported
#   test       200 layouts: reported only (plus the paper's own scenario and the other shipped ones)
#
# Rows of the report: the paper's gains with the literal rule (the baseline, also on the ideal
# plant), the paper's gains with the tuned rule, the tuned gains with the literal rule, and the
# tuned gains with the tuned rule.  The rule's turn direction is categorical: the main CMA-ES
# searches it as a mixed-integer coordinate (turn left as in the paper, or away from the nearest
# return), two seeds; Nelder-Mead runs under `away` only.  Budgets are what a 60-second study on
# two cores affords (python -m smc_tune.bench study): the summary shows each run's stop reason and
# the spread over the seeds.
name: paper_circle
description: "The paper's circle with 2-3 boxes near the path, on the burger plant: gains and rule tuned to hold on held-out layouts"
seed: 0
n_jobs: 2
config:
  profile: burger
families:
  circle_boxes:
    base: paper_circle                  # the paper's reference, duration and start
    description: "2-3 boxes of 8-12 cm on the paper's circle, start and plant varied"
    obstacles: {count: [2, 3], kind: box, size: [0.08, 0.12], window: [0.15, 0.9], lateral: [-0.04, 0.04],
                min_gap: 0.35, clear_of_start: 0.3}
    start: {x: [-0.03, 0.03], y: [-0.03, 0.03], psi: [-0.2, 0.2]}
    plant:                              # drawn per case, around the burger profile (estimates)
      cmd_latency: [0.02, 0.05]         # [s]
      lag_tau: [0.03, 0.07]             # [s]
      scan_latency: [0.01, 0.04]        # [s]
      noise_sigma: [0.005, 0.015]       # [m] LDS-01 accuracy band
      wheel_scale_left: [0.98, 1.02]    # tyre wear, pressure
      wheel_scale_right: [0.98, 1.02]
      track_scale: [0.97, 1.03]
sets:
  train:
    - {family: circle_boxes, n: 12, seed: 1}
    - {scenarios: [paper_circle_free]}   # tracking without obstacles counts too
  validation: {family: circle_boxes, n: 40, seed: 2}
  test:
    - {family: circle_boxes, n: 200, seed: 3}
    - {scenarios: [paper_circle]}
    - {scenarios: [paper_circle_free]}
    - {scenarios: [random_obstacles, line_obstacle, figure_eight, point_regulation]}
objective:
  cost: ise
  aggregate: mean
  epsilon: 0.0              # no contact allowed in any case of a set
  min_clearance: 0.02       # [m] ...
  clearance_quantile: 0.05  # ... held by the 5th percentile of the clearances
  search_margin: 0.04       # the search asks 4 cm more on its 12 layouts, to keep 2 cm on unseen ones
  max_tv_w_rate: 0.12       # [rad/s per s] w's total variation per second driven, mean over cases
  max_avoid_per_obstacle: 3 # a rule that toggles at every scan is not a winner
  search_tighten: 0.1       # the search keeps 10 % inside both smoothness limits on its 12 layouts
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
  variants:
    - {name: left, turn: left}
    - {name: away, turn: away}
baseline: paper
start: paper_start
optimizers:
  - {name: cma-es-literal, method: cma-es, budget: 120, options: {popsize: 12, restarts: 3, stagnation: 0.01}}
  - {method: nelder-mead, budget: 60, tune_rule: true, variants: [away]}
  # sigma0 1.0: the paper's start is far from the feasible gains (its k chatters); a wide first
  # population finds them in both seeds where 0.5 did in one of two (measured on seeds 0-3)
  - {method: cma-es, budget: 450, seeds: 2, tune_rule: true, mixed: true,
     options: {popsize: 12, sigma0: 1.0, restarts: 4, stagnation: 0.01}}
sweeps:
  - {name: lambda_p-lambda_i, kind: grid, params: {lambda_p: [0.1, 10.0], lambda_i: [0.01, 5.0]}, n: 6, rule: best}
analysis:
  overlay: 12
  own_budget: 400           # the law's own tuning per obstacle-free case (400 gives what 1200 gives, to 0.1 %)
