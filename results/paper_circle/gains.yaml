# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger
# load with: ros2 run <pkg> <node> --ros-args --params-file gains.yaml
# study: paper_circle
# study_file_sha256: 7f00fd363c20d6ec3f5dfe36d2d4ff17a913d4af544c95dd094b236c1c4a4a1f
# toolkit_version: 0.1.0
# date: 2026-12-16T14:46:14+00:00
# result: cma-es
# method: cma-es
# seed: 1
# run: cma-es[away]#1
# plant_profile: burger
# train_contacts: circle_boxes (seed 1) 0/12, paper_circle_free 0/1
# validation_contacts: circle_boxes (seed 2) 0/40
# test_contacts: circle_boxes (seed 3) 0/200, paper_circle 0/1, paper_circle_free 0/1, fixed scenarios 0/4
# gate: passes validation
# reference: of the training scenario: circle_boxes[1:0]
/**:
  ros__parameters:
    lambda_p: 17.891484298166354
    lambda_i: 0.4721142472514339
    lambda_d: 0.005663324326454968
    k: 0.00014097340699161315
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
      r_o: 0.343320448205109
      u_avoid: 5.888844710637694e-05
      w_avoid: 0.20010177897517664
      sector_deg: 180.0
      invalid: ignore
      release: 0.5205297641414846
      hold_time: 0.0
      turn: away
    reference:
      x: [0.5, 0.0, 0.5, 0.1, 0.0]
      y: [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]
      start: [0.0, 0.0, 0.0]
