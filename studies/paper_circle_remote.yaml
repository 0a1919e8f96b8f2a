# yaml-language-server: $schema=../smc_tune/schemas/study.json
# The paper study (studies/paper_circle.yaml) for the TurtleBot3 e-manual's standard set-up: the controller on a
# remote PC over Wi-Fi, so that every command and every scan crosses the wireless link.  The same family, sets,
# objective and searches, on the burger_remote profile (smc_tune/model/profiles/burger_remote.yaml: the burger
# plant with command and scan latencies of 60-120 ms drawn per layout, plus up to 120 ms of jitter per message,
# delivered in order; odometry 60 ms late): 60-240 ms between a command and the wheels, the 50-300 ms the
# reports of such links give (shared/facts/turtlebot3.md).  Export this study's result when your controller runs
# on the remote PC, the paper study's when it runs on the robot's own computer.  It trains on 48 layouts, not
# 32: with a quarter of a second between a scan and the wheels, 32 left it touching 2 of the 200 test layouts.
name: paper_circle_remote
description: "The paper's circle with 2-3 boxes, the controller on a remote PC over Wi-Fi (burger_remote plant): gains and rule tuned to hold on held-out layouts and to track free paths at least as well as the paper's gains"
seed: 0
n_jobs: 2
config:
  profile: burger_remote
  controller: {avoidance: {wait_rate: 0.5, settle_time: 2.0, u_avoid: 0.0}}
families:
  circle_boxes:
    base: paper_circle
    description: "2-3 boxes of 8-12 cm on the paper's circle, start and plant varied"
    obstacles: {count: [2, 3], kind: box, size: [0.08, 0.12], window: [0.15, 0.9], lateral: [-0.04, 0.04],
                min_gap: 0.35, clear_of_start: 0.3}
    start: {x: [-0.03, 0.03], y: [-0.03, 0.03], psi: [-0.2, 0.2]}
    plant:
      cmd_latency: [0.06, 0.12]
      lag_tau: [0.03, 0.07]
      scan_latency: [0.06, 0.12]
      noise_sigma: [0.005, 0.015]
      wheel_scale_left: [0.98, 1.02]
      wheel_scale_right: [0.98, 1.02]
      track_scale: [0.97, 1.03]
sets:
  train:
    - {family: circle_boxes, n: 48, seed: 1}
    - {scenarios: [paper_circle_free, figure_eight, point_regulation, scenarios/line_free.yaml], draws: 3}
  validation:
    - {family: circle_boxes, n: 40, seed: 2}
    - {scenarios: [scenarios/circle_cw_free.yaml], draws: 8}
  test:
    - {family: circle_boxes, n: 200, seed: 3}
    - {scenarios: [paper_circle]}
    - {scenarios: [paper_circle_free], draws: 12}
    - {scenarios: [random_obstacles, line_obstacle]}
    - {scenarios: [figure_eight, point_regulation], draws: 12}
    - {scenarios: [scenarios/my_diagonal.yaml], draws: 12}
objective:
  cost: ise
  aggregate: mean
  epsilon: 0.0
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
  stop_clearance: 0.5       # near misses run to the end so that the search can rank them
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
    - {name: left_wait, turn: left, wait: after, reverse: false}
    - {name: away_wait, turn: away, wait: after, reverse: false}
baseline: paper
start: free_paths
optimizers:
  # sigma0 0.15 on the log-gains (they start tuned), rule_scale 3.3: the rule's coordinates still start
  # with a spread of 0.5 of their range.  A run stops once its best feasible J has not improved by more than
  # 0.5 % for 300 evaluations (stall); the budget is only the cap.
  - {method: cma-es, budget: 1500, stall: 300, seeds: 2, tune_rule: true, mixed: true, presample: 60,
     options: {popsize: 12, sigma0: 0.15, restarts: 4, stagnation: 0.01, rule_scale: 3.3}}
  - {method: nelder-mead, budget: 400, stall: 100, tune_rule: true, variants: [left]}
  - {name: casadi, method: casadi, polish: cma-es, budget: 20,
     options: {starts: 2, trust: 0.3, surrogate: free, max_iter: 80}}
analysis:
  overlay: 12
  own_budget: 400
  bound: false
  sensitivity: false
