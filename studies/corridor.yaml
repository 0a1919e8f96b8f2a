# yaml-language-server: $schema=../smc_tune/schemas/study.json
# Tuning on your own path: the corridor-and-turn path of scenarios/corridor.yaml (waypoints; a CSV file or a
# recorded nav_msgs/Path work the same way: reference {kind: path, file: points.csv} or {bag: BAG, topic: /plan})
# with 1-2 boxes of 8-12 cm placed along it, on the burger plant.  The same judgement as the paper study: no
# contact on held-out layouts, a 5th-percentile clearance of 2 cm, and on the free path an ISE and a w variation
# no worse than the paper's gains'.  Run it with: smc-tune studies/corridor.yaml
name: corridor
description: "A user's own path (a corridor with a left turn) with 1-2 boxes along it on the burger plant: gains and rule tuned to hold on held-out layouts and to track the free path at least as well as the paper's gains"
seed: 0
n_jobs: 2
config:
  profile: burger
  controller: {avoidance: {wait_rate: 0.5, settle_time: 2.0, u_avoid: 0.0}}
families:
  corridor_boxes:
    base: scenarios/corridor.yaml
    description: "1-2 boxes of 8-12 cm on the corridor path, start and plant varied"
    obstacles: {count: [1, 2], kind: box, size: [0.08, 0.12], window: [0.2, 0.8], lateral: [-0.04, 0.04],
                min_gap: 0.4, clear_of_start: 0.3}
    start: {x: [-0.03, 0.03], y: [-0.03, 0.03], psi: [-0.2, 0.2]}
    plant:
      cmd_latency: [0.02, 0.05]
      lag_tau: [0.03, 0.07]
      scan_latency: [0.01, 0.04]
      noise_sigma: [0.005, 0.015]
      wheel_scale_left: [0.98, 1.02]
      wheel_scale_right: [0.98, 1.02]
      track_scale: [0.97, 1.03]
sets:
  train:
    - {family: corridor_boxes, n: 16, seed: 1}
    - {scenarios: [scenarios/corridor.yaml], draws: 4}
  validation:
    - {family: corridor_boxes, n: 24, seed: 2}
    - {scenarios: [scenarios/corridor.yaml], draws: 8}
  test:
    - {family: corridor_boxes, n: 100, seed: 3}
    - {scenarios: [scenarios/corridor.yaml], draws: 12}
objective:
  cost: ise
  aggregate: mean
  min_clearance: 0.02
  clearance_quantile: 0.05
  search_margin: 0.04
  max_avoid_per_obstacle: 15
  search_tighten: 0.1
  max_track_ratio: 1.0
  min_progress: 0.8
  max_smooth_ratio: 1.0
  search_ratio_tighten: 0.005
  race: true
  stop_clearance: 0.5
search:
  bounds:
    lambda_p: [0.05, 20.0]
    lambda_i: [0.005, 10.0]
    lambda_d: [1.0e-7, 1.0]
    k: [1.0e-4, 0.5]
  root_margin: 0.05
  discrete_margin: 0.5     # 4 ld + T^2 li <= 0.5 * 2 T lp: no sign flip every period on Gazebo or the ideal plant
  rule:
    r_o: [0.12, 0.5]
    release: [0.12, 0.6]
    w_avoid: [0.2, 2.84]
  variants:
    - {name: left, turn: left, wait: "off", reverse: false}
    - {name: away, turn: away, wait: "off", reverse: false}
baseline: paper
start: free_paths
optimizers:
  - {method: cma-es, budget: 800, stall: 200, seeds: 2, tune_rule: true, mixed: true, presample: 40,
     options: {popsize: 10, sigma0: 0.15, restarts: 3, stagnation: 0.01, rule_scale: 3.3}}
  - {method: nelder-mead, budget: 300, stall: 80, tune_rule: true, variants: [left]}
  - {name: casadi, method: casadi, polish: cma-es, budget: 12,
     options: {starts: 2, trust: 0.3, surrogate: free, max_iter: 60}}
analysis:
  overlay: 12
  own_budget: 300
  bound: false
  sensitivity: false
