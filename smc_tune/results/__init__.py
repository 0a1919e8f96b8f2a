"""Results: what is made from a finished study's folder (the report, the gated export, the re-check on a
fresh family).  These modules read a study's result through :func:`smc_tune.study.result.load_result`."""
