# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 run <pkg> <node> --ros-args --params-file gains.yaml
# study: paper_circle
# study_file_sha256: 3f3e51c8684f220ce70d240115f5249319b94f23aaaa0f5ed2d763126e5f345a
# toolkit_version: 0.1.0
# date: 2026-12-13T03:55:20+00:00
# optimizer: cma-es
# method: cma-es
# seed: 0
# train_scenarios: paper_circle
# test_scenarios: paper_circle_free,random_obstacles,line_obstacle,figure_eight,point_regulation
# train_objective: 3.3139408368601124
# test_objective: 1.661799037952316
# reference: of the first training scenario: paper_circle
smc_controller:
  ros__parameters:
    lambda_p: 1.0850605600720513
    lambda_i: 1.296890478058851
    lambda_d: 0.0011644377932418205
    k: 0.007441201795577937
    a: 0.1
    sig: sign
    phi: 0.05
    control_rate: 10.0
    u_max: 0.22
    w_max: 2.84
    derivative_filter_tau: 0.0
    anti_windup: false
    avoidance:
      enabled: true
      r_o: 0.3331847893335742
      u_avoid: 0.05961244359919208
      w_avoid: 0.39582400540772467
      sector_deg: 180.0
      invalid: ignore
      release: 0.3331847893335742
      hold_time: 0.0
      turn: left
    reference:
      x: [0.5, 0.0, 0.5, 0.1, 0.0]
      y: [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]
