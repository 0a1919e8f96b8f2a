# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 launch smc_tune_ros smc_controller.launch.py params_file:=gains.yaml
# study: paper_circle_remote
# study_file_sha256: 7ff067b8873136268d65017b8fe8ab952fe765eee92b79edaf77504477cbb5b8
# toolkit_version: 0.1.0
# date: 2026-12-21T22:09:07+00:00
# plant_profile: burger_remote
# result: cma-es
# method: cma-es
# seed: 0
# run: cma-es#0
# train_contacts: circle_boxes (seed 1) 0/48, fixed scenarios 0/12
# validation_contacts: circle_boxes (seed 2) 0/40, circle_cw_free 0/8
# test_contacts: circle_boxes (seed 3) 0/200, paper_circle 0/1, paper_circle_free 0/12, random_obstacles, line_obstacle 0/2, figure_eight, point_regulation 0/24, my_diagonal 0/12
# gate: passes validation
# gated_set_ups: burger_remote: circle_boxes (seed 2), circle_cw_free
# stable_rates: without wheel lag (Gazebo) the sampled loop is stable at control rates 0.251-26.2 Hz
# reference: of the training scenario: circle_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 1.2020114841139982
    lambda_i: 0.597196412476016
    lambda_d: 0.02271409196578376
    k: 0.004476275793132096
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
      r_o: 0.3200090525757834
      u_avoid: 0.0
      w_avoid: 0.20400501795378437
      sector_deg: 180.0
      invalid: ignore
      release: 0.3200090525757834
      hold_time: 0.0
      turn: left
      wait: after
      wait_rate: 0.5
      settle_time: 2.0
      style: switch
      gamma: 1.0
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
