# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 run <pkg> <node> --ros-args --params-file gains.yaml
# study: paper_circle_remote
# study_file_sha256: 9021ba4853de2249fcb74e0e80d9fba92baf71c1c8dbc6ceda9939d24b3847b5
# toolkit_version: 0.1.0
# date: 2026-12-17T22:12:36+00:00
# result: cma-es
# method: cma-es
# seed: 0
# run: cma-es#0
# plant_profile: burger_remote
# train_contacts: circle_boxes (seed 1) 0/32, fixed scenarios 0/4
# validation_contacts: circle_boxes (seed 2) 0/40, circle_cw_free 0/1
# test_contacts: circle_boxes (seed 3) 2/200, paper_circle 0/1, paper_circle_free 0/1, fixed scenarios 0/4, my_diagonal 0/1
# gate: passes validation
# reference: of the training scenario: circle_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 1.0269739676794085
    lambda_i: 0.5618035535190168
    lambda_d: 0.05917594650796202
    k: 0.0026724381680012185
    a: 0.1
    sig: sign
    phi: 0.05
    control_rate: 10.0
    u_max: 0.22
    w_max: 2.84
    derivative_filter_tau: 0.0
    anti_windup: false
    reverse: false
    avoidance:
      enabled: true
      r_o: 0.3763941846236994
      u_avoid: 0.0
      w_avoid: 1.0135406627385843
      sector_deg: 180.0
      invalid: ignore
      release: 0.395585488533199
      hold_time: 0.0
      turn: left
      wait: after
      wait_rate: 0.5
      settle_time: 2.0
    reference:
      x: [0.5, 0.0, 0.5, 0.1, 0.0]
      y: [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]
      start: [0.0, 0.0, 0.0]
