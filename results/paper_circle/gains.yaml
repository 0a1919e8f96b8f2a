# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 run <pkg> <node> --ros-args --params-file gains.yaml
# study: paper_circle
# study_file_sha256: b255ef86f95d72df8c1da9a55ef1578761602a6c97da292199210ba3ef58747a
# toolkit_version: 0.1.0
# date: 2026-12-17T20:38:28+00:00
# result: cma-es
# method: cma-es
# seed: 1
# run: cma-es#1
# plant_profile: burger
# train_contacts: circle_boxes (seed 1) 0/12, paper_circle_free 0/1
# validation_contacts: circle_boxes (seed 2) 0/40
# test_contacts: circle_boxes (seed 3) 0/200, paper_circle 0/1, paper_circle_free 0/1, fixed scenarios 1/4
# gate: passes validation
# reference: of the training scenario: circle_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 4.915987937342406
    lambda_i: 0.09855402476691938
    lambda_d: 0.0008895722985652357
    k: 0.00035649535378151235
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
      r_o: 0.29186055978154174
      u_avoid: 0.010758473847852435
      w_avoid: 0.2789777052836586
      sector_deg: 180.0
      invalid: ignore
      release: 0.29186055978154174
      hold_time: 0.0
      turn: left
    reference:
      x: [0.5, 0.0, 0.5, 0.1, 0.0]
      y: [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]
      start: [0.0, 0.0, 0.0]
