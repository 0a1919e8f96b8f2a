"""Tuning: search coordinates, the objective, the optimizers (Nelder-Mead, CMA-ES, CasADi gradients), the
optimal-control bound and the sensitivity analysis, over the batch simulator."""
