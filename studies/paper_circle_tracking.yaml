# EXPERIMENTAL (issue 20, first slice): the paper study with tracking judged where tracking is asked.
# What it adds to studies/paper_circle.yaml, and why (measured 2026-12-17, this machine):
# - The gains are first tuned on four obstacle-free paths (start: free_paths), and every search starts
#   there: on these paths the best gains track only 1-3 % better than the paper's, so the obstacle
#   family's detour ISE, not tracking, had pulled the shipped study's gains away (its export tracks
#   the free circle 12x worse than the paper's gains).
# - On every obstacle-free case, the ISE and w's total variation per second are held to at most the
#   paper's gains' on the same case and plant (max_track_ratio, max_smooth_ratio 1.0; the search asks
#   0.5 % more).  w's absolute limit (max_tv_w_rate) is dropped: on an obstacle case the rule moves w.
# - Avoidance toggles: at most 8 per obstacle (the feasible rules found toggle 5-7 times as the robot
#   skirts a box; the paper's gains with a tuned rule toggle as often).
# - A held-out free path in validation (scenarios/circle_cw_free.yaml) and a user's own path in the
#   test set (scenarios/my_diagonal.yaml).
# - stop_clearance 0.5: a search stops a candidate on clearance only once it is certainly below half the limit,
#   so that near misses keep their score and the search can rank them.  With 1 (the shipped study's, the
#   fastest) one of the two CMA-ES seeds found nothing feasible and small changes of the study (search_margin
#   0.04, popsize 16) left none: every near miss stopped at the same point scored the same.
# Status: NOT the shipped result (measured 2026-12-17, burger plant, this machine, 65 s on 2 jobs).
#   Both seeds feasible and passing validation (0/40); the export tracks the paper's circle, the figure-eight and
#   point regulation better than the paper's gains, with less w variation, passes every fixed scenario
#   (line_obstacle included), family mean ISE 13.9 on the test family (the shipped export: 42.8).  But it touches
#   1 of the 200 test layouts, `smc-tune check` on 200 fresh ones: 3/200 (does not hold), and on the user's own
#   path (scenarios/my_diagonal.yaml) it tracks 1.03x the paper's gains.  What it still needs: the search's
#   safety to generalise (more layouts per evaluation, made affordable by racing candidates, issue 20 item 6).
name: paper_circle_tracking
description: "The paper's circle with 2-3 boxes, tracking held to the paper's gains on every free path (experimental)"
seed: 0
n_jobs: 2
config:
  profile: burger
families:
  circle_boxes:
    base: paper_circle
    description: "2-3 boxes of 8-12 cm on the paper's circle, start and plant varied"
    obstacles: {count: [2, 3], kind: box, size: [0.08, 0.12], window: [0.15, 0.9], lateral: [-0.04, 0.04],
                min_gap: 0.35, clear_of_start: 0.3}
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
    - {family: circle_boxes, n: 24, seed: 1}
    - {scenarios: [paper_circle_free, figure_eight, point_regulation, scenarios/line_free.yaml]}
  validation:
    - {family: circle_boxes, n: 40, seed: 2}
    - {scenarios: [scenarios/circle_cw_free.yaml]}
  test:
    - {family: circle_boxes, n: 200, seed: 3}
    - {scenarios: [paper_circle]}
    - {scenarios: [paper_circle_free]}
    - {scenarios: [random_obstacles, line_obstacle, figure_eight, point_regulation]}
    - {scenarios: [scenarios/my_diagonal.yaml]}
objective:
  cost: ise
  aggregate: mean
  epsilon: 0.0
  min_clearance: 0.02
  clearance_quantile: 0.05
  search_margin: 0.05
  max_avoid_per_obstacle: 8
  search_tighten: 0.1
  max_track_ratio: 1.0
  max_smooth_ratio: 1.0
  search_ratio_tighten: 0.005
  stop_clearance: 0.5       # near misses run to the end so that the search can rank them (see the header)
search:
  bounds:
    lambda_p: [0.05, 20.0]
    lambda_i: [0.005, 10.0]
    lambda_d: [1.0e-7, 1.0]
    k: [1.0e-4, 0.5]
  root_margin: 0.05
  rule:
    r_o: [0.12, 0.5]
    release: [0.12, 0.6]
    u_avoid: [0.0, 0.1]
    w_avoid: [0.2, 2.84]
  variants:
    - {name: left, turn: left}
    - {name: away, turn: away}
baseline: paper
start: free_paths
optimizers:
  # sigma0 0.15 on the log-gains (they start tuned), rule_scale 3.3: the rule's coordinates still start
  # with a spread of 0.5 of their range
  - {method: cma-es, budget: 600, seeds: 2, tune_rule: true, mixed: true,
     options: {popsize: 12, sigma0: 0.15, restarts: 4, stagnation: 0.01, rule_scale: 3.3}}
analysis:
  overlay: 12
  own_budget: 400
  bound: false
  sensitivity: false
