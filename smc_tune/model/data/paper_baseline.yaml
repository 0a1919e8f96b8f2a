# The paper's hand-tuned gains (section 4): lambda_p = 1, lambda_i = 0.5,
# lambda_d = 0.000001, tuned by hand against the ISE from the start point
# (1, 1, 0.1).  The paper gives no switching gain k.
#
# k = 0.01 was chosen with the simulator on paper_circle (10 Hz, sign, the
# paper's limits) from the sweep k in {0, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1}:
# it is the largest k whose tracking phase before the first obstacle (9-19 s)
# matches section 4 -- w with median 0.139 rad/s (10-90 % range 0.108-0.219),
# position error below 0.03 m (the paper: within 0.05 m), x-error peak 0.90 m at
# the start -- without chattering.  From k = 0.02 up, k*sign(s) at a 0.1 s period
# makes u and w chatter (total variation of w 125 rad/s against 12 for k = 0.01)
# and the error grows (0.27 m for k = 0.1), which the paper's smooth velocity
# plots rule out.  Regenerate the figures with:
#   python -m smc_tune.tuning.baseline
name: paper
gains: {lambda_p: 1.0, lambda_i: 0.5, lambda_d: 0.000001, k: 0.01}
start_point: {lambda_p: 1.0, lambda_i: 1.0, lambda_d: 0.1, k: 0.01}
