# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 launch smc_tune_ros smc_controller.launch.py params_file:=gains.yaml
# study: paper_circle
# study_file_sha256: 3a1acda322e7ff1454f317cf77a63f6174f351b622b67b2e82e24bf8e01b7d57
# toolkit_version: 0.1.0
# date: 2026-12-21T23:36:07+00:00
# plant_profile: burger
# result: cma-es
# method: cma-es
# seed: 0
# run: cma-es#0
# train_contacts: circle_boxes (seed 1) 0/32, fixed scenarios 0/15
# validation_contacts: circle_boxes (seed 2) 0/40, circle_cw_free 0/8, circle_cw_free on gazebo 0/1, circle_cw_free on ideal 0/1
# test_contacts: circle_boxes (seed 3) 0/200, paper_circle 0/1, paper_circle_free 0/12, random_obstacles, line_obstacle 0/2, figure_eight, point_regulation 0/24, my_diagonal 0/12, l_path, rounded_rect_lap 0/24, corridor 0/12, fixed scenarios on gazebo 0/3, fixed scenarios on ideal 0/3, fixed scenarios on burger_remote 0/36
# gate: passes validation
# gated_set_ups: burger: circle_boxes (seed 2), circle_cw_free; gazebo: circle_cw_free; ideal: circle_cw_free
# stable_rates: without wheel lag (Gazebo) the sampled loop is stable at control rates 0.298-21 Hz
# reference: of the training scenario: circle_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 1.5712952617752953
    lambda_i: 0.92375286268738
    lambda_d: 0.0369729993656958
    k: 0.005543401080026452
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
      r_o: 0.1655448086211079
      u_avoid: 0.0
      w_avoid: 0.5
      sector_deg: 180.0
      invalid: ignore
      release: 0.2843051845733691
      hold_time: 0.0
      turn: left
      wait: 'off'
      wait_rate: 0.5
      settle_time: 2.0
      style: detour
      gamma: 0.3887477420552948
      offset: 0.06450260876750986
      offset_time: 0.21791595839373573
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
