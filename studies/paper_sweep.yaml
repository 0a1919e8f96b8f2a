# yaml-language-server: $schema=../smc_tune/schemas/study.json
# A landscape study: the paper's scenarios on a 90 x 90 grid of (lambda_p, lambda_i), the other gains at the
# paper's values, plus a Latin-hypercube sample over all four gains.  Used by `python -m smc_tune.bench study`
# to measure the parallel speed-up of sweeps.
name: paper_sweep
description: "ISE landscape of the paper's circle over (lambda_p, lambda_i) and a 4-D Latin hypercube"
seed: 0
n_jobs: 2
scenarios:
  train: [paper_circle, paper_circle_free]
baseline: paper
start: paper_start
optimizers:
  - {method: nelder-mead, budget: 50}
sweeps:
  - {name: lambda_p-lambda_i, kind: grid, params: {lambda_p: [0.1, 10.0], lambda_i: [0.01, 5.0]}, n: 90}
  - {name: lhs4, kind: lhs, params: {lambda_p: [0.1, 10.0], lambda_i: [0.01, 5.0], lambda_d: [1.0e-6, 0.5], k: [1.0e-4, 0.2]}, n: 6000}
