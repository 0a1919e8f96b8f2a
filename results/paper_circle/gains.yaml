# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 run <pkg> <node> --ros-args --params-file gains.yaml
# study: paper_circle
# study_file_sha256: 7414850cfea8badbd67fa41db0cad057c7cea0e59e9b976df4b7d9f42b9848e7
# toolkit_version: 0.1.0
# date: 2026-12-13T12:20:47+00:00
# optimizer: cma-es
# method: cma-es
# seed: 0
# train_scenarios: paper_circle
# test_scenarios: paper_circle_free,random_obstacles,line_obstacle,figure_eight,point_regulation
# train_objective: 3.561784761808881
# test_objective: None
# reference: of the first training scenario: paper_circle
smc_controller:
  ros__parameters:
    lambda_p: 1.8557259891530347
    lambda_i: 2.0186858352015666
    lambda_d: 0.13836016539428883
    k: 0.009220874841815068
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
      r_o: 0.36281617837409574
      u_avoid: 0.06353344259527716
      w_avoid: 0.38813170442914335
      sector_deg: 180.0
      invalid: ignore
      release: 0.4432392939419875
      hold_time: 0.0
      turn: left
    reference:
      x: [0.5, 0.0, 0.5, 0.1, 0.0]
      y: [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]
