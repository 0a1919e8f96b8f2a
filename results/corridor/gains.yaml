# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 launch smc_tune_ros smc_controller.launch.py params_file:=gains.yaml
# study: corridor
# study_file_sha256: 4504c01d3c33c729cd96cce7ddd3d7be172bbed7889247ea8e759ed473e987b5
# toolkit_version: 0.1.0
# date: 2026-12-21T22:11:55+00:00
# plant_profile: burger
# result: cma-es
# method: cma-es
# seed: 0
# run: cma-es#0
# train_contacts: corridor_boxes (seed 1) 0/16, corridor 0/4
# validation_contacts: corridor_boxes (seed 2) 0/24, corridor 0/8
# test_contacts: corridor_boxes (seed 3) 0/100, corridor 0/12
# gate: passes validation
# gated_set_ups: burger: corridor_boxes (seed 2), corridor
# stable_rates: without wheel lag (Gazebo) the sampled loop is stable at control rates 0.333-21.1 Hz
# reference: of the training scenario: corridor_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 1.5674224972574082
    lambda_i: 1.0269900270600045
    lambda_d: 0.036618087341801935
    k: 0.007543644537137857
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
      r_o: 0.29923567996985684
      u_avoid: 0.0
      w_avoid: 1.8115490100776475
      sector_deg: 180.0
      invalid: ignore
      release: 0.29923567996985684
      hold_time: 0.0
      turn: left
      wait: 'off'
      wait_rate: 0.5
      settle_time: 2.0
      style: switch
      gamma: 1.0
    reference:
      x: [0.0, 0.0, 0.0, 0.0, 0.0]
      y: [0.0, 0.0, 0.0, 0.0, 0.0]
      start: [-0.1, 0.0, 0.0]
      path:
        knots: [0.0, 0.6, 1.2, 1.516227766016838, 1.807775360759103, 2.161328751352377,
          2.761328751352377, 3.261328751352377]
        coef_x: [-0.011955960378294704, 7.398595625041082e-16, 1.0043041457361856,
          0.0, 0.05977980189146859, -0.02152072868092843, 0.9913917085276284, 0.6,
          -1.0866752991808455, 0.0860829147237136, 1.0301290201533004, 1.2, 0.36927034829384936,
          -0.9448277920131996, 0.7585700460296424, 1.5, 0.47574745934506385, -0.6218481464490683,
          0.3018094444303874, 1.65, 0.0828982173206297, -0.11724176449631916, 0.04050170046236481,
          1.7, -0.021316684453876217, 0.031975026680814325, -0.010658342226938108,
          1.7]
        coef_y: [-0.04582975123547675, 0.0, 0.01649871044477163, 0.0, 0.22914875617738373,
          -0.08249355222385812, -0.03299742088954326, 0.0, 0.9638978598126043, 0.3299742088954324,
          0.1154909731134014, 0.0, -1.3960656616986982, 1.2444080095262875, 0.6133543449015348,
          0.1, -0.010173111250621137, 0.023349252214713, 0.9829659252791643, 0.35,
          -0.008880128082491523, 0.01255903828809505, 0.9956614231368399, 0.7, 0.0022834615069271536,
          -0.003425192260389842, 1.0011417307534631, 1.3]
        speed: 0.06
        u_limit: 0.19
        w_limit: 2.37
        closed: false
    lidar:
      offset_x: -0.032
      range_min: 0.12
