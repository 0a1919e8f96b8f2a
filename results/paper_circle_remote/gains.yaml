# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 launch smc_tune_ros smc_controller.launch.py params_file:=gains.yaml
# study: paper_circle_remote
# study_file_sha256: 1af0999cbc2e3ad092525cdd9ab09d46f38b00013ef74719177bfc7e55f83645
# toolkit_version: 0.1.0
# date: 2026-12-21T19:07:53+00:00
# plant_profile: burger_remote
# result: cma-es
# method: cma-es
# seed: 1
# run: cma-es#1
# train_contacts: circle_boxes (seed 1) 0/48, fixed scenarios 0/4
# validation_contacts: circle_boxes (seed 2) 0/40, circle_cw_free 0/1
# test_contacts: circle_boxes (seed 3) 0/200, paper_circle 0/1, paper_circle_free 0/1, fixed scenarios 0/4, my_diagonal 0/1
# gate: passes validation
# reference: of the training scenario: circle_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 0.8317373087166012
    lambda_i: 0.42506967389989214
    lambda_d: 0.06952608908994906
    k: 0.0023780469378952914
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
      r_o: 0.3537751714016101
      u_avoid: 0.0
      w_avoid: 0.6690732601645084
      sector_deg: 180.0
      invalid: ignore
      release: 0.3537751714016101
      hold_time: 0.0
      turn: left
      wait: 'off'
      wait_rate: 0.5
      settle_time: 2.0
    reference:
      x: [0.5, 0.0, 0.5, 0.1, 0.0]
      y: [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]
      start: [0.0, 0.0, 0.0]
      path:
        knots: [0.0]
        coef_x: [0.0]
        coef_y: [0.0]
        speed: 0.0
        u_limit: 0.19
        w_limit: 2.37
        closed: false
    lidar:
      offset_x: -0.032
      range_min: 0.12
